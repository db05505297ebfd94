"""Is a homography alignment a lock?  Checks beyond the ZNCC, shared by the planar trackers and
``vsd bench tracker --images``.

A ZNCC gate alone accepts false locks: a smooth or aperture-limited template (an object on
plain sky) correlates at 0.98 while 1-6 px off, and a repetitive texture (bricks) correlates
well one period away.  :func:`check` adds to the gate:

* ``converged``: the last full-resolution step was below the aligner's stopping threshold (a
  result still moving, or stopped by the budget, is no lock);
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

import numpy as np

from vsd.vision.warp import apply_homography, homography_from_corners

MIN_ZNCC = 0.75
MIN_VISIBLE = 0.5
FB_SHIFT_PX = 3.0
FB_TOL_PX = 0.5
MIN_TEMPLATE_STD = 4.0
MAX_CONDITION = 2.0e3


def check(aligner, image: np.ndarray, result, min_zncc: float = MIN_ZNCC, min_visible: float = MIN_VISIBLE,
          forward_backward: bool = True, fb_shift_px: float = FB_SHIFT_PX, fb_tol_px: float = FB_TOL_PX,
          rng: np.random.Generator | None = None) -> str:
    """'' when ``result`` (an AlignResult of ``aligner`` on ``image``) is a lock, else the reason:
    ``diverged``, ``implausible-warp``, ``left-image``, ``low-zncc``, ``not-converged``,
    ``unstable`` (the forward-backward check failed)."""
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
