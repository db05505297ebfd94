"""ESM homography tracking (efficient second-order minimization on SL(3), Benhimane & Malis).

The course's algorithm: the template I* is related to the current image I by a homography
``G`` in SL(3); each iteration warps I by the current estimate, forms the error
``e = s(G) - s*`` and steps with the ESM Jacobian ``J_esm = 1/2 (J_I + J_I*) J_w J_G``
(the mean of the current and template gradients, which approximates the second-order Taylor
term), then composes ``G <- G exp(A(dz))`` with ``dz = -J_esm^+ e``.

What makes it fast and wide-basined here (see shared/reference/esm-tracker-notes.md):

* it works on a crop of the image around the current estimate (template box plus a margin);
* coarse-to-fine on a Gaussian pyramid; the coarsest level is solved for a similarity only
  (4 DOF, better conditioned) on slightly blurred images; a small or strongly foreshortened
  target starts on a finer level (it must keep ~11 px across on the top level used);
* an initial guess that already correlates well on the level below the top (a probe step,
  ZNCC >= ``probe_zncc``) starts there: small motions do not pay for the coarsest level;
* a poor fit on the coarsest level (ZNCC below ``coarse_restart_zncc``: the ~13 px coarse
  template fell into a false minimum) is retried from rotated (+-15, +-30 deg) and shifted
  starts and the best-correlating one is kept, and a final result that still correlates poorly
  is retried once from those restarts -- only hard frames pay for it;
* the normal equations come from separable image moments (:class:`vsd.vision.warp.MomentSystem`);
* photometric normalisation: the warped patch is mapped to zero mean / unit standard deviation
  like the template, and its gradient scaled by the same gain (invariance to gain and bias);
* it stops when an update moves the template corners by less than ``coarse_stop_px`` (coarse
  levels, level pixels) or ``stop_px`` (full resolution), within an iteration budget;
* the quality is the ZNCC between the warped patch and the template (1 = identical).

Coordinates: the public ``G`` maps template pixel coordinates (col, row) to image pixels.
Images are (H, W) uint8 or float32 grey.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from vsd.vision.warp import (
    _I3,
    SIMILARITY_BASIS,
    SL3_GENERATORS,
    MomentSystem,
    expm3,
    is_plausible_quad,
    pyramid,
    pyramid_levels_for,
    template_corners,
    translation,
    warp_visible,
)


@dataclass
class AlignResult:
    """Outcome of one alignment.

    ``G`` (3,3): template px -> image px.  ``iterations``: total over all pyramid levels.
    ``zncc``: zero-mean normalised cross-correlation of the final warped patch with the template
    (over the visible pixels), in [-1, 1].  ``converged``: the last full-resolution step was
    below the stopping threshold.  ``visible_fraction``: share of template pixels that fell
    inside the image.  ``corners_px`` (4,2): the template corners mapped by ``G``.
    """

    G: np.ndarray
    iterations: int
    zncc: float
    converged: bool
    visible_fraction: float
    corners_px: np.ndarray
    plausible: bool


_WARP_FLAGS = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP


class _TemplateLevel:
    """Precomputed template data at one pyramid level."""

    def __init__(self, T: np.ndarray, centre: tuple[float, float], dof: int, photometric: bool):
        self.h, self.w = T.shape
        self.centre = centre
        self.dof = dof
        self.Tc = translation(-centre[0], -centre[1])  # patch px -> centred template coords
        mean, std = cv2.meanStdDev(T)
        self.mean = float(mean[0, 0])
        self.std = max(float(std[0, 0]), 1e-6)
        self.T = np.ascontiguousarray(T, dtype=np.float32)
        self.T_interior = np.ascontiguousarray(self.T[1:-1, 1:-1])
        # photometric map of the template, s* = kT T - offT (zero mean, unit std when enabled)
        self.kT = 1.0 / self.std if photometric else 1.0
        self.offT = self.mean * self.kT if photometric else 0.0
        self.moments = MomentSystem(self.w, self.h, centre)
        # corners in centred coordinates, homogeneous (3,4), to measure step sizes
        c = template_corners(self.w, self.h) - np.asarray(centre)
        self.corners_h = np.vstack([c.T, np.ones(4)])
        self.corners_xy = np.ascontiguousarray(c.T)
        # first-order corner motion of a step: (8 displacements) = corner_jac @ dz
        cj = np.zeros((8, 8))
        for k, (x, y) in enumerate(c):
            for i, Ai in enumerate(SL3_GENERATORS):
                a, b, cc = Ai @ np.array([x, y, 1.0])
                cj[2 * k, i] = a - x * cc
                cj[2 * k + 1, i] = b - y * cc
        self.corner_jac = cj
        # solved parameters of this level's sub-algebra -> algebra matrix / corner motion,
        # including the -4 of the normal-equation scaling (see ESM._iterate)
        basis = {4: SIMILARITY_BASIS, 6: np.eye(8)[:, :6], 8: np.eye(8)}[dof]
        G8 = SL3_GENERATORS.reshape(8, 9).T
        self.step_map = np.vstack([-4.0 * G8 @ basis, -4.0 * cj @ basis])  # (17, dof)
        # (3x25 Hessian moments, 2x25 gradient moments) -> [B^T H B (dof*dof), B^T g (dof)]
        self.normal_map = self.moments.normal_map(dof)
        hi = self.h - 2
        wi = self.w - 2
        self.fields = np.full((3, hi, wi), 0.0, dtype=np.float32)   # gx, gy, e (touched now)
        self.weights = np.full((5, hi, wi), 0.0, dtype=np.float32)  # gx2, gxgy, gy2, gxe, gye
        self.S = np.zeros((self.h, self.w), dtype=np.float32)
        self.P = np.zeros((self.h, self.w), dtype=np.float32)
        self.dsize = (self.w, self.h)
        # persistent views into the buffers (slicing costs as much as a small OpenCV call)
        S, P, X, W = self.S, self.P, self.fields, self.weights
        self.S_right, self.S_left, self.S_down, self.S_up = S[1:-1, 2:], S[1:-1, :-2], S[2:, 1:-1], S[:-2, 1:-1]
        self.P_interior = P[1:-1, 1:-1]
        self.X0, self.X1, self.X2, self.X01 = X[0], X[1], X[2], X[0:2]
        self.W01, self.W2, self.W34 = W[0:2], W[2], W[3:5]


class ESM:
    """ESM tracker for one planar template.

    ``template``: (h, w) grey image (uint8 or float).  ``max_iterations``: budget per call, summed
    over pyramid levels.  ``levels``: pyrDown steps (None: until the coarsest side is ~12 px).
    ``coarse_similarity``: solve the coarsest level for 4 DOF only.  ``coarse_blur_sigma``:
    Gaussian blur (level px) of the coarsest level.  ``photometric``: gain/bias normalisation.
    ``stop_px`` / ``coarse_stop_px``: stopping thresholds on the corner motion of a step.
    ``margin``: crop margin around the current estimate, as a fraction of the template size.
    ``affine_levels``: solve that many levels below the coarsest for an affine warp (6 DOF).
    ``coarse_restart_zncc``: restart the coarsest level from other starts below this ZNCC
    (0 disables).  ``probe_zncc``: skip the top level when one probe step on the level below
    finds the initial guess correlating at least this well (0 disables).
    """

    def __init__(self, template: np.ndarray, *, max_iterations: int = 50, levels: int | None = None,
                 coarse_similarity: bool = True, coarse_blur_sigma: float = 1.0,
                 photometric: bool = True, stop_px: float = 0.1, coarse_stop_px: float = 0.8,
                 level_max_iterations: int = 15, margin: float = 0.45, min_margin_px: int = 12,
                 affine_levels: int = 0, coarse_restart_zncc: float = 0.96, probe_zncc: float = 0.85,
                 final_retry_zncc: float = 0.8):
        T = np.asarray(template)
        if T.ndim != 2 or min(T.shape) < 8:
            raise ValueError(f"template must be a 2-D grey image of at least 8x8 px, got shape {T.shape}")
        if max_iterations < 1:
            raise ValueError("max_iterations must be >= 1")
        self.height, self.width = T.shape
        self.max_iterations = int(max_iterations)
        self.affine_levels = int(affine_levels)
        self.coarse_restart_zncc = float(coarse_restart_zncc)
        self.probe_zncc = float(probe_zncc)
        self.final_retry_zncc = float(final_retry_zncc)
        self.retry_margin = 0.1  # ZNCC a retry must gain over a converged result to replace it
        self._coarse_result = None  # coarsest-level result of the last pass (for the retry)
        self.level_max_iterations = int(level_max_iterations)
        self.n_levels = pyramid_levels_for(self.width, self.height) if levels is None else int(levels)
        self.coarse_similarity = coarse_similarity
        self.coarse_blur_sigma = float(coarse_blur_sigma)
        self.photometric = photometric
        self.stop_px = float(stop_px)
        self.coarse_stop_px = float(coarse_stop_px)
        self.margin = float(margin)
        self.min_margin_px = int(min_margin_px)
        self.centre0 = ((self.width - 1) / 2.0, (self.height - 1) / 2.0)
        self._to_centred = translation(self.centre0[0], self.centre0[1])  # centred -> template px
        self._from_centred = translation(-self.centre0[0], -self.centre0[1])
        self.template = T.astype(np.float32)
        pyr = pyramid(self.template, self.n_levels)
        self.levels: list[_TemplateLevel] = []
        for lev, Tl in enumerate(pyr):
            f = 2.0 ** lev
            coarsest = lev == self.n_levels and lev > 0
            if coarsest and self.coarse_blur_sigma > 0:
                Tl = cv2.GaussianBlur(Tl, (0, 0), self.coarse_blur_sigma)
            dof = 4 if (coarsest and coarse_similarity) else 8
            if dof == 8 and lev > 0 and lev >= self.n_levels - self.affine_levels:
                dof = 6
            self.levels.append(_TemplateLevel(Tl, (self.centre0[0] / f, self.centre0[1] / f), dof, photometric))
        self.corners_template = template_corners(self.width, self.height)
        self._to_level = [np.diag([0.5 ** k, 0.5 ** k, 1.0]) for k in range(self.n_levels + 1)]
        self._from_level = [np.diag([2.0 ** k, 2.0 ** k, 1.0]) for k in range(self.n_levels + 1)]
        self._corner_list = [tuple(p) for p in (self.corners_template - np.asarray(self.centre0)).tolist()]

    # -- public API -------------------------------------------------------------------------
    def align(self, image: np.ndarray, G0: np.ndarray, restarts: bool = True) -> AlignResult:
        """Refine ``G0`` (3,3, template px -> image px) on ``image`` (H, W grey).

        ``restarts``: allow the coarse-level restarts (for a rough initial guess; a tracker
        following the previous frame's estimate may turn them off)."""
        if image.ndim != 2:
            raise ValueError("image must be grey (H, W)")
        r = self._align(image, G0, restarts, False, self.max_iterations)
        if (restarts and self.coarse_restart_zncc > 0 and self.final_retry_zncc > 0
                and r.zncc < self.final_retry_zncc and r.iterations < self.max_iterations - self.n_levels):
            # the result correlates poorly although the coarse fit looked fine: it was a false
            # coarse minimum after all -- rerun from the coarse restarts and keep the better one
            r2 = self._align(image, G0, True, True, self.max_iterations - r.iterations, avoid=self._coarse_result)
            r2.iterations += r.iterations
            # a converged result is only given up for a clearly better one: on a repetitive texture
            # a restart may reach a neighbouring repeat that correlates a little better
            if r2.zncc > r.zncc + (self.retry_margin if r.converged else 0.0):
                return r2
            r.iterations = r2.iterations
        return r

    def _align(self, image, G0, restarts: bool, force_restart: bool, budget: int,
               avoid: np.ndarray | None = None) -> AlignResult:
        """One coarse-to-fine pass.  ``force_restart``: at the coarsest level, try only the
        restart starts, all of them, skipping any that ends where ``avoid`` (a coarse result
        of an earlier pass, level coordinates) did."""
        self._coarse_result = None
        Gc = np.asarray(G0, dtype=float) @ self._to_centred  # centred template coords -> image px
        crop, ox, oy, full_inside = self._crop(image, Gc)
        if crop is None:
            return self._result(G0, 0, -1.0, False, 0.0)
        Gk = translation(-ox, -oy) @ Gc  # -> crop px
        crop_pyr = self._crop_pyramid(crop)
        total = 0
        converged = False
        zncc = -1.0
        visible = 1.0
        top = self._start_level(Gk)
        levels = list(range(top, -1, -1))
        if self.probe_zncc > 0 and top > 1 and not force_restart:
            # Probe: one step at the level below the top.  When the initial guess already
            # correlates well there (ZNCC >= probe_zncc) it lies inside that level's basin and the
            # top level would only spend iterations; otherwise the probe is dropped.
            pl = top - 1
            Lp = self.levels[pl]
            Gp = self._to_level[pl] @ Gk @ self._from_level[pl]
            G_new, step, z, _ = self._iterate(Lp, crop_pyr[pl], Gp, not full_inside, True)
            total += 1
            if math.isfinite(step) and z >= self.probe_zncc:
                Gk = self._from_level[pl] @ G_new @ self._to_level[pl]
                levels = list(range(pl - 1 if step < self.coarse_stop_px else pl, -1, -1))
        for lev in levels:
            L = self.levels[lev]
            img = crop_pyr[lev]
            coarsest = lev == self.n_levels and lev > 0
            if coarsest and self.coarse_blur_sigma > 0:
                img = cv2.GaussianBlur(img, (0, 0), self.coarse_blur_sigma)
            Gl = self._to_level[lev] @ Gk @ self._from_level[lev]
            cap = budget - total - lev  # keep one iteration for each finer level
            if lev > 0:
                cap = min(cap, self.level_max_iterations)
            stop = self.stop_px if lev == 0 else self.coarse_stop_px
            Gl_start = Gl
            forced = force_restart and coarsest
            if forced:
                ok, zncc = False, -2.0
            else:
                Gl, n, ok, done, zncc, visible = self._run_level(L, img, Gl, cap, stop, not full_inside,
                                                                   lev == 0 or coarsest)
                total += n
            if (restarts and coarsest and self.coarse_restart_zncc > 0
                    and (forced or not ok or zncc < self.coarse_restart_zncc)):
                # a poor coarse fit is a false minimum of the tiny coarse template: restart from
                # rotated / shifted guesses and keep the best-correlating one
                best = (zncc if ok else -2.0, Gl)
                for R in self._restarts(L):
                    cap = min(budget - total - lev, self.level_max_iterations)
                    if cap <= 0:
                        break
                    G2, n2, ok2, _, z2, v2 = self._run_level(L, img, Gl_start @ R, cap, stop, not full_inside, True)
                    total += n2
                    if forced and avoid is not None and self._same_place(G2, avoid, L):
                        continue
                    if ok2 and z2 > best[0]:
                        best = (z2, G2)
                        if z2 >= self.coarse_restart_zncc and not forced:
                            break
                if best[0] > -2.0:
                    Gl, ok = best[1], True
            if coarsest:
                self._coarse_result = Gl
            if not ok:
                return self._result(self._external(Gk, ox, oy), total, -1.0, False, visible)
            if lev == 0:
                converged = done
            Gk = self._from_level[lev] @ Gl @ self._to_level[lev] if lev else Gl
            if lev > 0 and not full_inside:
                full_inside = self._inside(Gk, crop.shape)
        return self._result(self._external(Gk, ox, oy), total, zncc, converged, visible)

    def _same_place(self, Ga: np.ndarray, Gb: np.ndarray, L) -> bool:
        """Both level homographies put every template corner within 1.5 level px."""
        a, b = self._corners_level(Ga, L), self._corners_level(Gb, L)
        return a is not None and b is not None and all(
            math.hypot(p[0] - q[0], p[1] - q[1]) < 1.5 for p, q in zip(a, b))

    @staticmethod
    def _corners_level(G: np.ndarray, L) -> list[tuple[float, float]] | None:
        c = G @ L.corners_h
        if np.any(c[2] == 0):
            return None
        return list(zip((c[0] / c[2]).tolist(), (c[1] / c[2]).tolist()))

    def _start_level(self, Gk: np.ndarray) -> int:
        """The coarsest pyramid level worth using for this estimate: the template's image must
        keep >= ~11 px across at that level in its narrowest direction (a strongly
        foreshortened or small target has too few pixels on the coarse levels to align)."""
        c = self._corners(Gk)
        if c is None:
            return self.n_levels
        (x0, y0), (x1, y1), (x2, y2), (x3, y3) = c
        w1 = math.hypot(0.5 * (x1 + x2 - x0 - x3), 0.5 * (y1 + y2 - y0 - y3))  # bimedians
        w2 = math.hypot(0.5 * (x2 + x3 - x0 - x1), 0.5 * (y2 + y3 - y0 - y1))
        narrow = min(w1, w2)
        top = self.n_levels
        while top > 0 and narrow / (2.0 ** top) < 11.0:
            top -= 1
        return top

    def _run_level(self, L, img, Gl, cap, stop, need_mask, want_zncc):
        """Iterate on one level.  Returns (Gl, iterations, finite, stopped on step, zncc, visible)."""
        n = 0
        zncc, visible = -1.0, 1.0
        while n < cap:
            G_new, step, zncc, visible = self._iterate(L, img, Gl, need_mask, want_zncc)
            n += 1
            if not math.isfinite(step):
                return Gl, n, False, False, -1.0, visible
            Gl = G_new
            if step < stop:
                return Gl, n, True, True, zncc, visible
        return Gl, n, True, False, zncc, visible

    def _restarts(self, L) -> list[np.ndarray]:
        """Alternative starting offsets for the coarsest level (centred template coordinates):
        rotations by +-15 and +-30 deg, then shifts by a third of the template size."""
        out = []
        for deg in (15.0, -15.0, 30.0, -30.0):
            c, s_ = math.cos(math.radians(deg)), math.sin(math.radians(deg))
            out.append(np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]]))
        d = max(L.w, L.h) / 3.0
        for dx, dy in ((d, 0.0), (-d, 0.0), (0.0, d), (0.0, -d)):
            out.append(translation(dx, dy))
        return out

    def roi(self, image_shape, G0: np.ndarray) -> tuple[int, int, int, int]:
        """The region of interest ``(x0, y0, x1, y1)`` (px, x1/y1 exclusive) that :meth:`align`
        works on for an initial guess ``G0``: the template box plus the margin, clipped."""
        Gc = np.asarray(G0, dtype=float) @ self._to_centred
        box = self._crop_box(image_shape, Gc)
        if box is None:
            return (0, 0, 0, 0)
        return box

    # -- internals --------------------------------------------------------------------------
    def _corners(self, G: np.ndarray) -> list[tuple[float, float]] | None:
        """The 4 template corners (centred coords) mapped by G, as Python floats (cheap)."""
        (a, b, c), (d, e, f), (g, h, i) = G.tolist()
        out = []
        for x, y in self._corner_list:
            w = g * x + h * y + i
            if not (w > 0.0 or w < 0.0):
                return None
            out.append(((a * x + b * y + c) / w, (d * x + e * y + f) / w))
        if not all(math.isfinite(u) and math.isfinite(v) for u, v in out):
            return None
        return out

    def _external(self, Gk: np.ndarray, ox: int, oy: int) -> np.ndarray:
        G = translation(ox, oy) @ Gk @ self._from_centred
        return G / G[2, 2]

    def _result(self, G, iterations, zncc, converged, visible) -> AlignResult:
        G = np.asarray(G, dtype=float)
        c = self._corners(G @ self._to_centred)
        corners = np.array(c) if c is not None else np.full((4, 2), np.nan)
        return AlignResult(G=G, iterations=int(iterations), zncc=float(zncc), converged=bool(converged),
                           visible_fraction=float(visible), corners_px=corners,
                           plausible=c is not None and is_plausible_quad(corners))

    def _crop_box(self, shape, Gc: np.ndarray):
        c = self._corners(Gc)
        if c is None:
            return None
        H, W = shape[:2]
        m = max(self.min_margin_px, self.margin * max(self.width, self.height))
        step = 2 ** self.n_levels
        us = [p[0] for p in c]
        vs = [p[1] for p in c]
        x0 = (max(int(math.floor(min(us) - m)), 0) // step) * step
        y0 = (max(int(math.floor(min(vs) - m)), 0) // step) * step
        x1 = min(int(math.ceil(max(us) + m)) + 1, W)
        y1 = min(int(math.ceil(max(vs) + m)) + 1, H)
        if x1 - x0 < 8 or y1 - y0 < 8:
            return None
        return x0, y0, x1, y1

    def _crop(self, image: np.ndarray, Gc: np.ndarray):
        """A float32 crop around the estimate: template box + margin, origin aligned to the
        coarsest pyramid level.  Returns (crop, ox, oy, template fully inside the crop)."""
        box = self._crop_box(image.shape, Gc)
        if box is None:
            return None, 0, 0, False
        x0, y0, x1, y1 = box
        crop = image[y0:y1, x0:x1]
        if crop.dtype != np.uint8:
            crop = crop.astype(np.float32)
        inside = self._inside(translation(-x0, -y0) @ Gc, crop.shape)
        return crop, x0, y0, inside

    def _crop_pyramid(self, crop: np.ndarray) -> list[np.ndarray]:
        """float32 pyramid of the crop.  A uint8 crop is reduced in uint8 (several times faster;
        the +-0.5 grey-level rounding only touches the coarse levels, which just seed the
        finer ones) and converted level by level."""
        levels = [crop]
        for _ in range(self.n_levels):
            levels.append(cv2.pyrDown(levels[-1]))
        if crop.dtype == np.uint8:
            levels = [lv.astype(np.float32) for lv in levels]
        return levels

    def _inside(self, Gk: np.ndarray, shape) -> bool:
        c = self._corners(Gk)
        if c is None:
            return False
        h, w = shape
        return all(1.0 <= u <= w - 2.0 and 1.0 <= v <= h - 2.0 for u, v in c)

    def _iterate(self, L: _TemplateLevel, img: np.ndarray, Gl: np.ndarray, need_mask: bool,
                 want_zncc: bool = True):
        """One ESM step at a level.  Returns (new Gl, corner motion of the step (level px),
        ZNCC before the step, visible fraction)."""
        P, mask, visible = warp_visible(img, Gl @ L.Tc, L.dsize, need_mask, dst=L.P)
        if P is None:
            return Gl, float("nan"), -1.0, visible
        kT, offT = L.kT, L.offT
        if self.photometric:
            mean, std = cv2.meanStdDev(P, mask=mask)
            k = 1.0 / max(float(std[0, 0]), 1e-6)
            off = float(mean[0, 0]) * k
            if mask is not None:  # normalise the template over the same visible pixels
                mean, std = cv2.meanStdDev(L.T, mask=mask)
                kT = 1.0 / max(float(std[0, 0]), 1e-6)
                offT = float(mean[0, 0]) * kT
        else:
            k, off = 1.0, 0.0
        X = L.fields
        # ESM gradient: grad(k P) + grad(kT T*) = grad(k P + kT T*) (linearity); the 1/2 factors
        # of the mean gradient and of the central difference are applied to the 8x8 system below.
        cv2.addWeighted(P, k, L.T, kT, 0.0, dst=L.S)
        cv2.subtract(L.S_right, L.S_left, dst=L.X0)
        cv2.subtract(L.S_down, L.S_up, dst=L.X1)
        cv2.addWeighted(L.P_interior, k, L.T_interior, -kT, offT - off, dst=L.X2)  # e = s(G) - s*
        if mask is not None:
            # valid where the pixel and its 4 neighbours (used by the gradient) are visible
            mi = cv2.erode(mask, np.ones((3, 3), np.uint8))[1:-1, 1:-1].astype(np.float32)
            X *= mi
            n_valid = max(float(mi.sum()), 1.0)
        else:
            n_valid = float(L.moments.n_pixels)
        np.multiply(L.X0, L.X01, out=L.W01)
        np.multiply(L.X1, L.X1, out=L.W2)
        np.multiply(L.X01, L.X2, out=L.W34)
        m = L.moments.moments(L.weights)
        if want_zncc:
            e = L.X2
            if self.photometric:  # both sides zero-mean, unit-variance: mean(e^2) = 2 - 2 zncc
                zncc = 1.0 - 0.5 * float(np.vdot(e, e)) / n_valid
            else:  # raw intensities: var(P - T) = sP^2 + sT^2 - 2 cov(P, T)
                mp, sp = (float(v[0, 0]) for v in cv2.meanStdDev(L.P_interior, mask=None if mask is None else mask[1:-1, 1:-1]))
                mt, st = (float(v[0, 0]) for v in cv2.meanStdDev(L.T_interior, mask=None if mask is None else mask[1:-1, 1:-1]))
                var_e = float(np.vdot(e, e)) / n_valid - (mp - mt) ** 2
                zncc = (sp * sp + st * st - var_e) / max(2.0 * sp * st, 1e-12)
        else:
            zncc = -1.0
        # One product gives the level's normal equations [Hs (dof x dof) | g (dof)] from the 125
        # moments: Hs = 16 J_esm^T J_esm and g = 4 J_esm^T e (J_esm = X[0:2] / 4 J_w J_G); the
        # resulting factor -4 is folded into the step maps.
        d = L.dof
        ne = L.normal_map @ m.reshape(-1)
        ok, sol = cv2.solve(ne[:d * d].reshape(d, d), ne[d * d:].reshape(d, 1), flags=cv2.DECOMP_CHOLESKY)
        if not ok:
            return Gl, float("nan"), zncc, visible
        return self._apply_step(L, Gl, sol.ravel()) + (zncc, visible)

    @staticmethod
    def _apply_step(L: _TemplateLevel, Gl: np.ndarray, sol: np.ndarray):
        """Compose Gl with exp(A(dz)) for the solved parameters of the level's sub-algebra
        (dz = -4 sol, see above).  Returns (new Gl, corner motion of the step in level px)."""
        v = L.step_map @ sol  # [A (9), corner displacements (8)]
        A = v[:9].reshape(3, 3)
        step = float(np.abs(v[9:]).max())
        # the corner motion bounds the unit-free (conjugated) size of A: step / radius
        if step > 0.015 * L.moments.radius:
            E = expm3(A)
        else:  # small step: degree-3 Taylor (relative error < 1e-7)
            A2 = A @ A
            E = _I3 + A + A2 @ (0.5 * _I3 + A * (1.0 / 6.0))
        return Gl @ E, step


def zncc(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Zero-mean normalised cross-correlation of two same-shape images (optional uint8 mask)."""
    a = a.astype(np.float64)
    b = b.astype(np.float64)
    if mask is not None:
        sel = mask.astype(bool)
        a, b = a[sel], b[sel]
    a = a - a.mean()
    b = b - b.mean()
    den = math.sqrt(float((a * a).sum() * (b * b).sum()))
    return float((a * b).sum() / den) if den > 0 else 0.0
