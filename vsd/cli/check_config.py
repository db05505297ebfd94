"""``vsd check-config FILE`` (and ``vsd run --dry-run``): validate a config and read the
hardware without moving it (vsd/ops/dry_run.py).  Exit 0: ready to run; 1: the hardware
could not be read, or what it reports would stop a run (one line per problem); 2: the config
is invalid (one line naming the key)."""

from __future__ import annotations

import json
import sys


def add_parser(sub) -> None:
    p = sub.add_parser("check-config", help="validate a config and read its hardware without moving it",
                       description="Validate the config; connect to the robot read-only (no motion, no torque "
                                   "change), read the camera for a second, run the tracker once; report the "
                                   "pose, joints, limits, frame rate and stamps, the target, and whether the "
                                   "goal lies inside [safety.envelope].")
    p.add_argument("config", metavar="FILE", help="TOML config file, or the name of a shipped one")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value (TOML syntax), as vsd run --set")
    p.add_argument("--json", metavar="FILE", help="also write the report as JSON ('-' = stdout)")
    p.set_defaults(func=run)


def check(config_path: str | None, overrides: list[str], json_path: str | None = None) -> int:
    from vsd.cli.run import parse_overrides
    from vsd.config import load_config
    from vsd.errors import ConfigError, DriverNotFound, VsdError
    from vsd.ops.dry_run import dry_run
    from vsd.shipped import resolve_config

    try:
        cfg = load_config(resolve_config(config_path), parse_overrides(overrides))
        report = dry_run(cfg)
    except ConfigError as exc:
        print(f"vsd check-config: {exc}", file=sys.stderr)
        return 2
    except DriverNotFound as exc:
        print(f"vsd check-config: {exc}", file=sys.stderr)
        return 2
    except (VsdError, OSError) as exc:
        print(f"vsd check-config: {exc}", file=sys.stderr)
        return 1
    out = sys.stderr if json_path == "-" else sys.stdout
    for line in report.lines:
        print(line, file=out)
    for p in report.problems:
        print(f"problem: {p}", file=out)
    if json_path:
        text = json.dumps(report.data, default=float)
        if json_path == "-":
            sys.stdout.write(text + "\n")
        else:
            with open(json_path, "w") as f:
                f.write(text + "\n")
    return 1 if report.problems else 0


def run(args) -> int:
    return check(args.config, args.set, args.json)
