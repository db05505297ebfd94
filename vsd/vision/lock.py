"""Is a homography alignment a lock?  Checks beyond the ZNCC, shared by the planar trackers and
``vsd bench tracker --images``.

A ZNCC gate alone accepts false locks: a smooth or aperture-limited template (an object on
plain sky) correlates at 0.98 while 1-6 px off, and a repetitive texture (bricks) correlates
well one period away.  :func:`check` adds to the gate:

* ``converged``: the last full-resolution step was below the aligner's stopping threshold (a
  result still moving, or stopped by the budget, is no lock);
* noise-aware ZNCC: a true lock's ZNCC is set by the noise of the template and the image
  (:func:`expected_zncc`, from Immerkaer's noise estimate); a result more than ``noise_margin``
  below it is a wrong place that happens to correlate (on the real-photograph benchmark every
  accepted result more than 2 px off scored 0.77-0.98 where a lock scores 0.99+);
* forward-backward: the alignment restarted from the result displaced by a few pixels (corners
  moved along the template's weakest direction and at random) must come back to the same place
  (within ``fb_tol_px``): a false minimum of a smooth template does not hold; the true one does.

:func:`template_problem` is the teach-time check: the template's Gauss-Newton matrix (the
8x8 normal matrix of its gradients on SL(3), at full resolution and at the coarsest level) must
be well conditioned, and there must be texture at all.  An untrackable template is refused with
the reason, before it is ever tracked.

Units: pixels of the image / template; ZNCC in [-1, 1].
"""

from __future__ import annotations

import cv2
import numpy as np

from vsd.vision.warp import apply_homography, homography_from_corners

MIN_ZNCC = 0.75
MIN_VISIBLE = 0.5
FB_SHIFT_PX = 6.0
FB_TOL_PX = 0.5
MIN_TEMPLATE_STD = 4.0
MAX_CONDITION = 2.0e3
NOISE_MARGIN = 0.03


def noise_sigma(img: np.ndarray) -> float:
    """Gaussian noise sigma (grey levels) of an image region, Immerkaer's estimator (a Laplacian
    difference kernel that cancels smooth structure; robust enough for textured regions)."""
    f = np.asarray(img, np.float32)
    if f.shape[0] < 3 or f.shape[1] < 3:
        return 0.0
    k = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)
    r = cv2.filter2D(f, cv2.CV_32F, k)[1:-1, 1:-1]
    return float(np.sqrt(np.pi / 2.0) * np.mean(np.abs(r)) / 6.0)


def expected_zncc(template: np.ndarray, image: np.ndarray, corners_px: np.ndarray) -> float:
    """The ZNCC a perfect lock would reach given the noise of the template and of the image
    where the result lies: prod over both of sqrt(signal variance / total variance)."""
    h, w = image.shape[:2]
    x0, y0 = np.floor(corners_px.min(axis=0)).astype(int)
    x1, y1 = np.ceil(corners_px.max(axis=0)).astype(int) + 1
    region = image[max(0, y0):min(h, y1), max(0, x0):min(w, x1)]
    rho = 1.0
    for a in (template, region):
        if a.size < 9:
            continue
        var = float(np.var(a.astype(np.float32)))
        n = noise_sigma(a)
        rho *= np.sqrt(max(var - n * n, 0.0) / var) if var > 0 else 0.0
    return float(rho)


def check(aligner, image: np.ndarray, result, min_zncc: float = MIN_ZNCC, min_visible: float = MIN_VISIBLE,
          forward_backward: bool = True, fb_shift_px: float = FB_SHIFT_PX, fb_tol_px: float = FB_TOL_PX,
          rng: np.random.Generator | None = None, noise_margin: float = NOISE_MARGIN) -> str:
    """'' when ``result`` (an AlignResult of ``aligner`` on ``image``) is a lock, else the reason:
    ``diverged``, ``implausible-warp``, ``left-image``, ``low-zncc``, ``not-converged``,
    ``low-zncc-for-noise`` (below what a true lock reaches at this noise level, by more than
    ``noise_margin``), ``unstable`` (the forward-backward check failed)."""
    r = result
    if r.iterations == 0 or not np.all(np.isfinite(r.G)):
        return "diverged"
    if not r.plausible:
        return "implausible-warp"
    if r.visible_fraction < min_visible:
        return "left-image"
    if r.zncc < min_zncc:
        return "low-zncc"
    if not r.converged:
        return "not-converged"
    if r.zncc < expected_zncc(aligner.template, image, r.corners_px) - noise_margin:
        return "low-zncc-for-noise"
    if forward_backward and fb_shift_px > 0:
        corners = aligner.corners_template
        rng = rng if rng is not None else np.random.default_rng(0)
        shift = rng.normal(0.0, 1.0, (4, 2))
        shift *= fb_shift_px / np.sqrt(np.mean(np.sum(shift * shift, axis=1)))
        G_start = homography_from_corners(corners, r.corners_px + shift)
        back = aligner.align(image, G_start, restarts=False)
        if not np.all(np.isfinite(back.G)):
            return "unstable"
        d = np.linalg.norm(apply_homography(back.G, corners) - r.corners_px, axis=1)
        if float(d.max()) > fb_tol_px:
            return "unstable"
    return ""


def template_gn_eigenvalues(template: np.ndarray) -> np.ndarray:
    """(8,) ascending eigenvalues of the template's Gauss-Newton matrix for a homography moved by
    its 4 corners: ``J^T J / N`` with ``J = grad(s*) . d(x)/d(corners)`` over the N interior
    pixels, ``s*`` the template at zero mean and unit std (units: 1/px^2 of corner motion)."""
    T = np.asarray(template, np.float64)
    h, w = T.shape
    s = (T - T.mean()) / max(float(T.std()), 1e-9)
    gx = 0.5 * (s[1:-1, 2:] - s[1:-1, :-2])
    gy = 0.5 * (s[2:, 1:-1] - s[:-2, 1:-1])
    ys, xs = np.mgrid[1:h - 1, 1:w - 1]
    pts = np.column_stack([xs.ravel(), ys.ravel()]).astype(np.float64)
    corners = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], np.float64)
    eps = 1e-3
    J = np.empty((pts.shape[0], 8))
    for k in range(8):
        c = corners.copy()
        c[k // 2, k % 2] += eps
        moved = apply_homography(homography_from_corners(corners, c), pts)
        d = (moved - pts) / eps
        J[:, k] = gx.ravel() * d[:, 0] + gy.ravel() * d[:, 1]
    return np.linalg.eigvalsh(J.T @ J / len(pts))


def template_problem(template: np.ndarray, min_std: float = MIN_TEMPLATE_STD,
                     max_condition: float = MAX_CONDITION) -> str:
    """'' when the template can be tracked by homography, else why not: too little texture
    (grey-level std below ``min_std``), or the aperture problem (the Gauss-Newton matrix's
    condition number above ``max_condition``: some corner motion barely changes the image, e.g.
    an edge or a small object on a plain background)."""
    T = np.asarray(template)
    std = float(np.std(T.astype(np.float64)))
    if std < min_std:
        return f"too little texture: grey-level std {std:.1f} < {min_std:g}"
    ev = template_gn_eigenvalues(T)
    cond = float(ev[-1] / max(ev[0], 1e-12))
    if cond > max_condition:
        return (f"aperture problem: the template's Gauss-Newton matrix has condition number {cond:.3g} "
                f"(> {max_condition:g}): a corner motion barely changes the image")
    return ""
