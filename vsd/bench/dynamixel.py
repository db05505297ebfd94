"""``vsd bench dynamixel``: the pan-tilt bus cycle through the real dynamixel-sdk into the emulator.

Measures, on this PC, the cycle the daemon runs per control period (one sync read of present
velocity + position of 2 servos and one sync write of goal velocity, at 1 Mbps, Return Delay 0):
wall time p50/p99/max and CPU per cycle, for the vsd driver (monotonic, blocking waits) and for a
baseline of the plain SDK (GroupSyncRead/GroupSyncWrite on the stock PortHandler, which busy-polls
and allows LATENCY_TIMER = 16 ms), plus the cost of one request to a servo that does not answer.
Ratios are baseline / vsd.  The emulator is a separate process (``--rt-priority`` as in
configs/ptu-emulated.toml); numbers include the pty round trip, not a USB adapter's.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time

import numpy as np

from vsd.cli.helptext import doc_summary


def _stats(wall_s: list[float], cpu_s: float) -> dict:
    w = np.array(wall_s) * 1e3
    return {"cycles": int(w.size), "wall_ms": {"p50": round(float(np.percentile(w, 50)), 3),
                                              "p99": round(float(np.percentile(w, 99)), 3),
                                              "max": round(float(w.max()), 3)},
            "cpu_ms_per_cycle": round(cpu_s * 1e3 / max(1, w.size), 4),
            "max_rate_hz": round(1e3 / float(w.mean()), 1)}


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="vsd bench dynamixel", description=doc_summary(__doc__))
    p.add_argument("--cycles", type=int, default=2000, help="cycles per variant (default 2000)")
    p.add_argument("--rt-priority", type=int, default=70, help="emulator SCHED_FIFO priority (0: normal)")
    p.add_argument("--json", metavar="FILE", help="write the results as JSON")
    args = p.parse_args(argv)

    import dynamixel_sdk as sdk

    from vsd.drivers.dynamixel_ptu import DynamixelPTU
    from vsd.interfaces import RobotCommand
    from vsd.registry import DriverContext
    from vsd.sim_drivers.dynamixel_emulator.launcher import EmulatorProcess

    tmp = tempfile.mkdtemp(prefix="vsd-bench-dxl-")
    link = f"{tmp}/ttyDXL"
    emu = EmulatorProcess(link, (1, 2), ["--rt-priority", str(args.rt_priority)])
    results: dict = {"cycles": args.cycles}
    try:
        ptu = DynamixelPTU.from_config({"port": link, "latency_timer_ms": 1.0},
                                       DriverContext("robot.options", time.monotonic_ns))
        ptu.open()  # finds the servos at 57600, moves them to 1 Mbps, Return Delay 0
        cmd = RobotCommand("joint_velocity", np.array([0.05, -0.05]))
        for _ in range(50):
            ptu.read_state(0.01)
            ptu.write_command(cmd)
        wall, c0 = [], time.process_time()
        for k in range(args.cycles):
            t = time.perf_counter()
            ptu.read_state(0.01)
            ptu.write_command(RobotCommand("joint_velocity", np.array([0.05, -0.05]) * (1 if k % 200 < 100 else -1)))
            wall.append(time.perf_counter() - t)
        results["vsd_driver"] = _stats(wall, time.process_time() - c0)
        t, c0 = time.perf_counter(), time.process_time()
        ptu.bus.ph.ping(ptu.bus.port, 77)  # a servo that is not there, through the driver's port handler
        results["vsd_missing_servo"] = {"wall_ms": round((time.perf_counter() - t) * 1e3, 2),
                                        "cpu_ms": round((time.process_time() - c0) * 1e3, 2)}
        ptu.close()

        port, ph = sdk.PortHandler(link), sdk.PacketHandler(2.0)
        port.openPort()
        port.setBaudRate(1_000_000)
        for i in (1, 2):
            ph.write1ByteTxRx(port, i, 64, 1)
        reader = sdk.GroupSyncRead(port, ph, 128, 8)
        for i in (1, 2):
            reader.addParam(i)
        writer = sdk.GroupSyncWrite(port, ph, 104, 4)
        wall, c0 = [], time.process_time()
        for k in range(args.cycles):
            t = time.perf_counter()
            reader.txRxPacket()
            u = (1 if k % 200 < 100 else -1) * 2
            writer.clearParam()
            for i in (1, 2):
                writer.addParam(i, list(int(u & 0xFFFFFFFF).to_bytes(4, "little")))
            writer.txPacket()
            wall.append(time.perf_counter() - t)
        results["baseline_sdk"] = _stats(wall, time.process_time() - c0)
        t, c0 = time.perf_counter(), time.process_time()
        ph.ping(port, 77)
        results["baseline_missing_servo"] = {"wall_ms": round((time.perf_counter() - t) * 1e3, 2),
                                             "cpu_ms": round((time.process_time() - c0) * 1e3, 2)}
        for i in (1, 2):
            ph.write4ByteTxRx(port, i, 104, 0)
            ph.write1ByteTxRx(port, i, 64, 0)
        port.closePort()
    finally:
        emu.stop()
        shutil.rmtree(tmp, ignore_errors=True)

    v, b = results["vsd_driver"], results["baseline_sdk"]
    vm, bm = results["vsd_missing_servo"], results["baseline_missing_servo"]
    results["ratios_baseline_over_vsd"] = {
        "cycle_wall_p50": round(b["wall_ms"]["p50"] / v["wall_ms"]["p50"], 2),
        "cycle_cpu": round(b["cpu_ms_per_cycle"] / v["cpu_ms_per_cycle"], 2),
        "missing_servo_wall": round(bm["wall_ms"] / max(vm["wall_ms"], 1e-3), 2),
        "missing_servo_cpu": round(bm["cpu_ms"] / max(vm["cpu_ms"], 1e-3), 2),
    }
    print(f"bus cycle (sync read 2x8 B + sync write, 1 Mbps, pty emulator), {args.cycles} cycles:")
    for name, r in (("vsd driver", v), ("plain SDK", b)):
        print(f"  {name:11s} wall p50 {r['wall_ms']['p50']:.3f} p99 {r['wall_ms']['p99']:.3f} max {r['wall_ms']['max']:.2f} ms"
              f"  cpu {r['cpu_ms_per_cycle']:.3f} ms/cycle  (max {r['max_rate_hz']:.0f} Hz)")
    print(f"  missing servo: vsd {vm['wall_ms']:.1f} ms wall / {vm['cpu_ms']:.1f} ms cpu; "
          f"plain SDK {bm['wall_ms']:.1f} ms wall / {bm['cpu_ms']:.1f} ms cpu")
    print("  ratios plain SDK / vsd: " + ", ".join(f"{k.replace('_', ' ')} {v:.2f}"
                                                 for k, v in results["ratios_baseline_over_vsd"].items()))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)
    return 0
