"""``vsd replay``: the control step run again on a recording (nothing moves, no driver opened).

    vsd replay FILE.mcap [--law L] [--gain G] [--set KEY=VALUE ...] [--json OUT]
               [--record OUT.mcap] [--plot OUT.png] [--kernels numpy|compiled|auto]
               [--measurements auto|frames|recorded] [--tolerance T] [--allow-truncated]

With the recorded config, every recorded command is reproduced to ``--tolerance`` (1e-9), or
the first divergence is reported (cycle, field, both values).  With ``--law``, ``--gain`` or
``--set`` (e.g. ``--set vision.tracker='"esm"'`` on raw frames) it tells what would have been
commanded at the recorded robot states.

Exit codes: 0 replayed (reproduced, or overrides given); 1 the recorded config did not
reproduce the recorded commands; 2 usage, a bad or truncated file, a bad override (one line).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def add_parser(subparsers) -> argparse.ArgumentParser:
    from vsd.control.laws import LAWS

    p = subparsers.add_parser(
        "replay", help="run processing and the control step again on a recording (nothing moves)",
        description="Replay a `vsd run --record` MCAP file: the recorded config (plus overrides), the "
                    "recorded robot states and timing, the tracker on raw frames when recorded.",
        epilog="exit codes: 0 replayed (every command reproduced, or overrides given); 1 the recorded "
               "config did not reproduce the recorded commands (the first divergence is printed); 2 usage, "
               "a bad, damaged or truncated file, a bad override (one line)")
    p.add_argument("file", metavar="FILE.mcap", help="the recording")
    p.add_argument("--law", choices=sorted(LAWS), help="replay with another control law")
    p.add_argument("--gain", type=float,
                   help="replay with another fixed gain lambda [1/s] (replaces a recorded adaptive gain)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value (TOML syntax), as for vsd run")
    p.add_argument("--json", metavar="OUT", help="write the summary and per-cycle commands as JSON ('-' = stdout)")
    p.add_argument("--plot", metavar="OUT.png", help="plot recorded against replayed commands")
    p.add_argument("--record", metavar="OUT.mcap", help="write the replayed commands as an MCAP file")
    p.add_argument("--kernels", choices=("numpy", "compiled", "auto"), default="numpy",
                   help="the step's implementation (default numpy, the reference; compiled agrees to rounding)")
    p.add_argument("--measurements", choices=("auto", "frames", "recorded"), default="auto",
                   help="auto: re-run the tracker on raw frames when recorded, else the recorded measurements")
    p.add_argument("--tolerance", type=float, default=None, metavar="T",
                   help="reproduction tolerance on each command value (default 1e-9)")
    p.add_argument("--follow", action="store_true",
                   help="continue into the files the recorder rotated to (FILE.1.mcap, FILE.2.mcap, ...)")
    p.add_argument("--allow-truncated", action="store_true",
                   help="replay the readable part of a recording that was not closed (killed recorder)")
    p.set_defaults(func=run)
    return p


def _fail(msg: str) -> int:
    print(f"vsd replay: {msg}", file=sys.stderr)
    return 2


def overrides_from(args) -> dict:
    """The config overrides of ``--set``, ``--law``, ``--gain`` (ConfigError for a bad item)."""
    from vsd.cli.run import parse_overrides
    from vsd.config import merge

    out = parse_overrides(args.set)
    direct: dict = {}
    if args.law is not None:
        direct.setdefault("control", {})["law"] = args.law
    if args.gain is not None:
        direct.setdefault("control", {})["gain"] = args.gain
    return merge(out, direct)


def describe(res) -> str:
    """The result in a few lines (what was replayed, whether it reproduced)."""
    from vsd.replay.engine import flat_overrides

    s = res.summary()
    src = (f"measurements re-made by the {res.tracker} tracker from {res.frames_processed} raw frames"
           + (f" ({res.frames_missing} missing: recorded measurements used)" if res.frames_missing else "")
           if res.measurements == "frames" else "the recorded measurements")
    t = res.t_s
    a = res.adaptive_gain
    gain = (f"adaptive gain ({a['lambda_0']:g} -> {a['lambda_inf']:g}, slope {a['slope_0']:g})" if a
            else f"gain {res.gain:g}")
    where = res.path if len(res.files) < 2 else f"{res.path} and {len(res.files) - 1} rotated file(s) after it"
    lines = [f"replayed {len(res.cycles)} cycles (t = {t[0]:.3f} .. {t[-1]:.3f} s) of {where}: law {res.law}, "
             f"{gain}, {src}, {res.kernels} step"]
    diff = s["max_abs_command_difference"]
    if res.overrides:
        over = ", ".join(f"{k}={v}" for k, v in flat_overrides(res.overrides))
        lines.append(f"with {over}: commands differ from the recorded ones by up to {diff:.3g}"
                     + (f" (first beyond tolerance: {res.first_divergence.line()})" if res.first_divergence else ""))
    elif res.reproduced:
        lines.append(f"reproduced every recorded command (max difference {diff:.3g})")
    else:
        if res.first_measurement_divergence is not None:
            lines.append(f"first measurement divergence: {res.first_measurement_divergence.line()}")
        if res.first_divergence is not None:
            lines.append(f"first command divergence: {res.first_divergence.line()}")
    lines.extend(f"note: {n}" for n in res.notes)
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from vsd.errors import ConfigError
    from vsd.replay.engine import TOLERANCE, ReplayOptions, replay
    from vsd.replay.recording import RecordingError, open_recording

    tol = TOLERANCE if args.tolerance is None else args.tolerance
    if not tol >= 0:
        return _fail(f"--tolerance must be >= 0, got {args.tolerance}")
    if args.gain is not None and not args.gain > 0:
        return _fail(f"--gain must be > 0, got {args.gain}")
    for name, out in (("--record", args.record), ("--plot", args.plot)):
        if out and Path(out).resolve() == Path(args.file).resolve():
            return _fail(f"{name} would overwrite the recording")
    try:
        overrides = overrides_from(args)
        rec = open_recording(args.file, allow_truncated=args.allow_truncated, follow=args.follow)
        use = {"auto": "auto", "frames": "always", "recorded": "never"}[args.measurements]
        res = replay(rec, ReplayOptions(overrides=overrides, kernels=args.kernels, use_frames=use, tol=tol))
    except ConfigError as exc:
        return _fail(str(exc))
    except RecordingError as exc:
        return _fail(str(exc))
    out = sys.stderr if args.json == "-" else sys.stdout
    print(describe(res), file=out)
    if args.json:
        text = json.dumps(res.to_json(), allow_nan=False)
        if args.json == "-":
            sys.stdout.write(text + "\n")
        else:
            Path(args.json).write_text(text + "\n")
    if args.plot:
        from vsd.replay.plot import plot_replay

        plot_replay(res, args.plot)
    if args.record:
        from vsd.replay.record import write_replay

        try:
            write_replay(rec, res, args.record)
        except (OSError, RuntimeError) as exc:
            return _fail(f"--record {args.record}: {exc}")
    return 0 if (res.reproduced or overrides) else 1
