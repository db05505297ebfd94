"""Point depths for IBVS without a model: estimated online from the camera's own motion, or held
constant at the goal's.

The point interaction matrix splits into a part scaled by the inverse depth and a part that is
not (course, "Interaction matrix of a point"; normalised coordinates x, y, camera frame c):

    xdot = (1/Z) Lt(x, y) v + Lw(x, y) w,   Lt = [[-1, 0, x], [0, -1, y]],
    Lw = [[x y, -(1 + x^2), y], [1 + y^2, -x y, -x]]

so one executed camera twist ``(v, w)`` held for ``dt`` and the feature motion it caused give,
per point, two equations in one unknown: ``(Lt v) (1/Z) = xdot - Lw w``, solved by least squares
(MVTB's ``IBVS(depthest=True)`` does the same in pixels).  The Jacobians are taken at the
midpoint of the two observations (the finite difference is centred there).  A point whose
``Lt v`` is too small (no translation across its line of sight: rotation only, or motion
straight along the ray) keeps its previous estimate, as does one whose estimate is not a
positive depth.  A first-order filter (``smoothing``) damps pixel noise.
"""

from __future__ import annotations

import numpy as np

#: |Lt v| dt below this (normalised units, ~0.01 px at f = 800 px) carries no depth information.
MIN_PARALLAX = 1e-5


def inverse_depths_from_motion(xy_prev: np.ndarray, xy_now: np.ndarray, v_c: np.ndarray,
                               dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``(1/Z, informative)``, each (N,): the least-squares inverse depth of each point from its
    normalised coordinates before and after the camera twist ``v_c`` (6,: m/s, rad/s, camera
    frame at the start of the motion) was held for ``dt`` seconds; ``informative`` is False where
    the motion gave no parallax for that point (its 1/Z is then 0)."""
    xy_prev = np.asarray(xy_prev, float)
    xy_now = np.asarray(xy_now, float)
    v = np.asarray(v_c, float)[:3]
    w = np.asarray(v_c, float)[3:]
    x, y = 0.5 * (xy_prev[:, 0] + xy_now[:, 0]), 0.5 * (xy_prev[:, 1] + xy_now[:, 1])
    # Lt v and Lw w per point, (N, 2)
    a = np.column_stack([-v[0] + x * v[2], -v[1] + y * v[2]])
    rot = np.column_stack([x * y * w[0] - (1.0 + x * x) * w[1] + y * w[2],
                           (1.0 + y * y) * w[0] - x * y * w[1] - x * w[2]])
    b = (xy_now - xy_prev) / dt - rot
    aa = np.einsum("ij,ij->i", a, a)
    informative = np.sqrt(aa) * dt > MIN_PARALLAX
    inv_Z = np.where(informative, np.einsum("ij,ij->i", a, b) / np.where(informative, aa, 1.0), 0.0)
    return inv_Z, informative


class DepthEstimator:
    """Online point depths from consecutive measurements and the twist executed between them.

    ``Z0``: (N,) the depths used until the motion has told more (the goal's Z* is a fair
    start); ``smoothing`` in [0, 1): weight of the previous estimate in the first-order filter;
    ``Z_bounds``: estimates outside are discarded (m)."""

    def __init__(self, Z0: np.ndarray, smoothing: float = 0.0, Z_bounds: tuple[float, float] = (0.01, 100.0)):
        if not 0.0 <= smoothing < 1.0:
            raise ValueError(f"smoothing must be in [0, 1), got {smoothing}")
        self.Z = np.asarray(Z0, float).copy()
        self.smoothing = float(smoothing)
        self.Z_bounds = Z_bounds
        self._xy_prev: np.ndarray | None = None
        self.updates = 0

    def update(self, xy_now: np.ndarray, v_c_executed: np.ndarray | None, dt: float) -> np.ndarray:
        """The depths (N,) after this measurement.  ``v_c_executed``: the camera twist held since
        the previous measurement (None: the first, or nothing executed)."""
        xy_now = np.asarray(xy_now, float)
        if self._xy_prev is not None and v_c_executed is not None and self._xy_prev.shape == xy_now.shape:
            inv_Z, ok = inverse_depths_from_motion(self._xy_prev, xy_now, v_c_executed, dt)
            with np.errstate(divide="ignore"):
                Z_new = np.where(ok & (inv_Z > 0), 1.0 / np.where(inv_Z > 0, inv_Z, 1.0), np.nan)
            lo, hi = self.Z_bounds
            use = np.isfinite(Z_new) & (Z_new >= lo) & (Z_new <= hi)
            s = self.smoothing
            self.Z = np.where(use, (1.0 - s) * np.where(use, Z_new, 0.0) + s * self.Z, self.Z)
            self.updates += int(np.any(use))
        self._xy_prev = xy_now.copy()
        return self.Z.copy()
