"""``vsd emulate ur``: a loopback UR controller that the unmodified ur-rtde client talks to (see
vsd.sim_drivers.ur_emulator).  Registered under the ``emulate`` group by vsd/cli/emulate.py."""

from __future__ import annotations


def add_parser(subparsers) -> None:
    from vsd.sim_drivers.ur_emulator.cli import add_arguments

    from vsd.cli.helptext import DefaultsHelpFormatter

    p = subparsers.add_parser(
        "ur", formatter_class=DefaultsHelpFormatter, help="emulated Universal Robots controller (RTDE, dashboard, script port) on 127.0.0.N",
        description="Emulate a UR e-Series (5.11, 500 Hz) or CB3 (3.15, 125 Hz) controller on a loopback "
                    "address: RTDE on 30004, dashboard on 29999, script port 30003, and a JSON fault port "
                    "(protective/emergency stop, dropped connections, delayed or dropped data packages).")
    add_arguments(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from vsd.sim_drivers.ur_emulator.cli import run as run_emulator

    return run_emulator(args)
