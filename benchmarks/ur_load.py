"""Whose starvation trips the UR watchdog under CPU load?  A measurement, not a test.

Runs the real driver (URArm, real ur-rtde) against the emulator in its own process, with a
control thread shaped like the daemon's (SCHED_FIFO ``--fifo`` if allowed, 500 Hz absolute
deadlines, read_state + write_command each cycle) that alternates 0.4 s of motion with a halt
and a 0.3 s pause (so the watchdog is re-armed and fed by the supervisor again and again),
while ``--busy`` plain Python busy loops (SCHED_OTHER) load the machine.  Reported, each on
its own side of the socket:

- driver: the control thread's worst wake-up lateness and gap between commands, setWatchdog's
  duration (``arm_ms``), the supervisor's worst gap between kicks of the halted arm;
- emulator: its tick thread's worst lateness, the longest silence of the watchdog register by
  the kernel's arrival stamps (``max_input_gap_ms``: the client's sending) and by the time its
  own reader took the bytes (``max_input_read_gap_ms``: the emulator's reading), watchdog trips
  (with the emulator's account of each) and trips deferred because unread input was pending.

    python benchmarks/ur_load.py --seconds 20 --busy 2 --emulator-rt 70 --fifo 80
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time

import numpy as np


def control_thread(arm, seconds: float, fifo: int, out: dict, stop: threading.Event) -> None:
    from vsd.errors import HardwareError
    from vsd.interfaces import RobotCommand

    if fifo > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo))
        except OSError as exc:
            out["fifo_error"] = str(exc)
    period_ns = 2_000_000
    t_start = t0 = time.monotonic_ns()
    k = 0
    late_max = 0
    faults = []
    sign = 1.0
    moving = False
    while not stop.is_set() and time.monotonic_ns() - t_start < seconds * 1e9:
        k += 1
        due = t0 + k * period_ns
        now = time.monotonic_ns()
        if due > now:
            time.sleep((due - now) * 1e-9)
        late_max = max(late_max, time.monotonic_ns() - due)
        phase = ((k * period_ns) / 1e9) % 0.7
        try:
            state = arm.read_state(0.1)
            if not state.can_move:
                faults.append((round((time.monotonic_ns() - t_start) * 1e-9, 3), state.mode, list(state.faults)))
                arm.halt()
                arm.reenable()
                moving = False
                t0, k = time.monotonic_ns(), 0  # the re-enable's wait is not lateness
                continue
            if phase < 0.4:
                arm.write_command(RobotCommand("twist", np.array([0.0, 0.0, 0.02 * sign, 0, 0, 0])))
                moving = True
            elif moving:
                arm.halt()  # from the FIFO thread: handed to the supervisor
                moving = False
                sign = -sign
        except HardwareError as exc:
            faults.append((round((time.monotonic_ns() - t_start) * 1e-9, 3), type(exc).__name__, str(exc)))
            try:
                arm.halt()
                arm.reenable()
            except HardwareError as exc2:
                faults.append(("reenable", str(exc2)))
            t0, k = time.monotonic_ns(), 0
    out["cycles_since_last_fault"] = k
    out["control_late_max_ms"] = round(late_max * 1e-6, 2)
    out["faults"] = faults


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--busy", type=int, default=2, help="busy SCHED_OTHER python loops during the run")
    p.add_argument("--emulator-rt", type=int, default=70, help="emulator --rt-priority (0: normal)")
    p.add_argument("--fifo", type=int, default=80, help="control thread SCHED_FIFO priority (0: normal)")
    p.add_argument("--rtde-thread-priority", type=int, default=0)
    p.add_argument("--rtde-process", type=int, default=1, help="ur-rtde in its child process (1) or here (0)")
    p.add_argument("--rtde-nice", type=int, default=-10, help="nice of ur-rtde's SCHED_OTHER threads")
    p.add_argument("--supervisor-priority", type=int, default=0,
                   help="the driver's supervisor thread SCHED_FIFO priority (0: normal)")
    args = p.parse_args()

    sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
    from tests.ur.conftest import EmulatedUR, make_arm

    emu = EmulatedUR(None, ["--rt-priority", str(args.emulator_rt)])
    busy = []
    out: dict = {}
    try:
        arm = make_arm(emu.address, rtde_thread_priority=args.rtde_thread_priority,
                       supervisor_priority=args.supervisor_priority, rtde_process=bool(args.rtde_process),
                       rtde_thread_nice=args.rtde_nice)
        arm.open()
        try:
            # self-bounded, and killed by PID below
            spin = f"import time\nt = time.monotonic() + {args.seconds + 30:g}\nwhile time.monotonic() < t: pass"
            busy = [subprocess.Popen([sys.executable, "-c", spin]) for _ in range(args.busy)]
            stop = threading.Event()
            t = threading.Thread(target=control_thread, args=(arm, args.seconds, args.fifo, out, stop),
                                 name="control")
            t.start()
            t.join(args.seconds + 60)
            stop.set()
            t.join(10)
            st = emu.status()
            out["driver_timing_ms"] = dict(arm.timing)
            out["driver_counters"] = dict(arm.counters)
        finally:
            for b in busy:
                b.kill()
                b.wait()
            arm.close()
        out["emulator_stats"] = st["stats"]
        out["emulator_trips"] = [e["event"] for e in st["events"] if "watchdog:" in e["event"]]
        out["load"] = {"busy": args.busy, "emulator_rt": args.emulator_rt, "fifo": args.fifo,
                       "supervisor_priority": args.supervisor_priority,
                       "rtde_thread_priority": args.rtde_thread_priority,
                       "loadavg_1min": os.getloadavg()[0]}
    finally:
        emu.close()
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
