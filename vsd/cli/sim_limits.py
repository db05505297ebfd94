"""``vsd sim --limits [CONFIG]``: run the case through the daemon's limiter and envelope
(vsd/sim/limits.py), so a case shows what the daemon would do with the law's commands.

CONFIG gives ``robot.rate_hz``, ``[robot.limits]`` and ``[safety.envelope]`` (a file or a
shipped name, as ``vsd run --config``); without it, the embedded default's.  The world frame
is the base frame (the camera is the tool)."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--limits", nargs="?", const="", default=None, metavar="CONFIG",
                   help="apply the daemon's limiter (velocity, acceleration, jerk at robot.rate_hz) and "
                        "[safety.envelope] of CONFIG (default: the embedded default) to the run")


def daemon_limits(args):
    """(DaemonLimits or None, problem or None) for ``args.limits``."""
    if args.limits is None:
        return None, None
    from vsd.config import load_config
    from vsd.errors import ConfigError, VsdError
    from vsd.sim.limits import DaemonLimits

    try:
        if args.limits:
            from vsd.shipped import resolve_config

            cfg = load_config(resolve_config(args.limits))
        else:
            cfg = load_config(None)
        return DaemonLimits(cfg), None
    except ConfigError as exc:
        return None, f"--limits {args.limits or '(default)'}: {exc}"
    except (OSError, VsdError) as exc:
        return None, f"--limits {args.limits}: {exc}"
