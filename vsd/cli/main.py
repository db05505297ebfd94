"""The ``vsd`` command line: one module per command group, registered here.

Exit codes: 0 ok, 1 hardware/runtime failure, 2 usage or config error (one line on stderr).
Global options (before or after the command): --version, --log-level LEVEL, -v (debug).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

LOG_LEVELS = ("debug", "info", "warning", "error")

# (module, function) pairs; each function registers its subcommand(s) on the subparsers.
COMMAND_MODULES = [
    ("vsd.cli.run", "add_parser"),
    ("vsd.cli.check_config", "add_parser"),
    ("vsd.cli.sim", "add_parser"),
    ("vsd.cli.replay", "add_parser"),
    ("vsd.cli.bench", "add_parser"),
    ("vsd.cli.emulate", "add_parser"),
    ("vsd.cli.calibrate", "add_parser"),
    ("vsd.cli.client", "add_parsers"),
    ("vsd.cli.plant", "add_parser"),
    ("vsd.cli.soak", "add_parser"),
    ("vsd.cli.completion", "add_parser"),
]


def version() -> str:
    """The installed distribution's version (the package's own when not installed)."""
    from importlib import metadata

    try:
        return metadata.version("vsd")
    except metadata.PackageNotFoundError:
        import vsd

        return vsd.__version__


def add_logging_options(p: argparse.ArgumentParser, default) -> None:
    """--log-level and -v on ``p``; subcommands get default=SUPPRESS so that a value given
    before the command is not reset by the subcommand's parser."""
    p.add_argument("--log-level", choices=LOG_LEVELS, default=default,
                   help="log messages from this level up (default: info for vsd run, warning otherwise)")
    p.add_argument("-v", "--verbose", action="store_const", const="debug", dest="log_level", default=default,
                   help="debug logging (same as --log-level debug)")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vsd", description="Visual-servo controller daemon: the control loop "
                                "on a robot and a camera, its simulator, emulators, benchmarks and clients.")
    p.add_argument("--version", action="version", version=f"vsd {version()}")
    add_logging_options(p, None)
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for module_name, fn in COMMAND_MODULES:
        try:
            module = importlib.import_module(module_name)
        except ImportError as exc:
            if exc.name == module_name:  # that command group is not installed in this build
                continue
            raise
        getattr(module, fn)(sub)
    from vsd.cli.helptext import walk

    for path, parser in walk(p):
        if path and not any("--log-level" in a.option_strings for a in parser._actions):
            add_logging_options(parser, argparse.SUPPRESS)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.log_level:
        # child processes (vision, bus, emulators) read it too: they are started from this one
        os.environ["VSD_LOG_LEVEL"] = args.log_level
    if args.command != "run":  # vsd run installs its own handler (journald-aware, off-thread)
        level = getattr(logging, (args.log_level or os.environ.get("VSD_LOG_LEVEL") or "warning").upper(),
                        logging.WARNING)
        logging.basicConfig(format="vsd: %(levelname)s: %(name)s: %(message)s")
        logging.getLogger().setLevel(level)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
