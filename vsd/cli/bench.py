"""``vsd bench <name> [args]``: the benchmarks in vsd.bench (loop, laws, tracker, ur, ...)."""

from __future__ import annotations

import argparse
import importlib
import pkgutil

import vsd.bench


def available() -> list[str]:
    return sorted(m.name for m in pkgutil.iter_modules(vsd.bench.__path__) if not m.name.startswith("_"))


def add_parser(sub) -> None:
    names = available()
    p = sub.add_parser("bench", help=f"measure this PC ({', '.join(names)})")
    p.add_argument("name", choices=names, help="which benchmark")
    p.add_argument("args", nargs=argparse.REMAINDER, help="the benchmark's own arguments (see vsd bench NAME --help)")
    p.set_defaults(func=run)


def json_output(argv: list[str]) -> str | None:
    """The value of ``--json FILE`` (or ``--json=FILE``) in a benchmark's arguments."""
    for i, a in enumerate(argv):
        if a == "--json" and i + 1 < len(argv):
            return argv[i + 1]
        if a.startswith("--json="):
            return a.split("=", 1)[1]
    return None


def run(args) -> int:
    """Exit 0 every target met (or none), 1 a target failed, 2 a usage error (vsd.bench)."""
    import sys

    from vsd.cli.paths import output_path_problem

    problem = output_path_problem("--json", json_output(args.args))
    if problem:  # checked before minutes of measuring, not after
        print(f"vsd bench {args.name}: {problem}", file=sys.stderr)
        return 2
    module = importlib.import_module(f"vsd.bench.{args.name}")
    return int(module.main(args.args) or 0)
