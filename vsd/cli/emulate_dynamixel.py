"""``vsd emulate dynamixel``: a Protocol 2.0 servo chain behind a pty (see
vsd.sim_drivers.dynamixel_emulator).  Registered under the ``emulate`` group by vsd/cli/emulate.py."""

from __future__ import annotations


def add_parser(subparsers) -> None:
    from vsd.sim_drivers.dynamixel_emulator.cli import add_arguments

    from vsd.cli.helptext import DefaultsHelpFormatter

    p = subparsers.add_parser(
        "dynamixel", formatter_class=DefaultsHelpFormatter, help="emulated Dynamixel X-series servo chain behind a pty",
        description="Emulate a chain of Dynamixel X-series servos (Protocol 2.0) behind a pseudo-terminal; "
                    "open --link with dynamixel-sdk like a USB adapter. Faults can be injected from the "
                    "command line or at run time over the control socket (LINK.ctl, JSON lines).")
    add_arguments(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from vsd.sim_drivers.dynamixel_emulator.cli import run as run_emulator

    return run_emulator(args)
