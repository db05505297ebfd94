"""``vsd emulate ur|dynamixel``: protocol-level hardware emulators on loopback."""

from __future__ import annotations

import importlib

EMULATORS = [("vsd.cli.emulate_ur", "add_parser"), ("vsd.cli.emulate_dynamixel", "add_parser")]


def add_parser(sub) -> None:
    p = sub.add_parser("emulate", help="run a hardware emulator (UR controller, Dynamixel chain)")
    emu = p.add_subparsers(dest="emulator", metavar="EMULATOR")
    for module_name, fn in EMULATORS:
        try:
            module = importlib.import_module(module_name)
        except ImportError as exc:
            if exc.name == module_name:
                continue
            raise
        getattr(module, fn)(emu)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])
