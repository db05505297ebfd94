"""``vsd bench ur``: the UR driver path against the emulated controller (real ur-rtde client).

1. Command round trip: ``URArm.write_command`` (speedL) at ~500 Hz (each command at a seeded
   random phase of its 2 ms slot, see ``_phase``), each with a distinct target,
   until the emulator's control script applies it (the emulator logs arrival and apply times on
   the shared CLOCK_MONOTONIC; matched by the target value).  Also: the time the call takes on
   the control thread, and the closed loop "speedL until the driver sees the controller's echo"
   (output_int_register_12 counts applied targets).  Baseline in the same run: the same
   speedL package written by a raw Python socket client (the transport + emulator floor).
2. Daemon control-cycle lateness at 500 Hz: the full daemon on configs/ur-emulated.toml (the
   emulator started by the driver, the target moving so the arm never rests), against the same
   daemon on the interface-level simulated arm (no ur-rtde, no emulator) in the same run.

Numbers are from a shared 2-core VM: noisy; compare ratios, rerun to see the spread.
"""

from __future__ import annotations

import argparse
import json
import socket
import struct
import sys
import time

import numpy as np

from vsd.bench import missed_pct
from vsd.cli.helptext import doc_summary

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _address() -> str:
    """A free loopback address for an emulator (the ports are fixed), in 127.0.0.200-231."""
    from vsd.sim_drivers.ur_emulator.process import free_loopback_address

    return free_loopback_address(200, 32)


def _pct(values_ns: list[float]) -> dict:
    a = np.asarray(values_ns, dtype=float) / 1000.0
    if a.size == 0:
        return {"n": 0}
    return {"n": int(a.size), "median_us": round(float(np.median(a)), 1),
            "p99_us": round(float(np.percentile(a, 99)), 1), "max_us": round(float(a.max()), 1)}


# -- 1. round trip --------------------------------------------------------------------------
class _RawClient:
    """Minimal RTDE client: one input recipe [i0, d0..d7], started; speedL packages by hand."""

    def __init__(self, host: str):
        self.sock = socket.create_connection((host, 30004), timeout=2.0)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.buf = b""
        self._req("V", struct.pack(">H", 2))
        names = ",".join(["input_int_register_0"] + [f"input_double_register_{i}" for i in range(8)])
        reply = self._req("I", names.encode())
        if reply[0] == 0:
            raise RuntimeError(f"raw client: input recipe refused: {reply[1:]!r}")
        self.rid = reply[0]
        self._req("S")
        self.fmt = struct.Struct(">HBBi8d")

    def _req(self, ptype: str, payload: bytes = b"") -> bytes:
        self.sock.sendall(struct.pack(">HB", len(payload) + 3, ord(ptype)) + payload)
        while True:
            if len(self.buf) >= 3:
                size, t = struct.unpack_from(">HB", self.buf)
                if len(self.buf) >= size:
                    payload, self.buf = self.buf[3:size], self.buf[size:]
                    if chr(t) == ptype:
                        return payload
                    continue
            self.buf += self.sock.recv(65536)

    def speedl(self, xd, a: float) -> None:
        self.sock.sendall(self.fmt.pack(self.fmt.size, ord("U"), self.rid, 10, *xd, a, 0.0))

    def close(self) -> None:
        self.sock.close()


def _start_program(host: str) -> None:
    """Upload a control program on the script port (the emulator emulates ur_rtde's script)."""
    with socket.create_connection((host, 30003), timeout=2.0) as s:
        s.sendall(b"def rtde_control():\n  textmsg(\"vsd bench raw client\")\nend\n")


def _match(log: list, sent: dict) -> tuple[list, list]:
    """(call -> arrival, call -> apply) in ns for every sent target the script applied."""
    arrive, apply = [], []
    for recv_ns, apply_ns, cmd, d0 in log:
        t_call = sent.get(round(d0, 12))
        if cmd == 10 and t_call is not None:
            arrive.append(recv_ns - t_call)
            apply.append(apply_ns - t_call)
    return arrive, apply


def _phase(k: int) -> float:
    """A seeded offset in [0, 1.8 ms) of command k from its 2 ms slot.  The emulator applies a
    command at its next 2 ms cycle, so with a fixed phase between the two loops "call -> apply"
    would measure that phase; a spread phase makes the variants comparable (median ~ transport
    + half a cycle)."""
    return float(np.random.default_rng(k).uniform(0.0, 0.0018))


def _values(n: int) -> np.ndarray:
    """Distinct, tiny vx targets (m/s): the arm barely moves over the whole run."""
    return 1e-4 + np.arange(n) * 1e-9


def _driver_pass(fc, address: str, samples: int, options: dict, offset: float) -> tuple[list, list, list, list]:
    """URArm.write_command at 500 Hz with distinct targets: (arrival, apply, write_command
    duration, read_state duration) ns."""
    from vsd.config import load_config
    from vsd.interfaces import RobotCommand
    from vsd.registry import DriverContext, robot_driver_class

    period = 0.002
    ctx = DriverContext(section="robot.options", clock_ns=time.monotonic_ns, config=load_config(None))
    arm = robot_driver_class("ur").from_config(
        {"host": address, "speedl_acceleration": 2.0, **options}, ctx)
    arm.open()
    try:
        arm.write_command(RobotCommand("twist", np.zeros(6)))  # arms the watchdog
        time.sleep(0.05)
        fc.call("apply_log", clear=True)
        sent, call_ns, read_ns = {}, [], []
        t0 = time.monotonic()
        for k, vx in enumerate(_values(samples) + offset):
            t = time.monotonic_ns()
            sent[round(float(vx), 12)] = t
            arm.write_command(RobotCommand("twist", np.array([vx, 0, 0, 0, 0, 0])))
            t1 = time.monotonic_ns()
            call_ns.append(t1 - t)
            arm.read_state(0.1)
            read_ns.append(time.monotonic_ns() - t1)
            time.sleep(max(0.0, t0 + (k + 1) * period + _phase(k) - time.monotonic()))
        time.sleep(0.05)
        arrive, apply = _match(fc.call("apply_log", clear=True)["log"], sent)
        arm.halt()
    finally:
        arm.close()
    return arrive, apply, call_ns, read_ns


def bench_round_trip(samples: int, rt_priority: int) -> dict:
    from vsd.config import load_config
    from vsd.interfaces import RobotCommand
    from vsd.registry import DriverContext, robot_driver_class
    from vsd.sim_drivers.ur_emulator.fault_port import FaultClient
    from vsd.sim_drivers.ur_emulator.process import emulator_process

    period = 0.002
    args = ["--rt-priority", str(rt_priority)] if rt_priority else []
    address = _address()
    with emulator_process(address, args, stderr=None) as _proc, FaultClient(address) as fc:
        # baseline: a raw socket client writing the same speedL package
        _start_program(address)
        time.sleep(0.1)
        raw = _RawClient(address)
        fc.call("apply_log", clear=True)
        sent: dict = {}
        t0 = time.monotonic()
        for k, vx in enumerate(_values(samples)):
            sent[round(float(vx), 12)] = time.monotonic_ns()
            raw.speedl([vx, 0, 0, 0, 0, 0], 2.0)
            time.sleep(max(0.0, t0 + (k + 1) * period + _phase(k) - time.monotonic()))
        time.sleep(0.05)
        raw.close()
        fc.call("stop_program")
        raw_arrive, raw_apply = _match(fc.call("apply_log", clear=True)["log"], sent)
        time.sleep(0.2)

        # ur-rtde's own sockets as it leaves them (Nagle on): arrival only
        nagle_arrive, nagle_apply = _driver_pass(fc, address, samples // 2, {"tcp_nodelay": False}, 2e-3)[:2]
        # ur-rtde in the daemon's own process (rtde_process = false, the crash-prone way, see
        # drivers/ur_arm/rtde_process.py): what the child process costs, side by side
        inproc_arrive, inproc_apply, inproc_call, inproc_read = _driver_pass(
            fc, address, samples, {"rtde_process": False}, 4e-3)
        # the driver as configured: URArm.write_command through ur-rtde
        cfg = load_config(None)
        ctx = DriverContext(section="robot.options", clock_ns=time.monotonic_ns, config=cfg)
        arm = robot_driver_class("ur").from_config({"host": address, "speedl_acceleration": 2.0}, ctx)
        arm.open()
        try:
            arm.write_command(RobotCommand("twist", np.zeros(6)))  # arms the watchdog
            time.sleep(0.05)
            fc.call("apply_log", clear=True)
            sent, call_ns, read_ns = {}, [], []
            t0 = time.monotonic()
            for k, vx in enumerate(_values(samples) + 1e-3):
                v = np.array([vx, 0, 0, 0, 0, 0])
                t = time.monotonic_ns()
                sent[round(float(vx), 12)] = t
                arm.write_command(RobotCommand("twist", v))
                t1 = time.monotonic_ns()
                call_ns.append(t1 - t)
                arm.read_state(0.1)
                read_ns.append(time.monotonic_ns() - t1)
                time.sleep(max(0.0, t0 + (k + 1) * period + _phase(k) - time.monotonic()))
            time.sleep(0.05)
            drv_arrive, drv_apply = _match(fc.call("apply_log", clear=True)["log"], sent)

            # closed loop: speedL until the driver sees the controller's echo register change
            link = arm._link
            echo_ns = []
            for k in range(min(samples, 500)):
                before = link.receive.getOutputIntRegister(12)
                t = time.monotonic_ns()
                arm.write_command(RobotCommand("twist", np.array([2e-3 + k * 1e-9, 0, 0, 0, 0, 0])))
                while link.receive.getOutputIntRegister(12) == before:
                    if time.monotonic_ns() - t > 50_000_000:
                        break
                    time.sleep(0.00005)
                else:
                    echo_ns.append(time.monotonic_ns() - t)
                time.sleep(period)
            arm.halt()
        finally:
            arm.close()
    out = {
        "samples": samples,
        "controller_period_us": period * 1e6,
        "driver_call_to_apply": _pct(drv_apply),
        "driver_call_to_arrival": _pct(drv_arrive),
        "driver_write_command_duration": _pct(call_ns),
        "driver_read_state_duration": _pct(read_ns),
        "in_process_call_to_apply": _pct(inproc_apply),
        "in_process_write_command_duration": _pct(inproc_call),
        "in_process_read_state_duration": _pct(inproc_read),
        "driver_call_to_echo_seen": _pct(echo_ns),
        "driver_nagle_on_call_to_arrival": _pct(nagle_arrive),
        "driver_nagle_on_call_to_apply": _pct(nagle_apply),
        "baseline_raw_socket_call_to_apply": _pct(raw_apply),
        "baseline_raw_socket_call_to_arrival": _pct(raw_arrive),
    }
    for key, a, b in (("ratio_process_vs_in_process_write_p50", "driver_write_command_duration",
                       "in_process_write_command_duration"),
                      ("ratio_process_vs_in_process_read_p50", "driver_read_state_duration",
                       "in_process_read_state_duration"),
                      ("ratio_process_vs_in_process_apply_p50", "driver_call_to_apply", "in_process_call_to_apply")):
        if out[a].get("n") and out[b].get("n"):
            out[key] = round(out[a]["median_us"] / out[b]["median_us"], 2)
    b, d = out["baseline_raw_socket_call_to_apply"], out["driver_call_to_apply"]
    if b.get("n") and d.get("n"):
        out["ratio_driver_vs_raw_median"] = round(d["median_us"] / b["median_us"], 2)
        out["ratio_driver_vs_raw_p99"] = round(d["p99_us"] / b["p99_us"], 2)
    return out


# -- 2. daemon lateness -----------------------------------------------------------------------
def _daemon_run(config: str | None, overrides: dict, duration_s: float) -> dict:
    from vsd.config import load_config
    from vsd.runtime.daemon import Daemon

    cfg = load_config(config, overrides)
    d = Daemon(cfg)
    d.start()
    try:
        time.sleep(1.5)  # warm-up, not counted
        warm, warm_missed = d.stats.cycles, d.stats.missed
        d.wait(duration_s=duration_s)
        fault = d.fault
    finally:
        d.shutdown()
    s = d.stats.summary(skip=warm)
    s["cycles"] = s["cycles"] - warm
    s["missed_deadlines"] -= warm_missed  # the warm-up's were counted against the measured cycles
    s["missed_pct"] = missed_pct(s["missed_deadlines"], s["cycles"])
    s["fifo"] = d.realtime.fifo
    s["robot_fault"] = fault
    return s


def bench_daemon(duration_s: float, config: str) -> dict:
    moving = {"target_motion": "circle", "motion_amplitude_m": 0.02, "motion_period_s": 6.0}
    ur = _daemon_run(config, {"robot": {"options": {"host": _address(), "start_emulator": True}},
                              "zenoh": {"listen": [f"tcp/127.0.0.1:{_free_port()}"]}, "sim": moving}, duration_s)
    sim = _daemon_run(None, {"zenoh": {"listen": [f"tcp/127.0.0.1:{_free_port()}"]}, "sim": moving}, duration_s)
    out = {"duration_s": duration_s, "ur_emulated": ur, "baseline_sim_arm": sim}
    def ratio(a, b):
        return None if not b else round(a / b, 2)

    out["ratio_ur_vs_sim"] = {
        "lateness_p99": ratio(ur["lateness_us"]["p99"], sim["lateness_us"]["p99"]),
        "missed_pct": ratio(ur["missed_pct"], sim["missed_pct"]),
        "compute_p50": ratio(ur["compute_us"]["p50"], sim["compute_us"]["p50"]),
    }
    return out


def format_round_trip(r: dict) -> str:
    """The round-trip results as a table (us)."""
    lines = [f"round trip (us), controller period {r['controller_period_us']:.0f} us:",
             f"  {'path':40s} {'n':>6s} {'median':>8s} {'p99':>8s} {'max':>8s}"]
    for key, v in r.items():
        if isinstance(v, dict) and "n" in v:
            if not v["n"]:
                lines.append(f"  {key.replace('_', ' '):40s} {0:6d} {'-':>8s} {'-':>8s} {'-':>8s}")
            else:
                lines.append(f"  {key.replace('_', ' '):40s} {v['n']:6d} {v['median_us']:8.1f} {v['p99_us']:8.1f} "
                             f"{v['max_us']:8.1f}")
    for key in ("ratio_driver_vs_raw_median", "ratio_driver_vs_raw_p99", "ratio_process_vs_in_process_write_p50",
                "ratio_process_vs_in_process_read_p50", "ratio_process_vs_in_process_apply_p50"):
        if key in r:
            lines.append(f"  {key.replace('_', ' ')}: {r[key]:.2f}")
    return "\n".join(lines)


def format_daemon(d: dict) -> str:
    """The daemon runs (emulated UR beside the simulated arm) as a table."""
    lines = [f"daemon, {d['duration_s']:g} s each (us):",
             f"  {'run':14s} {'cycles':>7s} {'missed':>7s} {'missed %':>9s} {'late p50':>9s} {'p99':>8s} "
             f"{'max':>8s} {'compute p50':>12s}"]
    for label, key in (("emulated UR", "ur_emulated"), ("simulated arm", "baseline_sim_arm")):
        s = d[key]
        lines.append(f"  {label:14s} {s['cycles']:7d} {s['missed_deadlines']:7d} {s['missed_pct']:9.3f} "
                     f"{s['lateness_us']['p50']:9.1f} {s['lateness_us']['p99']:8.1f} {s['lateness_us']['max']:8.1f} "
                     f"{s['compute_us']['p50']:12.1f}" + (f"  robot fault: {s['robot_fault']}" if s.get("robot_fault") else ""))
    ratios = ", ".join(f"{k.replace('_', ' ')} {'-' if v is None else f'{v:.2f}'}"
                       for k, v in d["ratio_ur_vs_sim"].items())
    lines.append(f"  ratios emulated UR / simulated arm: {ratios}")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="vsd bench ur", description=doc_summary(__doc__))
    p.add_argument("--samples", type=int, default=2000, help="speedL commands per round-trip variant")
    p.add_argument("--duration", type=float, default=15.0, help="daemon seconds measured per variant")
    p.add_argument("--config", default="ur-emulated", help="the emulated-UR daemon config: a file or "
                   "a shipped config's name (default: the shipped ur-emulated)")
    p.add_argument("--rt-priority", type=int, default=70, help="emulator SCHED_FIFO priority (0: normal)")
    p.add_argument("--skip-daemon", action="store_true", help="only the round trip")
    p.add_argument("--json", help="write the results to this file")
    args = p.parse_args(argv)
    from vsd.errors import ConfigError
    from vsd.shipped import resolve_config

    try:
        args.config = resolve_config(args.config)
    except ConfigError as exc:
        print(f"vsd bench ur: {exc}", file=sys.stderr)
        return 2
    print(f"vsd bench ur: round trip, {args.samples} speedL commands per variant ...", file=sys.stderr, flush=True)
    results = {"round_trip": bench_round_trip(args.samples, args.rt_priority)}
    print(format_round_trip(results["round_trip"]), flush=True)
    if not args.skip_daemon:
        print(f"vsd bench ur: the daemon, {args.duration:g} s on the emulated UR and {args.duration:g} s on the "
              "simulated arm ...", file=sys.stderr, flush=True)
        results["daemon"] = bench_daemon(args.duration, args.config)
        print(format_daemon(results["daemon"]), flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main(sys.argv[1:]))
