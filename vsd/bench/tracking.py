"""`vsd bench tracking`: following moving targets, none / lowpass / kalman / kalman + LQ in one run.

Protocol (issue 16): the daemon's control step (ServoController, numpy step) on the simulated
arm (500 Hz, the embedded default config) and the simulated pan-tilt unit (200 Hz, the geometry
of configs/ptu-emulated.toml), in simulated time (vsd/sim/tracking.py: no realtime pacing, so
the machine's load changes the run time, not the numbers).  Camera: 30 fps, 50 ms from capture
to the control step, 0.5 px Gaussian noise per coordinate, PnP (IPPE) pose.  The robot starts at
the goal; the target starts moving at t = 0.  Scenarios: a conveyor (a line along the target's
x axis) at 0.05, 0.1, 0.2 and 0.3 m/s, and a target circling (radius 3 cm) at 0.5 Hz; the PTU
on a conveyor at 0.1 and 0.3 m/s and the circle.  Each scenario runs ``--duration`` seconds.

Reported per run: steady-state RMS and max feature error (true error, max over the points, px,
from ``--steady-from`` s on), time to lock (from when on the error stays <= ``--lock-px``),
target loss (a frame with a point out of view, or control cycles in target_lost), the gate's
rejects.  Outliers: a static target, every 30th frame shifted by 10 px, against the same run
without outliers (same noise): the largest change of the tool-position difference between the
two within 0.5 s after an outlier (mm; vsd.sim.tracking.outlier_response_mm), and the whole
run's largest difference beside it; once with the 0.5 px noise and once with a noise-free camera.
The target is judged on the noise-free pair, where the outliers are the only difference: with the
noise, the two runs drift apart by millimetres whatever the variant (even ``none``), because the
4-point IBVS loop restores its orbit about the target only weakly (measured: the tool wanders
10-30 mm peak to peak over a static target at 0.5 px), so that pair measures the loop, not the
outlier.  The arm's velocity limit is raised to 0.5 m/s (ARM_LIMITS).

Targets: kalman <= 0.5 x lowpass RMS in every scenario; kalman <= 1 px RMS on the arm's conveyor
at 0.1 m/s; no target loss at 0.3 m/s (kalman); the outliers move the tool <= 0.2 mm (kalman).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time

import numpy as np

from vsd.cli.helptext import doc_summary

# name -> (observer, LQ servo, config overrides); "kalman" is the default observer (constant
# velocity); "kalman-ca" (on request) the constant-acceleration model with q = 0.1 m^2/s^5
VARIANTS = {"none": ("none", False, None), "lowpass": ("lowpass", False, None), "kalman": ("kalman", False, None),
            "kalman+lq": ("kalman", True, None),
            "kalman-ca": ("kalman", False, {"control": {"observer": {"model": "constant_acceleration",
                                                                      "q_translation": 0.1}}})}
DEFAULT_VARIANTS = ("none", "lowpass", "kalman", "kalman+lq")
TARGET_RATIO = 0.5
TARGET_CONVEYOR_PX = 1.0
TARGET_OUTLIER_MM = 0.2
# The arm's velocity limit in every arm run: the embedded default's 0.25 m/s per axis cannot
# follow a 0.3 m/s conveyor at all (measured: the target is lost with every variant), so the
# bench allows 0.5 m/s (a UR allows more); accelerations and jerks stay the default's.
ARM_LIMITS = {"robot": {"limits": {"velocity": [0.5, 0.5, 0.5, 1.0, 1.0, 1.0]}}}


def scenarios() -> list[tuple[str, str, dict]]:
    """(name, robot, TargetMotion keywords)."""
    out = [(f"arm conveyor {v:g} m/s", "arm", {"kind": "line", "speed_mps": v}) for v in (0.05, 0.1, 0.2, 0.3)]
    out.append(("arm circle 0.5 Hz", "arm", {"kind": "circle", "radius_m": 0.03, "period_s": 2.0}))
    out += [(f"ptu conveyor {v:g} m/s", "ptu", {"kind": "line", "speed_mps": v}) for v in (0.1, 0.3)]
    out.append(("ptu circle 0.5 Hz", "ptu", {"kind": "circle", "radius_m": 0.05, "period_s": 2.0}))
    return out


def measure(variants: list[str], duration_s: float, steady_from_s: float, lock_px: float,
            only: str | None = None, progress=None) -> dict:
    from vsd.sim.tracking import CameraModel, TargetMotion, outlier_response_mm, run_tracking

    cam = CameraModel(fps=30.0, latency_s=0.05, pixel_noise_px=0.5)
    rows = []
    for name, robot, motion in scenarios():
        if only and only not in name:
            continue
        for v in variants:
            observer, lq, over = VARIANTS[v]
            t0 = time.monotonic()
            r = run_tracking(robot, TargetMotion(**motion), observer, lq, cam, duration_s,
                             _overrides(robot, over))
            row = {"scenario": name, "variant": v, **r.summary(steady_from_s, lock_px),
                   "run_s": time.monotonic() - t0}
            rows.append(row)
            if progress:
                progress(row)
    outliers = []
    if not only or "outlier" in only:
        for v in variants:
            observer, lq, over = VARIANTS[v]
            over = _overrides("arm", over)
            row = {"variant": v}
            for key, noise in (("", 0.5), ("noise_free_", 0.0)):
                clean = run_tracking("arm", TargetMotion("none"), observer, lq,
                                     CameraModel(fps=30.0, latency_s=0.05, pixel_noise_px=noise), duration_s,
                                     over)
                bad = run_tracking("arm", TargetMotion("none"), observer, lq,
                                   CameraModel(fps=30.0, latency_s=0.05, pixel_noise_px=noise, outlier_every=30,
                                               outlier_px=10.0), duration_s, over)
                row[key + "tool_deviation_mm"] = outlier_response_mm(clean, bad)
                row[key + "whole_run_deviation_mm"] = 1000.0 * float(
                    np.max(np.linalg.norm(np.subtract(bad.tool_m, clean.tool_m), axis=1)))
                row[key + "rejected"] = bad.rejected
                if noise > 0:  # how far the tool wanders over the static target without outliers
                    row["static_tool_wander_mm"] = 1000.0 * float(np.linalg.norm(np.ptp(np.asarray(clean.tool_m), axis=0)))
            row["outliers"] = len(bad.outlier_s)
            outliers.append(row)
            if progress:
                progress({"scenario": "outlier 10 px, 1 in 30", **row})
    return {"benchmark": "tracking", "duration_s": duration_s, "steady_from_s": steady_from_s,
            "lock_px": lock_px, "camera": {"fps": cam.fps, "latency_s": cam.latency_s,
                                           "pixel_noise_px": cam.pixel_noise_px},
            "runs": rows, "outliers": outliers, "targets": _targets(rows, outliers),
            "python": platform.python_version(), "machine": platform.machine()}


def _overrides(robot: str, over: dict | None) -> dict | None:
    from vsd.config import merge

    base = ARM_LIMITS if robot == "arm" else {}
    return merge(base, over or {}) or None


def _targets(rows: list[dict], outliers: list[dict]) -> list[dict]:
    """Each target with its measured number and whether it was met (None: not measured)."""
    by = {(r["scenario"], r["variant"]): r for r in rows}
    out = []
    for scen in dict.fromkeys(r["scenario"] for r in rows):
        k, lp = by.get((scen, "kalman")), by.get((scen, "lowpass"))
        if k and lp and k["rms_px"] is not None and lp["rms_px"]:
            ratio = k["rms_px"] / lp["rms_px"]
            out.append({"target": f"kalman <= {TARGET_RATIO:g} x lowpass RMS: {scen}", "value": ratio,
                        "met": ratio <= TARGET_RATIO})
    k = by.get(("arm conveyor 0.1 m/s", "kalman"))
    if k:
        out.append({"target": f"kalman <= {TARGET_CONVEYOR_PX:g} px RMS, arm conveyor 0.1 m/s",
                    "value": k["rms_px"], "met": k["rms_px"] is not None and k["rms_px"] <= TARGET_CONVEYOR_PX})
    for scen in ("arm conveyor 0.3 m/s", "ptu conveyor 0.3 m/s"):
        k = by.get((scen, "kalman"))
        if k:
            out.append({"target": f"no target loss (kalman): {scen}", "value": k["frames_lost"] + k["lost_cycles"],
                        "met": not k["target_lost"]})
    for o in outliers:
        if o["variant"] == "kalman":
            out.append({"target": f"10 px outlier in 1 frame of 30 moves the tool <= {TARGET_OUTLIER_MM:g} mm "
                                  "(kalman; noise-free camera, the outlier alone)",
                        "value": o["noise_free_tool_deviation_mm"],
                        "met": o["noise_free_tool_deviation_mm"] <= TARGET_OUTLIER_MM})
    return out


def _fmt(x, spec=".2f") -> str:
    return "-" if x is None else format(x, spec)


def main(argv: list[str]) -> int:
    from vsd.bench import parse_variants

    p = argparse.ArgumentParser(prog="vsd bench tracking", description=doc_summary(__doc__))
    p.add_argument("--variants", default=",".join(DEFAULT_VARIANTS),
                   help=f"comma-separated subset of {', '.join(VARIANTS)} (default: {','.join(DEFAULT_VARIANTS)})")
    p.add_argument("--duration", type=float, default=8.0, help="simulated seconds per run (default 8)")
    p.add_argument("--steady-from", type=float, default=4.0,
                   help="steady state from this time on, s (default 4)")
    p.add_argument("--lock-px", type=float, default=2.0, help="locked: the error stays <= this (px, default 2)")
    p.add_argument("--only", default=None, help="only the scenarios whose name contains this text")
    p.add_argument("--json", metavar="FILE", help="write the results as JSON")
    args = p.parse_args(argv)
    variants = parse_variants("tracking", args.variants, list(VARIANTS), args.duration)
    if variants is None:
        return 2
    if not 0.0 <= args.steady_from < args.duration:
        print("vsd bench tracking: --steady-from must be in [0, --duration)", file=sys.stderr)
        return 2
    if not args.lock_px > 0:
        print("vsd bench tracking: --lock-px must be > 0", file=sys.stderr)
        return 2
    print(f"{'scenario':24s} {'variant':10s} {'rms px':>8s} {'max px':>8s} {'lock s':>7s} {'lost':>5s} "
          f"{'rejects':>7s}", flush=True)

    def progress(row):
        if "tool_deviation_mm" in row:
            print(f"{row['scenario']:24s} {row['variant']:10s} tool moved {row['noise_free_tool_deviation_mm']:.3f} mm "
                  f"(noise-free camera); with 0.5 px noise {row['tool_deviation_mm']:.3f} mm within 0.5 s of an "
                  f"outlier, {row['whole_run_deviation_mm']:.2f} mm over the run; static tool wander "
                  f"{row['static_tool_wander_mm']:.1f} mm p-p", flush=True)
            return
        print(f"{row['scenario']:24s} {row['variant']:10s} {_fmt(row['rms_px']):>8s} {_fmt(row['max_px']):>8s} "
              f"{_fmt(row['time_to_lock_s']):>7s} {row['frames_lost'] + row['lost_cycles']:5d} "
              f"{row['rejected']:7d}", flush=True)

    out = measure(variants, args.duration, args.steady_from, args.lock_px, args.only, progress)
    failed = False
    for t in out["targets"]:
        print(f"target: {t['target']}: {_fmt(t['value'], '.3g')} -> {'met' if t['met'] else 'NOT met'}")
        failed = failed or not t["met"]
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
            f.write("\n")
    return 1 if failed else 0
