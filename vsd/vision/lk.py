"""Inverse-compositional Lucas-Kanade homography tracking (Baker & Matthews), the course's
baseline for ESM.

The roles of image and template are swapped: the step minimises
``sum [I*(w(x; dz)) - I(w(x; G))]^2`` so the Jacobian ``J* = grad I* J_w J_G`` and the Gauss-Newton
matrix ``S = J*^T J*`` are the template's, computed once before tracking; each iteration only
warps, forms ``e = s(G) - s*``, solves ``S dz = J*^T e`` and composes with the inverse increment
``G <- G exp(A(dz))^-1 = G exp(-A(dz))``.

It shares everything else with :class:`vsd.vision.esm.ESM` (SL(3) warps, crop, pyramid with a
similarity-only coarsest level, photometric normalisation, stopping, budget, ZNCC, masks), so
the two differ only in the step -- which is the comparison the course makes: ESM's mean of the
current and template gradients is a second-order step, IC-LK's is first order.
"""

from __future__ import annotations

import cv2
import numpy as np

from vsd.vision.esm import ESM, _TemplateLevel
from vsd.vision.warp import SIMILARITY_BASIS, sl3_exp_step, warp_visible


class InverseCompositionalLK(ESM):
    """IC-LK homography tracker; same constructor and :meth:`align` as :class:`ESM`."""

    def __init__(self, template: np.ndarray, **kwargs):
        super().__init__(template, **kwargs)
        for L in self.levels:
            self._precompute(L)

    @staticmethod
    def _precompute(L: _TemplateLevel) -> None:
        Ts = L.T * np.float32(L.kT)  # s* up to its constant offset
        L.lk_g = np.stack([Ts[1:-1, 2:] - Ts[1:-1, :-2], Ts[2:, 1:-1] - Ts[:-2, 1:-1]]).astype(np.float32) * 0.5
        W = np.stack([L.lk_g[0] * L.lk_g[0], L.lk_g[0] * L.lk_g[1], L.lk_g[1] * L.lk_g[1]])
        m = L.moments.moments(W)
        L.lk_H = L.moments.hessian(m)
        L.lk_H_sim = L.moments.hessian_similarity(m)
        L.lk_w2 = np.empty((2,) + L.lk_g.shape[1:], np.float32)

    def _iterate(self, L: _TemplateLevel, img: np.ndarray, Gl: np.ndarray, need_mask: bool,
                 want_zncc: bool = True):
        P, mask, visible = warp_visible(img, Gl @ L.Tc, (L.w, L.h), need_mask)
        if P is None:
            return Gl, float("nan"), -1.0, visible
        kT, offT = L.kT, L.offT
        if self.photometric:
            mean, std = cv2.meanStdDev(P, mask=mask)
            k = 1.0 / max(float(std[0, 0]), 1e-6)
            off = float(mean[0, 0]) * k
            if mask is not None:  # the template normalised over the same visible pixels (mean and std)
                mean_t, std_t = cv2.meanStdDev(L.T, mask=mask)
                kT = 1.0 / max(float(std_t[0, 0]), 1e-6)
                offT = float(mean_t[0, 0]) * kT
        else:
            k, off = 1.0, 0.0
        e = cv2.addWeighted(P[1:-1, 1:-1], k, L.T_interior, -kT, offT - off)
        g = L.lk_g
        if mask is not None:
            mi = cv2.erode(mask, np.ones((3, 3), np.uint8))[1:-1, 1:-1].astype(np.float32)
            e *= mi
            gm = g * (mi * np.float32(kT / L.kT))  # lk_g holds the whole template's scale
            Wh = np.stack([gm[0] * gm[0], gm[0] * gm[1], gm[1] * gm[1]])
            mh = L.moments.moments(Wh)
            H8 = L.moments.hessian(mh)
            H4 = L.moments.hessian_similarity(mh)
            n_valid = max(float(mi.sum()), 1.0)
        else:
            H8, H4 = L.lk_H, L.lk_H_sim
            n_valid = float(L.moments.n_pixels)
        W = L.lk_w2
        np.multiply(g, e, out=W)
        m = L.moments.moments(W)
        zncc = 1.0 - 0.5 * float(np.vdot(e, e)) / n_valid if (want_zncc and self.photometric) else -1.0
        if L.dof == 4:
            ok, sol = cv2.solve(H4, L.moments.gradient_similarity(m).reshape(-1, 1), flags=cv2.DECOMP_CHOLESKY)
            if not ok:
                return Gl, float("nan"), zncc, visible
            dp = SIMILARITY_BASIS @ sol.ravel()
        else:
            ok, sol = cv2.solve(H8, L.moments.gradient(m).reshape(-1, 1), flags=cv2.DECOMP_CHOLESKY)
            if not ok:
                return Gl, float("nan"), zncc, visible
            dp = sol.ravel()
        step = float(np.abs(L.corner_jac @ dp).max())
        return Gl @ sl3_exp_step(-dp, L.moments.radius), step, zncc, visible
