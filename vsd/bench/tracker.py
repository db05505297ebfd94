"""`vsd bench tracker`: ESM vs OpenCV's ECC homography alignment on the same seeded trials.

Protocol (one run measures everything it compares):

* A 640x480 photo-like procedural reference image (:func:`vsd.sim_drivers.textures.natural_image`).
* Per trial: a square template (100x100 or 200x200) is cut from the reference at a random
  place; the frame is the reference warped by a random homography that moves the template's
  square to perturbed corners; the initial guess is the unperturbed square.  Perturbation of
  level ``Npx/Ddeg/Ppct``: a rotation of exactly D deg (random sign) about the template centre,
  a scale change of exactly P % (random sign), a translation of exactly N px in a random
  direction, plus independent Gaussian per-corner displacements of sigma 0.1 N px.  Level ``sigmaNpx``: Gaussian per-corner
  displacements of sigma N px only (Baker-Matthews style).  ``+photo``: the frame's intensities
  are changed by a gain in [0.7, 1.2] and a bias in [-30, 30] (narrowed so nothing saturates:
  the reference is kept in [40, 200] grey levels, so this is a pure gain and bias change).
* Every method gets the same template, the same region of interest (ESM's crop: the initial
  template box plus a margin), the same initial guess and the same iteration budget; ECC uses
  OpenCV's default stopping criteria otherwise (epsilon 1e-3 for findTransformECC, OpenCV's
  ECCParameters defaults for findTransformECCMultiScale).
* For reference, the course's inverse-compositional Lucas-Kanade (:mod:`vsd.vision.lk`, same
  warps, pyramid and budget as ESM) runs on the same trials (``lk``; not part of the targets).
* Corner error: mean Euclidean distance of the 4 template corners to the truth (px);
  converged when < 1 px.  Time: wall time of the per-frame call (ESM's template set-up is done
  once per template, as in tracking, and reported separately as ``esm_setup_ms``).  The CPU is
  shared, so each method's call is repeated ``--repeat`` times per trial (interleaved with the
  other methods) and the fastest kept; results come from the first call.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
import zlib
from dataclasses import dataclass

import cv2
import numpy as np

from vsd.cli.helptext import doc_summary
from vsd.sim_drivers.textures import natural_image
from vsd.vision.esm import ESM
from vsd.vision.lk import InverseCompositionalLK
from vsd.vision.warp import apply_homography, homography_from_corners, template_corners, translation

FRAME_W, FRAME_H = 640, 480


@dataclass(frozen=True)
class Level:
    name: str
    px: float = 0.0
    deg: float = 0.0
    pct: float = 0.0
    corner_sigma_px: float = 0.0
    photo: bool = False


def default_levels() -> list[Level]:
    base = [(5, 5, 5), (10, 10, 5), (15, 15, 10), (20, 20, 10), (30, 30, 10)]
    out = []
    for photo in (False, True):
        suffix = "+photo" if photo else ""
        for px, deg, pct in base:
            out.append(Level(f"{px}px/{deg}deg/{pct}pct{suffix}", px, deg, pct, 0.1 * px, photo))
        for s in (4, 8):
            out.append(Level(f"sigma{s}px{suffix}", corner_sigma_px=float(s), photo=photo))
    return out


@dataclass
class Trial:
    frame: np.ndarray      # (480, 640) uint8
    template: np.ndarray   # (t, t) uint8
    G0: np.ndarray         # initial guess, template px -> frame px
    G_true: np.ndarray     # truth


def reference_image(seed: int) -> np.ndarray:
    """The 640x480 reference, grey levels in [40, 200] (headroom for the gain/bias change)."""
    img = natural_image(FRAME_W, FRAME_H, seed=seed).astype(np.float32)
    return np.rint(40.0 + (img - 20.0) * (160.0 / 215.0)).clip(0, 255).astype(np.uint8)


def make_trial(rng: np.random.Generator, ref: np.ndarray, tsize: int, level: Level) -> Trial:
    """One seeded trial (see the module docstring)."""
    H, W = ref.shape
    border = int(0.25 * tsize + 1.6 * level.px + 3.0 * level.corner_sigma_px + 4)
    x0 = int(rng.integers(border, W - tsize - border))
    y0 = int(rng.integers(border, H - tsize - border))
    template = ref[y0:y0 + tsize, x0:x0 + tsize].copy()
    square = template_corners(tsize, tsize) + (x0, y0)
    c = square.mean(axis=0)
    a = math.radians(level.deg) * rng.choice([-1.0, 1.0])
    s = 1.0 + rng.choice([-1.0, 1.0]) * level.pct / 100.0
    R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    phi = rng.uniform(0.0, 2.0 * math.pi)
    t = level.px * np.array([math.cos(phi), math.sin(phi)])
    true_corners = c + s * (square - c) @ R.T + t + rng.normal(0.0, level.corner_sigma_px, (4, 2))
    H_frame = homography_from_corners(square, true_corners)  # reference px -> frame px
    frame = cv2.warpPerspective(ref, H_frame, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    if level.photo:
        gain = rng.uniform(0.7, 1.2)
        lo, hi = max(-30.0, -40.0 * gain), min(30.0, 255.0 - 200.0 * gain)
        bias = rng.uniform(lo, hi)
        frame = np.clip(np.rint(frame.astype(np.float32) * gain + bias), 0, 255).astype(np.uint8)
    G0 = translation(x0, y0)
    return Trial(frame, template, G0, H_frame @ G0)


def corner_error(G: np.ndarray, G_true: np.ndarray, tsize: int) -> float:
    c = template_corners(tsize, tsize)
    d = apply_homography(G, c) - apply_homography(G_true, c)
    e = float(np.mean(np.linalg.norm(d, axis=1)))
    return e if math.isfinite(e) else float("inf")


def run_esm(esm: ESM, trial: Trial):
    t0 = time.perf_counter()
    r = esm.align(trial.frame, trial.G0)
    dt = time.perf_counter() - t0
    return r.G, r.iterations, dt


def _best_of(fn, repeat: int):
    """Call ``fn`` ``repeat`` times; its first result with the smallest of the times."""
    first = fn()
    best = first[-1]
    for _ in range(repeat - 1):
        best = min(best, fn()[-1])
    return first[:-1] + (best,)


def run_ecc(trial: Trial, roi, budget: int, multiscale: bool, nlevels: int):
    x0, y0, x1, y1 = roi
    crop = trial.frame[y0:y1, x0:x1]
    warp = (translation(-x0, -y0) @ trial.G0).astype(np.float32)
    t0 = time.perf_counter()
    try:
        if multiscale:
            p = cv2.ECCParameters()
            p.motionType = cv2.MOTION_HOMOGRAPHY
            p.nlevels = nlevels
            crit = p.criteria
            p.criteria = (crit[0], budget, crit[2])
            _, W = cv2.findTransformECCMultiScale(trial.template, crop, warp, p)
        else:
            crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, budget, 1e-3)
            _, W = cv2.findTransformECC(trial.template, crop, warp, cv2.MOTION_HOMOGRAPHY, crit, None, 5)
        ok = True
    except cv2.error:
        W, ok = warp, False
    dt = time.perf_counter() - t0
    G = translation(x0, y0) @ W.astype(float)
    return G, ok, dt


def summarize(errors, iterations, times_s) -> dict:
    errors = np.asarray(errors, float)
    conv = errors < 1.0
    return {
        "convergence_rate": float(conv.mean()),
        "median_corner_error_px": float(np.median(errors[conv])) if conv.any() else None,
        "median_iterations": float(np.median(iterations)) if len(iterations) else None,
        "median_time_ms": float(np.median(times_s) * 1e3),
    }


def run(trials: int = 50, sizes=(100, 200), levels: list[Level] | None = None, seed: int = 1,
        budget: int = 50, multiscale: bool = True, repeat: int = 3, progress=None,
        with_lk: bool = True) -> dict:
    cv2.setNumThreads(1)
    levels = default_levels() if levels is None else levels
    has_ms = multiscale and hasattr(cv2, "findTransformECCMultiScale")
    ref = reference_image(seed)
    out_levels = []
    for tsize in sizes:
        for level in levels:
            rng = np.random.default_rng([seed, tsize, zlib.crc32(level.name.encode())])  # same trials with --levels
            res = {k: {"err": [], "it": [], "t": []} for k in ("esm", "ecc", "ecc_multiscale", "lk")}
            setup = []
            for _ in range(trials):
                trial = make_trial(rng, ref, tsize, level)
                t0 = time.perf_counter()
                esm = ESM(trial.template, max_iterations=budget)
                setup.append(time.perf_counter() - t0)
                G, it, dt = _best_of(lambda: run_esm(esm, trial), repeat)
                res["esm"]["err"].append(corner_error(G, trial.G_true, tsize))
                res["esm"]["it"].append(it)
                res["esm"]["t"].append(dt)
                if with_lk:  # the course's inverse-compositional LK, same warps and pyramid
                    lk = InverseCompositionalLK(trial.template, max_iterations=budget)
                    G, it, dt = _best_of(lambda: run_esm(lk, trial), repeat)
                    res["lk"]["err"].append(corner_error(G, trial.G_true, tsize))
                    res["lk"]["it"].append(it)
                    res["lk"]["t"].append(dt)
                roi = esm.roi(trial.frame.shape, trial.G0)
                for key, ms in (("ecc", False), ("ecc_multiscale", True)):
                    if ms and not has_ms:
                        continue
                    G, ok, dt = _best_of(lambda: run_ecc(trial, roi, budget, ms, esm.n_levels + 1), repeat)
                    res[key]["err"].append(corner_error(G, trial.G_true, tsize) if ok else float("inf"))
                    res[key]["t"].append(dt)
            entry = {"level": level.name, "template_px": tsize, "trials": trials,
                     "esm": summarize(res["esm"]["err"], res["esm"]["it"], res["esm"]["t"]),
                     "ecc": summarize(res["ecc"]["err"], [], res["ecc"]["t"])}
            entry["ecc"]["median_iterations"] = None  # OpenCV does not report it
            if has_ms:
                entry["ecc_multiscale"] = summarize(res["ecc_multiscale"]["err"], [], res["ecc_multiscale"]["t"])
                entry["ecc_multiscale"]["median_iterations"] = None
            if with_lk:
                entry["lk"] = summarize(res["lk"]["err"], res["lk"]["it"], res["lk"]["t"])
            entry["esm_setup_ms"] = float(np.median(setup) * 1e3)
            entry["time_ratio_ecc_over_esm"] = entry["ecc"]["median_time_ms"] / entry["esm"]["median_time_ms"]
            out_levels.append(entry)
            if progress:
                progress(entry)
    return {
        "benchmark": "tracker",
        "frame": [FRAME_W, FRAME_H],
        "trials_per_level": trials,
        "iteration_budget": budget,
        "timing_repeat": repeat,
        "seed": seed,
        "opencv": cv2.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "ecc_multiscale_available": has_ms,
        "levels": out_levels,
        "targets": check_targets(out_levels),
    }


def _level_px_deg(name: str):
    base = name.split("+")[0]
    if base.startswith("sigma"):
        return None
    px, deg, pct = base.split("/")
    return float(px[:-2]), float(deg[:-3]), float(pct[:-3])


def check_targets(levels: list[dict]) -> dict:
    """The issue's targets, each with pass/fail and the offending levels."""
    fails: dict[str, list[str]] = {k: [] for k in (
        "esm_converges_at_least_as_often_as_ecc", "esm_converges_at_least_as_often_as_ecc_multiscale",
        "esm_time_at_most_third_of_ecc", "esm_time_at_most_1ms_100px_upto_20px",
        "esm_convergence_98pct_upto_20px", "esm_convergence_70pct_at_30px", "esm_median_error_at_most_0.03px")}
    for e in levels:
        tag = f"{e['level']}@{e['template_px']}"
        esm, ecc = e["esm"], e["ecc"]
        if esm["convergence_rate"] < ecc["convergence_rate"]:
            fails["esm_converges_at_least_as_often_as_ecc"].append(tag)
        if "ecc_multiscale" in e and esm["convergence_rate"] < e["ecc_multiscale"]["convergence_rate"]:
            fails["esm_converges_at_least_as_often_as_ecc_multiscale"].append(tag)
        if esm["median_time_ms"] * 3.0 > ecc["median_time_ms"]:
            fails["esm_time_at_most_third_of_ecc"].append(tag)
        pdp = _level_px_deg(e["level"])
        if pdp is not None:
            px, deg, _ = pdp
            if e["template_px"] == 100 and px <= 20 and esm["median_time_ms"] > 1.0:
                fails["esm_time_at_most_1ms_100px_upto_20px"].append(tag)
            if px <= 20 and esm["convergence_rate"] < 0.98:
                fails["esm_convergence_98pct_upto_20px"].append(tag)
            if px >= 30 and esm["convergence_rate"] < 0.70:
                fails["esm_convergence_70pct_at_30px"].append(tag)
        err = esm["median_corner_error_px"]
        if err is None or err > 0.03:
            fails["esm_median_error_at_most_0.03px"].append(tag)
    return {k: {"pass": not v, "failing_levels": v} for k, v in fails.items()}


def format_table(result: dict) -> str:
    ms = result["ecc_multiscale_available"]
    head = f"{'level':<24}{'tpl':>5} | {'ESM conv':>8} {'err px':>7} {'it':>4} {'ms':>6} | {'ECC conv':>8} {'err px':>7} {'ms':>6}"
    if ms:
        head += f" | {'ECCms conv':>10} {'err px':>7} {'ms':>6}"
    lk = any("lk" in e for e in result["levels"])
    if lk:
        head += f" | {'LK conv':>7} {'err px':>7} {'it':>3} {'ms':>5}"
    lines = [head, "-" * len(head)]

    def f(v, w, p=3):
        return f"{'-':>{w}}" if v is None else f"{v:>{w}.{p}f}"

    for e in result["levels"]:
        a, b = e["esm"], e["ecc"]
        s = (f"{e['level']:<24}{e['template_px']:>5} | {a['convergence_rate'] * 100:>7.0f}% {f(a['median_corner_error_px'], 7)}"
             f" {f(a['median_iterations'], 4, 0)} {a['median_time_ms']:>6.2f} | {b['convergence_rate'] * 100:>7.0f}%"
             f" {f(b['median_corner_error_px'], 7)} {b['median_time_ms']:>6.2f}")
        if ms:
            c = e["ecc_multiscale"]
            s += f" | {c['convergence_rate'] * 100:>9.0f}% {f(c['median_corner_error_px'], 7)} {c['median_time_ms']:>6.2f}"
        if lk and "lk" in e:
            c = e["lk"]
            s += (f" | {c['convergence_rate'] * 100:>6.0f}% {f(c['median_corner_error_px'], 7)}"
                  f" {f(c['median_iterations'], 3, 0)} {c['median_time_ms']:>5.2f}")
        lines.append(s)
    lines.append("")
    for k, v in result["targets"].items():
        lines.append(f"{'PASS' if v['pass'] else 'FAIL'}  {k}" + ("" if v["pass"] else f"  ({', '.join(v['failing_levels'])})"))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="vsd bench tracker", description=doc_summary(__doc__))
    ap.add_argument("--json", metavar="FILE", help="write the results as JSON")
    ap.add_argument("--trials", type=int, default=50, help="trials per level (default 50)")
    ap.add_argument("--sizes", type=int, nargs="+", default=[100, 200], help="template sides (px)")
    ap.add_argument("--budget", type=int, default=50, help="iteration budget for every method")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--repeat", type=int, default=3, help="timed calls per trial and method (fastest kept)")
    ap.add_argument("--levels", nargs="+", help="only these level names (e.g. 20px/20deg/10pct sigma8px+photo)")
    ap.add_argument("--no-multiscale", action="store_true", help="skip cv2.findTransformECCMultiScale")
    ap.add_argument("--no-lk", action="store_true", help="skip the inverse-compositional LK baseline")
    ap.add_argument("--images", metavar="DIR|builtin",
                    help="real photographs instead: a folder of images, or 'builtin' (scikit-image's samples, "
                         "pip install \"vsd[bench]\"); projective perturbations, noise, gain/bias, false accepts, "
                         "ECC at its best settings (see vsd/bench/tracker_images.py)")
    args = ap.parse_args(argv)
    if args.images:
        return _main_images(args)
    levels = default_levels()
    if args.levels:
        known = {lv.name: lv for lv in levels}
        bad = [n for n in args.levels if n not in known]
        if bad:
            print(f"unknown level(s) {', '.join(bad)}; known: {', '.join(known)}", file=sys.stderr)
            return 2
        levels = [known[n] for n in args.levels]
    result = run(trials=args.trials, sizes=tuple(args.sizes), levels=levels, seed=args.seed,
                 budget=args.budget, multiscale=not args.no_multiscale, repeat=max(1, args.repeat),
                 with_lk=not args.no_lk,
                 progress=lambda e: print(f"  {e['level']}@{e['template_px']} done", file=sys.stderr, flush=True))
    print(format_table(result))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(result, fh, indent=2)
    return 0 if all(v["pass"] for v in result["targets"].values()) else 1


def _main_images(args) -> int:
    from vsd.bench import tracker_images as ti

    trials = args.trials if args.trials != 50 else 20  # the default of this mode: 20 per cell
    try:
        images = ti.load_images(args.images)
    except ti.ImageSourceError as exc:
        print(f"vsd bench tracker: {exc}", file=sys.stderr)
        return 2
    result = ti.run(args.images, trials=trials, seed=args.seed, repeat=max(1, args.repeat), images=images,
                    progress=lambda r: print(f"  {r['image']} {r['level']} done", file=sys.stderr, flush=True))
    print(ti.format_table(result))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(result, fh, indent=2)
    return 0 if all(v["pass"] for v in result["targets"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
