"""``vsd sim --target-motion ...``: the daemon's control step following a moving target offline
(vsd/sim/tracking.py), with the tracking error's summary, JSON and plot.

    vsd sim --target-motion circle|line|step|random-walk|none [--robot arm|ptu]
            [--speed M/S] [--radius M] [--period S] [--step M] [--observer none|lowpass|kalman[,...]]
            [--lq] [--latency S] [--pixel-noise PX] [--fps HZ] [--outlier-every N]
            [--duration S] [--steady-from S] [--seed N] [--json FILE] [--plot FILE]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

OPTIONS = ("robot", "speed", "radius", "period", "step", "observer", "lq", "latency", "pixel_noise", "fps",
           "outlier_every", "duration", "steady_from", "seed")


def add_arguments(p: argparse.ArgumentParser) -> None:
    from vsd.sim.tracking import MOTIONS, ROBOTS

    g = p.add_argument_group("moving target (with --target-motion; no --case or --law)")
    g.add_argument("--target-motion", choices=MOTIONS, default=None,
                   help="follow a moving target with the daemon's control step on the simulated robot")
    g.add_argument("--robot", choices=ROBOTS, default="arm", help="simulated UR-like arm (default) or pan-tilt unit")
    g.add_argument("--speed", type=float, default=0.1, help="line speed / random-walk speed scale [m/s] (0.1)")
    g.add_argument("--radius", type=float, default=0.03, help="circle radius [m] (0.03)")
    g.add_argument("--period", type=float, default=2.0, help="circle period [s] (2.0: 0.5 Hz)")
    g.add_argument("--step", type=float, default=0.02, help="step size [m] at 1 s (0.02)")
    g.add_argument("--observer", default="kalman",
                   help="none, lowpass (today's estimate) or kalman; comma-separated to compare (kalman)")
    g.add_argument("--lq", action="store_true", help="the LQ servo ([control.lq]) instead of the law's gain")
    g.add_argument("--latency", type=float, default=0.05, help="capture to control step [s] (0.05)")
    g.add_argument("--pixel-noise", type=float, default=0.5, help="image noise, 1 sigma [px] (0.5)")
    g.add_argument("--fps", type=float, default=30.0, help="camera frame rate [Hz] (30)")
    g.add_argument("--outlier-every", type=int, default=0, metavar="N",
                   help="shift every N-th frame by 10 px (0: never)")
    g.add_argument("--duration", type=float, default=8.0, help="simulated time [s] (8)")
    g.add_argument("--steady-from", type=float, default=4.0, help="steady state from this time [s] (4)")
    g.add_argument("--seed", type=int, default=0, help="noise and random-walk seed (0)")


def _problem(args) -> str | None:
    from vsd.cli.paths import output_path_problem, plot_formats
    from vsd.sim.tracking import OBSERVERS

    if args.law or args.compare or args.case or args.case_file:
        return "--target-motion runs the daemon's controller on the simulated robot: no --law, --compare or --case"
    for name in ("speed", "radius", "period", "latency", "pixel_noise", "fps", "duration"):
        v = getattr(args, name)
        ok = v >= 0 if name in ("latency", "speed", "radius") else v > 0
        if not (ok and v < 1e6):
            return f"--{name.replace('_', '-')} must be {'>= 0' if name in ('latency', 'speed', 'radius') else '> 0'}, got {v}"
    if args.pixel_noise > 100:
        return f"--pixel-noise must be <= 100, got {args.pixel_noise}"
    if not 0 <= args.steady_from < args.duration:
        return "--steady-from must be in [0, --duration)"
    if args.outlier_every < 0:
        return f"--outlier-every must be >= 0, got {args.outlier_every}"
    names = [n.strip() for n in args.observer.split(",") if n.strip()]
    bad = [n for n in names if n not in OBSERVERS]
    if bad or not names:
        return f"--observer: unknown {bad[0] if bad else ''!r} (known: {', '.join(OBSERVERS)})"
    if args.plot:
        problem = output_path_problem("--plot", args.plot, plot_formats())
        if problem:
            return problem
    return None if args.json == "-" else output_path_problem("--json", args.json)


def run(args) -> int:
    from vsd.sim.tracking import CameraModel, TargetMotion, run_tracking

    problem = _problem(args)
    if problem:
        print(f"vsd sim: {problem}", file=sys.stderr)
        return 2
    motion = TargetMotion(kind=args.target_motion, speed_mps=args.speed, radius_m=args.radius,
                          period_s=args.period, step_m=args.step, seed=args.seed)
    cam = CameraModel(fps=args.fps, latency_s=args.latency, pixel_noise_px=args.pixel_noise,
                      outlier_every=args.outlier_every, seed=args.seed)
    out = sys.stderr if args.json == "-" else sys.stdout
    results, summaries = [], []
    for obs in [n.strip() for n in args.observer.split(",") if n.strip()]:
        r = run_tracking(args.robot, motion, obs, args.lq, cam, args.duration)
        s = r.summary(args.steady_from, 2.0)
        results.append(r)
        summaries.append(s)
        lock = "never" if s["time_to_lock_s"] is None else f"{s['time_to_lock_s']:.2f} s"
        print(f"{args.robot} {args.target_motion:11s} {obs + (' + LQ' if args.lq else ''):12s} steady RMS "
              f"{s['rms_px']:8.3f} px  max {s['max_px']:8.3f} px  lock (<= 2 px) {lock}  lost frames "
              f"{s['frames_lost']}  rejected {s['rejected']}", file=out)
    if args.json:
        doc = {"robot": args.robot, "target_motion": args.target_motion,
               "options": {k: getattr(args, k) for k in OPTIONS},
               "runs": [{**s, "t_s": r.t_s, "error_px": r.error_px, "tool_m": r.tool_m}
                        for r, s in zip(results, summaries)]}
        from vsd.telemetry.codec import dumps

        text = dumps(doc)
        if args.json == "-":
            sys.stdout.write(text + "\n")
        else:
            Path(args.json).write_text(text + "\n")
    if args.plot:
        from vsd.sim.plot_tracking import plot_tracking

        title = (f"{args.robot}, target {args.target_motion}: {args.fps:g} fps, {1000 * args.latency:g} ms latency, "
                 f"{args.pixel_noise:g} px noise")
        plot_tracking(results, args.plot, title)
    return 0
