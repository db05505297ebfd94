"""The ``vsd`` command line: one module per command group, registered here.

Exit codes: 0 ok, 1 hardware/runtime failure, 2 usage or config error (one line on stderr).
"""

from __future__ import annotations

import argparse
import importlib
import sys

# (module, function) pairs; each function registers its subcommand(s) on the subparsers.
COMMAND_MODULES = [
    ("vsd.cli.run", "add_parser"),
    ("vsd.cli.sim", "add_parser"),
    ("vsd.cli.replay", "add_parser"),
    ("vsd.cli.bench", "add_parser"),
    ("vsd.cli.emulate", "add_parser"),
    ("vsd.cli.calibrate", "add_parser"),
    ("vsd.cli.client", "add_parsers"),
    ("vsd.cli.soak", "add_parser"),
]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vsd", description="visual-servo controller daemon")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for module_name, fn in COMMAND_MODULES:
        try:
            module = importlib.import_module(module_name)
        except ImportError as exc:
            if exc.name == module_name:  # that command group is not installed in this build
                continue
            raise
        getattr(module, fn)(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
