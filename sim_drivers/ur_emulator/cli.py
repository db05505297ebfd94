"""Command line of the UR controller emulator (``vsd emulate ur`` and ``python -m``).

The start pose: ``--q`` (6 joint angles, deg), or ``--tcp-pose`` (x y z rx ry rz, m and
rotation vector rad), or ``--config FILE`` (a vsd config: its ``sim.b_T_e0`` TCP pose), in
that order of precedence; the pose is reached by numerical IK.  Without any, the arm starts at
the embedded default config's ``sim.b_T_e0``.  Prints ``READY <address>`` on stdout once every
port listens; SIGTERM / SIGINT stop it.
"""

from __future__ import annotations

import argparse
import errno
import math
import signal
import sys
import threading
import time

import numpy as np

FAULT_NAMES = ("protective_stop", "emergency_stop", "release_emergency_stop", "stop_program",
               "drop_connections", "stall", "set_latency", "set_drop_rate", "set_input_latency")
_FAULT_ARG = {"drop_connections": "refuse_s", "stall": "seconds", "set_latency": "seconds",
              "set_drop_rate": "rate", "set_input_latency": "seconds"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--address", default="127.0.0.1",
                   help="loopback address to bind (one emulator per 127.0.0.N; the ports are fixed)")
    p.add_argument("--controller-version", choices=("5.11", "3.15"), default="5.11",
                   help="5.11: e-Series, 500 Hz; 3.15: CB3, 125 Hz")
    p.add_argument("--model", choices=("ur5e", "ur10e", "ur5", "ur10"), default=None,
                   help="arm model (default ur5e for 5.11, ur5 for 3.15)")
    p.add_argument("--q", type=float, nargs=6, metavar="DEG", help="initial joint angles (deg)")
    p.add_argument("--tcp-pose", type=float, nargs=6, metavar="V",
                   help="initial TCP pose x y z rx ry rz (m, rotation vector rad)")
    p.add_argument("--config", help="vsd config whose sim.b_T_e0 is the initial TCP pose")
    p.add_argument("--tcp-offset", type=float, nargs=6, metavar="V", default=None,
                   help="TCP in the flange frame x y z rx ry rz (default: the flange)")
    p.add_argument("--fault-port", type=int, default=None, help="JSON fault-control port (default 30200)")
    p.add_argument("--unlock-delay", type=float, default=5.0,
                   help="seconds after a protective stop before it may be unlocked (real: 5)")
    p.add_argument("--fault", action="append", default=[], metavar="NAME[:VALUE]@T",
                   help=f"schedule a fault T s after start; NAME in {', '.join(FAULT_NAMES)}")
    p.add_argument("--seed", type=int, default=0, help="seed of the data-drop fault")
    p.add_argument("--no-echo-registers", action="store_true",
                   help="do not echo applied speedL targets in output registers 12/13")
    p.add_argument("--rt-priority", type=int, default=0,
                   help="SCHED_FIFO priority of the control-cycle and RTDE threads (0: normal)")
    p.add_argument("--duration", type=float, default=None, help="exit after this many seconds")
    p.add_argument("--parent-pid", type=int, default=None,
                   help="exit when this process is gone (set by the test/driver launcher)")


def parse_fault(spec: str) -> tuple[float, str, dict]:
    """``name[:value]@t`` -> (t, name, args); raises ValueError with a one-line reason."""
    head, sep, at = spec.partition("@")
    if not sep:
        raise ValueError(f"--fault {spec!r}: missing @TIME")
    name, _, value = head.partition(":")
    if name not in FAULT_NAMES:
        raise ValueError(f"--fault {spec!r}: unknown fault {name!r} (known: {', '.join(FAULT_NAMES)})")
    t = float(at)
    args = {}
    if value:
        if name not in _FAULT_ARG:
            raise ValueError(f"--fault {spec!r}: {name} takes no value")
        args[_FAULT_ARG[name]] = float(value)
    return t, name, args


def initial_joints(args, model_name: str, flange_T_tcp) -> tuple[np.ndarray, float]:
    """(q0, IK residual) from the command line."""
    from vsd.geometry.se3 import hom, rot_from_thetau

    from .kinematics import MODELS, inverse

    model = MODELS[model_name]
    if args.q is not None:
        return np.radians(np.array(args.q, dtype=float)), 0.0
    if args.tcp_pose is not None:
        v = np.array(args.tcp_pose, dtype=float)
        goal = hom(rot_from_thetau(v[3:]), v[:3])
    else:
        from vsd.config import load_config

        goal = load_config(args.config).sim.b_T_e0
    return inverse(model, goal, flange_T_tcp=flange_T_tcp)


def run(args) -> int:
    from vsd.geometry.se3 import hom, rot_from_thetau

    from .emulator import EmulatorOptions, URControllerEmulator, set_fifo
    from .fault_port import DEFAULT_PORT

    model = args.model or ("ur5e" if args.controller_version == "5.11" else "ur5")
    try:
        faults = [parse_fault(s) for s in args.fault]
    except ValueError as exc:
        print(f"vsd emulate ur: {exc}", file=sys.stderr)
        return 2
    tcp = None
    if args.tcp_offset is not None:
        o = np.array(args.tcp_offset, dtype=float)
        tcp = hom(rot_from_thetau(o[3:]), o[:3])
    try:
        q0, residual = initial_joints(args, model, tcp)
    except Exception as exc:  # a config error is one line
        print(f"vsd emulate ur: initial pose: {exc}", file=sys.stderr)
        return 2
    if residual > 1e-4:
        print(f"vsd emulate ur: initial TCP pose not reachable by a {model} "
              f"(IK residual {residual:.3g})", file=sys.stderr)
        return 2
    opts = EmulatorOptions(address=args.address, controller_version=args.controller_version,
                           model=model, q0=q0, flange_T_tcp=tcp,
                           fault_port=args.fault_port or DEFAULT_PORT,
                           unlock_delay_s=args.unlock_delay, seed=args.seed,
                           echo_registers=not args.no_echo_registers, scheduled_faults=faults,
                           rt_priority=args.rt_priority)
    # Every thread of the emulator at the cycle's priority, not only the cycle and the RTDE
    # threads: they share one GIL, and a SCHED_OTHER thread holding it (dashboard, script port,
    # fault port, acceptors) while preempted by other load held the FIFO cycle back (measured in a
    # quiet flood-only soak: a tick 98.9 ms late, an RTDE send gap of 109 ms).  Threads made
    # from here on inherit it.
    set_fifo(args.rt_priority)
    emu = None
    for attempt in range(50):  # a predecessor on this address may still be closing its sockets
        try:
            emu = URControllerEmulator(opts)
            break
        except OSError as exc:
            if exc.errno != errno.EADDRINUSE or attempt == 49:
                print(f"vsd emulate ur: cannot bind {args.address}: {exc.strerror or exc}", file=sys.stderr)
                return 1
            time.sleep(0.1)
    stop = lambda *_: emu._stop.set()  # noqa: E731
    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    emu.start()
    if args.parent_pid:
        threading.Thread(target=_watch_parent, args=(args.parent_pid, emu), daemon=True).start()
    q_deg = ", ".join(f"{math.degrees(x):.2f}" for x in q0)
    print(f"ur-emulator: {model} controller {emu.ctrl.version.polyscope} at {args.address} "
          f"({emu.ctrl.rate_hz:g} Hz), q0 = [{q_deg}] deg, fault port {opts.fault_port}",
          file=sys.stderr, flush=True)
    print(f"READY {args.address}", flush=True)
    try:
        emu.wait(args.duration)
    finally:
        emu.close()
    return 0


def _watch_parent(pid: int, emu) -> None:
    """Stop when the launching process is gone, so a killed test run leaves no emulator bound."""
    import os

    while not emu.wait(0.5):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            emu._stop.set()
            return
        except PermissionError:
            pass
        if os.getppid() != pid:
            emu._stop.set()
            return


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m vsd.sim_drivers.ur_emulator",
                                description="Loopback UR controller emulator for the real ur-rtde client")
    add_arguments(p)
    return run(p.parse_args(argv))
