"""``vsd sim``: the closed loop offline, no realtime pacing, with JSON and the course's plots.

    vsd sim --law LAW (--case CASE | --case-file FILE) [--gain G] [--dt S]
            [--max-iterations N] [--json FILE] [--plot FILE] [--render [--tracker NAME]]
            [--record FILE.mcap [--record-images jpeg|raw|none]] [--limits [CONFIG]]
            [--mount hand|fixed]
    vsd sim --compare (--case CASE | --case-file FILE) --plot FILE [--json FILE]
    vsd sim --target-motion MOTION [options]   (a moving target: vsd/cli/sim_tracking.py)

Exit codes: 0 the simulation ran (whether the law converged is in the output), 2 usage or
case-file error (one line naming the key).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from vsd.control.laws import CAMERA_LAWS, LAWS
from vsd.errors import ConfigError


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "sim", help="offline closed-loop simulation of a control law (JSON, plots)",
        description="Run a control law in closed loop on a simulated camera, without realtime "
                    "pacing: the course's cases (general, symmetric) or a case file.")
    p.add_argument("--law", choices=sorted(LAWS), help="control law to run")
    p.add_argument("--compare", action="store_true",
                   help="run every camera law on the case, side by side (needs --plot or --json)")
    p.add_argument("--laws", default=None,
                   help="with --compare: comma-separated subset of laws (default: all camera laws)")
    src = p.add_mutually_exclusive_group()  # one of them, or --target-motion (checked in run)
    src.add_argument("--case", choices=("general", "symmetric"), help="a built-in course case")
    src.add_argument("--case-file", metavar="FILE", help="a case file (TOML; format in the README)")
    p.add_argument("--gain", type=float, default=None, help="lambda [1/s] (default: the case's)")
    p.add_argument("--dt", type=float, default=None,
                   help="seconds a command is applied per iteration (default: the case's)")
    p.add_argument("--max-iterations", type=int, default=None, help="iteration budget")
    p.add_argument("--delay", type=int, default=0, metavar="N",
                   help="measurement delay in iterations (the law sees the image N iterations old)")
    p.add_argument("--delay-aware", action="store_true",
                   help="clamp the gain to the oscillation-free bound for dt and the delay")
    p.add_argument("--adaptive-gain", type=float, nargs=3, metavar=("L0", "LINF", "SLOPE0"),
                   default=None, help="adaptive gain lambda(||e||_inf) instead of --gain")
    p.add_argument("--startup-tau", type=float, default=0.0, metavar="S",
                   help="start-up continuity time constant [s] (0: off, the course's setting)")
    p.add_argument("--rcond", type=float, default=None,
                   help="pseudo-inverse threshold (relative singular value; default 1e-6)")
    p.add_argument("--depth", choices=("true", "estimate", "constant"), default="true",
                   help="the point depths the law gets: the measurement's (true), estimated from the "
                        "camera's own motion (estimate, as MVTB's depthest), or the goal's Z* (constant)")
    p.add_argument("--depth-smoothing", type=float, default=0.0, metavar="S",
                   help="with --depth estimate: first-order filter weight of the previous estimate [0, 1)")
    p.add_argument("--mount", choices=("hand", "fixed"), default=None,
                   help="camera on the hand, or fixed in the base watching a target the tool carries "
                        "(eye-to-hand, same relative start; default: the case's [mount], else hand)")
    p.add_argument("--tolerance-px", type=float, default=1.0,
                   help="convergence: every point within this many pixels of its goal")
    p.add_argument("--render", action="store_true",
                   help="rendered camera and a real tracker instead of the ideal camera")
    p.add_argument("--tracker", default=None, choices=("dots", "esm", "lk", "klt"),
                   help="with --render: the dot target and the dot tracker (default), or a textured "
                        "target tracked by ESM, LK or KLT")
    p.add_argument("--json", metavar="FILE", help="write the results as JSON ('-' = stdout)")
    p.add_argument("--record", metavar="FILE.mcap",
                   help="write the run as an MCAP file on the channels of a vsd run recording (Foxglove)")
    p.add_argument("--record-images", choices=("jpeg", "raw", "none"), default="jpeg",
                   help="with --record: the frames as JPEG (default), lossless raw, or none")
    p.add_argument("--plot", metavar="FILE",
                   help="write the plot (PNG/SVG/PDF): 3-D path, image trajectories, error and camera "
                        "velocity versus time; with --render also rendered frames with the features")
    from vsd.cli import sim_tracking

    sim_tracking.add_arguments(p)
    from vsd.cli import sim_limits

    sim_limits.add_arguments(p)
    p.set_defaults(func=run)
    return p


def _output_problem(args) -> str | None:
    """--plot and --json checked before the simulation runs (type, folder, permission)."""
    from vsd.cli.paths import output_path_problem, plot_formats

    if args.plot:
        problem = output_path_problem("--plot", args.plot, plot_formats())
        if problem:
            return problem
    return None if args.json == "-" else output_path_problem("--json", args.json)


def _usage(msg: str) -> int:
    print(f"vsd sim: {msg}", file=sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    from vsd.control.pinv import RCOND
    from vsd.sim.cases import builtin_case, load_case_file
    from vsd.sim.closed_loop import GainSchedule, simulate

    if getattr(args, "target_motion", None):
        from vsd.cli import sim_tracking

        return sim_tracking.run(args)
    if not (args.case or args.case_file):
        return _usage("give one of --case CASE or --case-file FILE (or --target-motion)")
    if args.compare == bool(args.law):
        return _usage("give exactly one of --law LAW or --compare")
    if args.compare and not (args.plot or args.json):
        return _usage("--compare needs --plot FILE or --json FILE")
    if args.record and args.compare:
        return _usage("--record writes one run: give --law LAW, not --compare")
    if args.record and Path(args.record).exists():
        return _usage(f"--record: {args.record} exists (never overwritten)")
    for name, value, lo in (("--gain", args.gain, 0.0), ("--dt", args.dt, 0.0),
                            ("--rcond", args.rcond, 0.0), ("--tolerance-px", args.tolerance_px, 0.0)):
        if value is not None and not value > lo:
            return _usage(f"{name} must be > {lo:g}, got {value}")
    if args.max_iterations is not None and args.max_iterations < 1:
        return _usage(f"--max-iterations must be >= 1, got {args.max_iterations}")
    if args.delay < 0:
        return _usage(f"--delay must be >= 0, got {args.delay}")
    if args.startup_tau < 0:
        return _usage(f"--startup-tau must be >= 0, got {args.startup_tau}")
    if args.adaptive_gain is not None:
        l0, linf, slope = args.adaptive_gain
        if not (l0 >= linf > 0 and slope >= 0):
            return _usage("--adaptive-gain needs L0 >= LINF > 0 and SLOPE0 >= 0")
    if not 0.0 <= args.depth_smoothing < 1.0:
        return _usage(f"--depth-smoothing must be in [0, 1), got {args.depth_smoothing:g}")
    if args.depth_smoothing and args.depth != "estimate":
        return _usage("--depth-smoothing applies to --depth estimate only")
    if args.tracker is not None and not args.render:
        return _usage(f"--tracker {args.tracker} needs --render (the ideal camera has no tracker)")
    problem = _output_problem(args)
    if problem:
        return _usage(problem)
    try:
        if args.case:
            case = builtin_case(args.case)
        else:
            from vsd.shipped import resolve_case

            case = load_case_file(resolve_case(args.case_file))
    except ConfigError as exc:
        return _usage(f"{args.case_file}: {exc.key}: {exc.problem}")

    if args.compare:
        laws = list(CAMERA_LAWS) if not args.laws else [n.strip() for n in args.laws.split(",") if n.strip()]
        unknown = [n for n in laws if n not in LAWS]
        if unknown:
            return _usage(f"--laws: unknown law {unknown[0]!r} (known: {', '.join(sorted(LAWS))})")
    else:
        laws = [args.law]

    schedule = GainSchedule(gain=case.gain if args.gain is None else args.gain,
                            adaptive=tuple(args.adaptive_gain) if args.adaptive_gain else None,
                            delay_aware=args.delay_aware,
                            startup_time_constant_s=args.startup_tau)
    measurer_factory = None
    if args.render:
        try:
            from vsd.sim.render import rendered_measurer
        except ImportError as exc:  # the renderer or tracker is not available in this build
            return _usage(f"--render is not available: {exc}")
        measurer_factory = rendered_measurer

    results, measurers = [], []
    for law in laws:
        try:
            measurer = measurer_factory(case, args.tracker or "dots") if measurer_factory else None
        except ValueError as exc:
            return _usage(str(exc))
        if args.record:
            from vsd.sim.closed_loop import IdealCamera
            from vsd.sim.record import RecordingMeasurer

            measurer = RecordingMeasurer(measurer or IdealCamera(case), args.record_images)
        from vsd.cli.sim_limits import daemon_limits

        limits, problem = daemon_limits(args)  # one per law: its own limiter state
        if problem:
            return _usage(problem)
        fixed = None
        if (args.mount or case.mount) == "fixed":
            from vsd.sim.eye_to_hand import fixed_camera_for

            if limits is not None or law == "ptu" or args.render:
                if limits is not None:
                    limits.release()
                return _usage(f"--mount fixed runs the camera laws on the ideal camera (not {law}"
                              f"{', --limits' if limits is not None else ''}{', --render' if args.render else ''})")
            fixed = fixed_camera_for(case)
        r = simulate(case, law, gain=schedule, dt=args.dt, max_iterations=args.max_iterations,
                     delay_iterations=args.delay, rcond=args.rcond or RCOND,
                     tolerance_px=args.tolerance_px, measurer=measurer, limits=limits,
                     depth=args.depth, depth_smoothing=args.depth_smoothing, mount=fixed)
        if limits is not None:
            limits.release()
        results.append(r)
        measurers.append(measurer)
        print(f"{r.law:12s} {r.case}: {r.stop_reason:21s} iterations {r.iterations:5d}  "
              f"final error {r.final_feature_error_px:9.3g} px  max distance "
              f"{r.max_camera_distance_m:8.3g} m  min depth {r.min_point_depth_m:7.3g} m"
              + (f"  ({r.message})" if r.message else ""), file=sys.stderr if args.json == "-" else sys.stdout)

    if args.json:
        doc = ({"case": case.name, "runs": [r.to_json() for r in results]} if args.compare
               else results[0].to_json())
        doc_text = json.dumps(doc, allow_nan=False)
        if args.json == "-":
            sys.stdout.write(doc_text + "\n")
        else:
            Path(args.json).write_text(doc_text + "\n")
    if args.record:
        from vsd.sim.record import write_sim_recording

        try:
            write_sim_recording(args.record, case, results[0], measurers[0], images=args.record_images)
        except (OSError, RuntimeError, ValueError) as exc:
            return _usage(f"--record {args.record}: {exc}")
    if args.plot:
        from vsd.sim.plot import plot_compare, plot_run

        # plotting takes seconds (about 20 s for every law on a loaded 2-core machine): say so
        print(f"vsd sim: plotting {len(results)} run{'s' if len(results) > 1 else ''} to {args.plot} ...",
              file=sys.stderr, flush=True)
        if args.compare:
            plot_compare(results, args.plot, case.name)
        else:
            kept = getattr(measurers[0], "frames", None)  # --render: the rendered frames
            plot_run(results[0], args.plot, frames=kept.selection() if kept is not None else ())
    return 0
