"""`vsd bench tracker --images DIR|builtin`: homography alignment on real photographs.

Protocol (every method runs on the same seeded trials, in one run):

* Images: the files of DIR, or ``builtin``: scikit-image's sample photographs (the optional
  ``bench`` extra, ``pip install "vsd[bench]"``; never a runtime dependency).  Each is made grey
  and scaled/cropped to cover 640x480.  The procedural texture of the simulator is one more row
  (``procedural``), not the headline.
* Per trial: a 100x100 template at a random place of the image (one with some texture: the
  template's grey-level std >= 8); the frame is the image warped by the homography that moves
  the template's corners by independent displacements (a random similarity -- rotation up to
  +-30 deg, scale 0.85-1.15, a translation -- mixed half and half with independent Gaussian
  per-corner displacements, the strong projective part), scaled so the RMS corner displacement
  is exactly the level's (5, 10, 20 or 30 px).  ``+photo``: a gain in [0.6, 1.5] and a bias in
  [-40, 40] grey levels with saturation (clipped to 0..255), then Gaussian sensor noise of
  sigma in [1, 4] grey levels.  The initial guess is the template's own square.
* Methods: ESM and IC-LK (vsd.vision), OpenCV's ``findTransformECC`` (MOTION_HOMOGRAPHY) at its
  best settings, ``gaussFiltSize`` 1 and 5, eps 1e-6, 100 iterations, and the pyramid ECC
  ``findTransformECCMultiScale`` (when the OpenCV build has it; same criteria).  Every method
  sees the same crop (ESM's region of interest) and the same initial guess.
* Converged: mean corner error < 1 px.  Accepted: the method's own result check says tracked
  (ESM / LK: :func:`vsd.vision.lock.check` as the trackers use it; ECC: its correlation >= 0.75,
  what a ZNCC gate would do).  False accept: accepted and more than 2 px wrong, as a share of
  the trials.
* Sequences: per image, 80 frames of a camera moving the ROI's corners by 8 px per frame
  (median, plus a projective wobble), tracked by the daemon's esm tracker (first-frame
  template, its lock validation and re-detection): frames lost, frames tracked > 2 px off,
  permanent loss (the last 10 frames lost).
* CPU: per-call thread CPU time (``time.thread_time``), fastest of ``repeat`` interleaved calls;
  the ratio is ESM's median over the best ECC setting's (the ECC variant converging most often
  over all trials), both measured in this run.
"""

from __future__ import annotations

import math
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from vsd.vision import lock
from vsd.vision.esm import ESM
from vsd.vision.lk import InverseCompositionalLK
from vsd.vision.warp import apply_homography, homography_from_corners, template_corners, translation

FRAME_W, FRAME_H = 640, 480
TEMPLATE_PX = 100
LEVELS_PX = (5.0, 10.0, 20.0, 30.0)
# scikit-image's bundled sample photographs (no download): natural images, an object on plain
# sky (rocket), repetitive texture (brick, grass, gravel), text, low texture (moon, coins)
BUILTIN = ("astronaut", "brick", "camera", "cat", "coffee", "coins", "grass", "gravel", "moon", "page",
           "rocket", "text")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".webp")
ECC_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-6)
ECC_MIN_CC = 0.75
METHODS = ("esm", "lk", "ecc_gfs1", "ecc_gfs5", "ecc_pyramid")


class ImageSourceError(ValueError):
    """The --images argument cannot be used (no images, a missing extra)."""


def fit_frame(img: np.ndarray, width: int = FRAME_W, height: int = FRAME_H) -> np.ndarray:
    """Grey uint8 (height, width): scaled to cover the frame, centre-cropped."""
    if img.ndim == 3:
        img = cv2.cvtColor(img[..., :3].astype(np.uint8), cv2.COLOR_RGB2GRAY)
    img = np.asarray(img)
    if img.dtype != np.uint8:
        f = img.astype(np.float64)
        f = (f - f.min()) / max(float(f.max() - f.min()), 1e-12) * 255.0
        img = np.rint(f).astype(np.uint8)
    h, w = img.shape
    s = max(width / w, height / h)
    nw, nh = max(width, int(math.ceil(w * s))), max(height, int(math.ceil(h * s)))
    img = cv2.resize(img, (nw, nh), interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_CUBIC)
    x0, y0 = (nw - width) // 2, (nh - height) // 2
    return np.ascontiguousarray(img[y0:y0 + height, x0:x0 + width])


def load_images(source: str) -> list[tuple[str, np.ndarray]]:
    """[(name, 640x480 grey)] from a folder or ``builtin`` (scikit-image's samples), then the
    procedural texture."""
    out = []
    if source == "builtin":
        try:
            import skimage.data as data
        except ImportError:
            raise ImageSourceError('--images builtin needs scikit-image: pip install "vsd[bench]"') from None
        for name in BUILTIN:
            out.append((name, fit_frame(getattr(data, name)())))
    else:
        folder = Path(source)
        if not folder.is_dir():
            raise ImageSourceError(f"--images {source}: not a directory (or 'builtin')")
        files = sorted(f for f in folder.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
        for f in files:
            img = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
            if img is None:
                raise ImageSourceError(f"{f}: cannot be read as an image")
            out.append((f.name, fit_frame(img)))
        if not out:
            raise ImageSourceError(f"--images {source}: no images ({', '.join(IMAGE_SUFFIXES)})")
    from vsd.sim_drivers.textures import natural_image

    out.append(("procedural", natural_image(FRAME_W, FRAME_H, seed=1)))
    return out


@dataclass
class Trial:
    frame: np.ndarray
    template: np.ndarray
    G0: np.ndarray
    G_true: np.ndarray


def make_trial(rng: np.random.Generator, ref: np.ndarray, rms_px: float, photo: bool,
               tsize: int = TEMPLATE_PX) -> Trial:
    """One seeded trial (see the module docstring)."""
    H, W = ref.shape
    border = int(2.2 * rms_px + 8)
    for _ in range(50):  # a place with some texture (a template of plain sky is no trial)
        x0 = int(rng.integers(border, W - tsize - border))
        y0 = int(rng.integers(border, H - tsize - border))
        template = ref[y0:y0 + tsize, x0:x0 + tsize]
        if float(template.std()) >= 8.0:
            break
    template = template.copy()
    square = template_corners(tsize, tsize) + (x0, y0)
    c = square.mean(axis=0)
    a = math.radians(rng.uniform(-30.0, 30.0))
    s = rng.uniform(0.85, 1.15)
    R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    phi = rng.uniform(0.0, 2.0 * math.pi)
    sim = c + s * (square - c) @ R.T + rng.uniform(0, 1) * tsize * 0.2 * np.array([math.cos(phi), math.sin(phi)]) - square
    ind = rng.normal(0.0, 1.0, (4, 2))

    def rms(d):
        return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))

    d = sim / max(rms(sim), 1e-9) + ind / max(rms(ind), 1e-9)
    d *= rms_px / max(rms(d), 1e-9)
    H_frame = homography_from_corners(square, square + d)
    frame = cv2.warpPerspective(ref, H_frame, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    if photo:
        gain, bias, sigma = rng.uniform(0.6, 1.5), rng.uniform(-40.0, 40.0), rng.uniform(1.0, 4.0)
        f = frame.astype(np.float32) * gain + bias + rng.normal(0.0, sigma, frame.shape).astype(np.float32)
        frame = np.clip(np.rint(f), 0, 255).astype(np.uint8)
    G0 = translation(x0, y0)
    return Trial(frame, template, G0, H_frame @ G0)


def corner_error(G: np.ndarray, G_true: np.ndarray, tsize: int = TEMPLATE_PX) -> float:
    c = template_corners(tsize, tsize)
    d = apply_homography(G, c) - apply_homography(G_true, c)
    e = float(np.mean(np.linalg.norm(d, axis=1)))
    return e if math.isfinite(e) else float("inf")


def _timed(fn, repeat: int):
    """(first result, smallest thread CPU time over ``repeat`` calls)."""
    best = math.inf
    first = None
    for i in range(repeat):
        t0 = time.thread_time()
        r = fn()
        dt = time.thread_time() - t0
        best = min(best, dt)
        if i == 0:
            first = r
    return first, best


def _ecc(trial: Trial, roi, gfs: int | None):
    """(G, correlation or -1) of findTransformECC (gfs) or the pyramid ECC (gfs None)."""
    x0, y0, x1, y1 = roi
    crop = trial.frame[y0:y1, x0:x1]
    warp = (translation(-x0, -y0) @ trial.G0).astype(np.float32)
    try:
        if gfs is None:
            p = cv2.ECCParameters()
            p.motionType = cv2.MOTION_HOMOGRAPHY
            p.criteria = ECC_CRITERIA
            cc, W = cv2.findTransformECCMultiScale(trial.template, crop, warp, p)
        else:
            cc, W = cv2.findTransformECC(trial.template, crop, warp, cv2.MOTION_HOMOGRAPHY, ECC_CRITERIA, None, gfs)
    except cv2.error:
        return trial.G0, -1.0
    return translation(x0, y0) @ W.astype(float), float(cc)


def run(source: str = "builtin", trials: int = 20, seed: int = 1, repeat: int = 2, progress=None,
        images: list[tuple[str, np.ndarray]] | None = None, levels_px=LEVELS_PX, sequences: bool = True) -> dict:
    """Per image x level x (clean, +photo): each method's convergence, accepts, false accepts,
    errors and CPU; pooled per level; the targets."""
    cv2.setNumThreads(1)
    images = load_images(source) if images is None else images
    methods = [m for m in METHODS if m != "ecc_pyramid" or hasattr(cv2, "findTransformECCMultiScale")]
    rows = []
    for name, ref in images:
        for rms_px in levels_px:
            for photo in (False, True):
                level = f"{rms_px:g}px{'+photo' if photo else ''}"
                rng = np.random.default_rng([seed, zlib.crc32(name.encode()), zlib.crc32(level.encode())])
                acc = {m: {"err": [], "acc": [], "acc0": [], "cpu": []} for m in methods}
                for _ in range(trials):
                    trial = make_trial(rng, ref, rms_px, photo)
                    esm = ESM(trial.template, max_iterations=100)
                    lk = InverseCompositionalLK(trial.template, max_iterations=100)
                    roi = esm.roi(trial.frame.shape, trial.G0)
                    for m in methods:
                        if m in ("esm", "lk"):
                            aligner = esm if m == "esm" else lk
                            r, dt = _timed(lambda: aligner.align(trial.frame, trial.G0), repeat)
                            G, ok = r.G, lock.check(aligner, trial.frame, r) == ""
                            # the trackers' former gate, for comparison
                            acc[m]["acc0"].append(r.plausible and r.visible_fraction >= lock.MIN_VISIBLE
                                                  and r.zncc >= lock.MIN_ZNCC)
                        else:
                            gfs = {"ecc_gfs1": 1, "ecc_gfs5": 5, "ecc_pyramid": None}[m]
                            (G, cc), dt = _timed(lambda: _ecc(trial, roi, gfs), repeat)
                            ok = cc >= ECC_MIN_CC
                        acc[m]["err"].append(corner_error(G, trial.G_true))
                        acc[m]["acc"].append(ok)
                        acc[m]["cpu"].append(dt)
                row = {"image": name, "level": level, "rms_px": rms_px, "photo": photo, "trials": trials}
                for m in methods:
                    row[m] = _summary(acc[m])
                rows.append(row)
                if progress:
                    progress(row)
    pooled = _pooled(rows, methods)
    seqs = run_sequences(images, seed=seed) if sequences else []
    targets = check_targets(rows, pooled, methods)
    if seqs:
        perm = [q["image"] for q in seqs if q.get("permanent_loss") or q["refused"]]
        targets["esm_sequences_8px_per_frame_no_permanent_loss"] = {"pass": not perm, "failing": perm}
    return {"benchmark": "tracker-images", "source": source, "trials_per_cell": trials, "seed": seed,
            "template_px": TEMPLATE_PX, "frame": [FRAME_W, FRAME_H], "opencv": cv2.__version__,
            "methods": methods, "rows": rows, "pooled": pooled, "sequences": seqs, "targets": targets}


def _summary(a: dict) -> dict:
    err = np.asarray(a["err"], float)
    ok = np.asarray(a["acc"], bool)
    conv = err < 1.0
    return {"n": int(len(err)), "converged": int(conv.sum()), "accepted": int(ok.sum()),
            "false_accepts": int((ok & (err > 2.0)).sum()), "missed": int((~ok & conv).sum()),
            "median_error_px": float(np.median(err[conv])) if conv.any() else None,
            **({"false_accepts_zncc_gate": int((np.asarray(a["acc0"], bool) & (err > 2.0)).sum())} if a["acc0"] else {}),
            "cpu_ms": [float(v * 1e3) for v in a["cpu"]]}


def _pooled(rows: list[dict], methods) -> list[dict]:
    """Per level (clean and +photo separately, and both): every method over the photographs
    (the procedural row excluded)."""
    out = []
    for key in sorted({(r["rms_px"], r["photo"]) for r in rows}) + sorted({(r["rms_px"], None) for r in rows}):
        sel = [r for r in rows if r["image"] != "procedural" and r["rms_px"] == key[0]
               and (key[1] is None or r["photo"] == key[1])]
        if not sel:
            continue
        entry = {"level": f"{key[0]:g}px" + ("" if key[1] is None else ("+photo" if key[1] else " clean")),
                 "rms_px": key[0], "photo": key[1]}
        for m in methods:
            n = sum(r[m]["n"] for r in sel)
            cpu = [v for r in sel for v in r[m]["cpu_ms"]]
            entry[m] = {"convergence_rate": sum(r[m]["converged"] for r in sel) / n,
                        "false_accept_rate": sum(r[m]["false_accepts"] for r in sel) / n,
                        "accept_rate": sum(r[m]["accepted"] for r in sel) / n,
                        "median_cpu_ms": float(np.median(cpu))}
        out.append(entry)
    return out


def best_ecc(rows: list[dict], methods) -> str:
    """The ECC variant that converges most often over all the photographs' trials."""
    eccs = [m for m in methods if m.startswith("ecc")]
    return max(eccs, key=lambda m: sum(r[m]["converged"] for r in rows if r["image"] != "procedural"))


def check_targets(rows: list[dict], pooled: list[dict], methods) -> dict:
    """The issue's targets, each with pass/fail, the measured values and what fails."""
    both = {e["rms_px"]: e for e in pooled if e["photo"] is None}
    t = {}
    for px, need in ((20.0, 0.98), (30.0, 0.85)):
        if px in both:
            c = both[px]["esm"]["convergence_rate"]
            t[f"esm_convergence_{need * 100:.0f}pct_at_{px:.0f}px_pooled"] = {"pass": c >= need, "value": c}
    worst = {}
    for r in rows:
        if r["image"] != "procedural" and r["rms_px"] == 20.0:
            w = worst.setdefault(r["image"], [0, 0])
            w[0] += r["esm"]["converged"]
            w[1] += r["esm"]["n"]
    low = {k: v[0] / v[1] for k, v in worst.items() if v[0] / v[1] < 0.80}
    t["esm_no_image_below_80pct_at_20px"] = {"pass": not low, "failing": low}
    fa = {e["level"]: e["esm"]["false_accept_rate"] for e in pooled if e["esm"]["false_accept_rate"] > 0.01}
    t["esm_false_accepts_at_most_1pct_every_level"] = {"pass": not fa, "failing": fa}
    best = best_ecc(rows, methods)
    cpu = lambda m: float(np.median([v for r in rows for v in r[m]["cpu_ms"]]))  # noqa: E731
    ratio = cpu("esm") / cpu(best)
    t["esm_cpu_at_most_0.3x_best_ecc"] = {"pass": ratio <= 0.3, "value": ratio, "best_ecc": best}
    return t


def format_table(result: dict) -> str:
    methods = result["methods"]
    lines = []
    head = f"{'image':<12}{'level':<11}" + "".join(f"| {m:<11} conv  FA " for m in methods)
    lines += ["per image (converged / false accepts of the trials):", head, "-" * len(head)]
    for r in result["rows"]:
        s = f"{r['image']:<12}{r['level']:<11}"
        for m in methods:
            a = r[m]
            s += f"| {'':<11}{a['converged'] / a['n'] * 100:>4.0f}% {a['false_accepts']:>3d} "
        lines.append(s)
    lines += ["", "pooled over the photographs:"]
    head = f"{'level':<14}" + "".join(f"| {m:<11} conv    FA  cpu ms " for m in methods)
    lines += [head, "-" * len(head)]
    for e in result["pooled"]:
        s = f"{e['level']:<14}"
        for m in methods:
            a = e[m]
            s += f"| {'':<11}{a['convergence_rate'] * 100:>4.1f}% {a['false_accept_rate'] * 100:>4.1f}% {a['median_cpu_ms']:>6.2f} "
        lines.append(s)
    if result.get("sequences"):
        lines += ["", "frame-to-frame sequences (the esm tracker, first-frame template, 8 px/frame):"]
        for q in result["sequences"]:
            lines.append(f"{q['image']:<12} {q['frames']} frames, median motion {q.get('median_motion_px', 0):.1f} px: "
                         f"{q['lost']} lost, {q['wrong']} tracked > 2 px off"
                         + (", PERMANENT LOSS" if q.get("permanent_loss") else "")
                         + (f", template refused: {q['refused']}" if q["refused"] else ""))
    lines.append("")
    for k, v in result["targets"].items():
        extra = {kk: vv for kk, vv in v.items() if kk != "pass"}
        lines.append(f"{'PASS' if v['pass'] else 'FAIL'}  {k}  {extra}")
    return "\n".join(lines)


def make_sequence(rng: np.random.Generator, ref: np.ndarray, n_frames: int = 80, step_px: float = 8.0,
                  side_px: float = 120.0):
    """(frames, H_i: frame-0 px -> frame-i px, roi (4,2) in frame 0): the image seen through a
    moving camera: the ROI square's corners follow a common random walk of ``step_px`` per frame
    (the median corner motion, with direction persistence, kept in the image) plus a per-corner
    projective wobble (bounded to +-15 px), frame to frame."""
    H, W = ref.shape
    x0, y0 = (W - side_px) / 2.0, (H - side_px) / 2.0
    roi = np.array([[x0, y0], [x0 + side_px, y0], [x0 + side_px, y0 + side_px], [x0, y0 + side_px]])
    pos = np.zeros(2)
    wob = np.zeros((4, 2))
    heading = rng.uniform(0, 2 * math.pi)
    frames, Hs = [], []
    limit = np.array([W, H]) / 2.0 - side_px / 2.0 - 40.0
    for i in range(n_frames):
        if i:
            heading += rng.normal(0.0, 0.4)
            step = step_px * np.array([math.cos(heading), math.sin(heading)])
            nxt = pos + step
            for k in range(2):  # bounce off the image borders
                if abs(nxt[k]) > limit[k]:
                    step[k] = -step[k]
                    heading = math.atan2(step[1], step[0])
            pos = pos + step
            wob = np.clip(wob + rng.normal(0.0, 1.5, (4, 2)), -15.0, 15.0)
        Hi = homography_from_corners(roi, roi + pos + wob)
        Hs.append(Hi)
        frames.append(cv2.warpPerspective(ref, Hi, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT))
    return frames, Hs, roi


def run_sequences(images: list[tuple[str, np.ndarray]], seed: int = 1, n_frames: int = 80, step_px: float = 8.0,
                  tracker: str = "esm") -> list[dict]:
    """Frame-to-frame tracking through the daemon's planar tracker (first-frame template from the
    ROI, its validation and re-detection policy) on each image's sequence: frames lost, frames
    tracked but more than 2 px wrong, and whether the loss at the end is permanent (the last 10
    frames all lost)."""
    from vsd.config import load_config
    from vsd.interfaces import CameraInfo, Frame
    from vsd.vision.trackers.planar import ESMTracker, LKTracker

    cls = {"esm": ESMTracker, "lk": LKTracker}[tracker]
    cfg = load_config(None, overrides={"target": {"kind": "texture"}, "vision": {"tracker": tracker}})
    half = cfg.target.size_m / 2.0
    square_o = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
    pts_o = np.asarray(cfg.target.points, float)[:, :2]
    out = []
    for name, ref in images:
        rng = np.random.default_rng([seed, zlib.crc32(name.encode()), 99])
        frames, Hs, roi = make_sequence(rng, ref, n_frames, step_px)
        cam = CameraInfo(ref.shape[1], ref.shape[0], 30.0, cfg.camera.K, np.zeros(5))
        row = {"image": name, "frames": n_frames, "lost": 0, "wrong": 0, "refused": ""}
        try:
            trk = cls({"template": "first-frame", "roi_px": roi.tolist()}, cam, cfg.target)
        except ValueError as exc:
            row["refused"] = str(exc)
            out.append(row)
            continue
        plane_to_0 = homography_from_corners(square_o, roi)
        lost_flags = []
        motion = []
        for i, (img, Hi) in enumerate(zip(frames, Hs)):
            r = trk.process(Frame(seq=i, stamp_ns=i * 33_000_000, image=img))
            truth = apply_homography(Hi @ plane_to_0, pts_o)
            if i:
                motion.append(float(np.median(np.linalg.norm(apply_homography(Hi, roi) - apply_homography(Hs[i - 1], roi), axis=1))))
            lost_flags.append(bool(r.lost))
            if r.lost:
                row["lost"] += 1
                if r.reason == "untrackable-template":
                    row["refused"] = trk.template_refused
            elif float(np.abs(np.asarray(r.points_px) - truth).max()) > 2.0:
                row["wrong"] += 1
        row["permanent_loss"] = all(lost_flags[-10:])
        row["median_motion_px"] = float(np.median(motion))
        out.append(row)
    return out
