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


def run(args) -> int:
    module = importlib.import_module(f"vsd.bench.{args.name}")
    return int(module.main(args.args) or 0)
