"""``vsd soak``: a fault-injection soak of the real daemon on emulated or simulated hardware."""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path


def add_parser(sub) -> None:
    p = sub.add_parser("soak", help="fault-injection soak of the real daemon (vsd run) on emulated hardware")
    p.add_argument("--robot", choices=("ur", "dynamixel", "sim"), required=True,
                   help="ur: configs/ur-emulated.toml; dynamixel: configs/ptu-emulated.toml; "
                        "sim: the embedded simulated default")
    p.add_argument("--duration", type=float, required=True, metavar="S",
                   help="seconds of faults (the soak then stops the daemon; set-up and the last "
                        "fault's recovery come on top)")
    p.add_argument("--seed", type=int, default=0, help="seed of the fault schedule")
    p.add_argument("--json", metavar="OUT", help="write the report as JSON")
    p.add_argument("--config", help="daemon config (default: the robot's example config)")
    p.add_argument("--light", action="store_true",
                   help="no SCHED_FIFO and no spin for the daemon (shared CI machines; the emulators keep "
                        "theirs: they stand in for hardware)")
    p.add_argument("--faults", metavar="NAME,...", help="only these faults (default: every fault of the robot)")
    p.add_argument("--workdir", help="where the daemon's and emulators' logs go (default: a new temp dir)")
    p.set_defaults(func=run)


def run(args) -> int:
    from vsd.soak.report import format_table
    from vsd.soak.runner import Soak

    if args.duration <= 0 or args.duration != args.duration or args.duration > 86400:
        print("vsd soak: --duration must be in (0, 86400] s", file=sys.stderr)
        return 2
    workdir = Path(args.workdir) if args.workdir else Path(tempfile.mkdtemp(prefix=f"vsd-soak-{args.robot}-"))
    workdir.mkdir(parents=True, exist_ok=True)
    try:
        only = [x.strip() for x in args.faults.split(",") if x.strip()] if args.faults else None
        soak = Soak(args.robot, args.duration, seed=args.seed, light=args.light, workdir=workdir,
                    config=args.config, only=only)
    except (FileNotFoundError, ValueError) as exc:
        print(f"vsd soak: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # a config error is one line
        print(f"vsd soak: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    rep = soak.execute()
    print(format_table(rep))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rep, f, indent=1, default=str)
    return 0 if rep["ok"] else 1
