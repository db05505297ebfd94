"""Homography warps on SL(3), image pyramids and the separable-moment normal equations.

Shared by the ESM tracker (:mod:`vsd.vision.esm`) and the inverse-compositional Lucas-Kanade
baseline (:mod:`vsd.vision.lk`).

Conventions
-----------
* A homography ``G`` (3,3) maps *template* coordinates to *image* pixels:
  ``s [u, v, 1]^T = G [x, y, 1]^T``.  Inside the trackers the template coordinates are
  centred on the template (``x = col - c_x``) so the generators act about the template centre.
* SL(3) parametrization of the course: ``G(z) = exp(sum_i z_i A_i)`` with the eight trace-free
  generators ``A_1..A_8`` of :data:`SL3_GENERATORS` (det G = 1, no singular parametrization).
* Compositional update ``G <- G exp(A(dz))``: the Jacobian of the warp w.r.t. z is taken at
  z = 0, where generator ``A_i`` moves template point (x, y) by the motion field
  ``(a - x c, b - y c)`` with ``(a, b, c) = A_i [x, y, 1]``.  Each field is a polynomial of
  degree <= 2 in (x, y), so every entry of ``J^T J`` and ``J^T e`` is a sum of image moments
  ``sum_pixels w(x, y) x^a y^b`` of five weight images (gx^2, gx gy, gy^2, gx e, gy e).  A moment
  matrix is separable: ``M = Vy^T W Vx`` with Vandermonde matrices of the pixel coordinates, so
  the normal equations cost one batched matrix product per iteration and the q x 8 Jacobian
  is never formed (:class:`MomentSystem`).
* Pyramids follow ``cv2.pyrDown``: level-l pixel i sits at level-(l-1) pixel 2i, so a point's
  level-l coordinates are its level-0 coordinates divided by 2^l (:func:`level_homography`).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

# The eight generators of sl(3) in the course's order (translation x, y; shears; the two
# trace-free diagonal terms; the two projective terms).
SL3_GENERATORS = np.array([
    [[0, 0, 1], [0, 0, 0], [0, 0, 0]],
    [[0, 0, 0], [0, 0, 1], [0, 0, 0]],
    [[0, 1, 0], [0, 0, 0], [0, 0, 0]],
    [[0, 0, 0], [1, 0, 0], [0, 0, 0]],
    [[1, 0, 0], [0, -1, 0], [0, 0, 0]],
    [[0, 0, 0], [0, -1, 0], [0, 0, 1]],
    [[0, 0, 0], [0, 0, 0], [1, 0, 0]],
    [[0, 0, 0], [0, 0, 0], [0, 1, 0]],
], dtype=float)

# Motion fields of the generators at z = 0 as polynomials: for generator i the template point
# (x, y) moves by (sum_k P[i][k] x^a y^b, sum_k Q[i][k] x^a y^b) with k = (a, b).
_FIELD_X = [{(0, 0): 1.0}, {}, {(0, 1): 1.0}, {}, {(1, 0): 1.0}, {(1, 0): -1.0},
            {(2, 0): -1.0}, {(1, 1): -1.0}]
_FIELD_Y = [{}, {(0, 0): 1.0}, {}, {(1, 0): 1.0}, {(0, 1): -1.0}, {(0, 1): -2.0},
            {(1, 1): -1.0}, {(0, 2): -1.0}]

# Similarity sub-algebra (4 DOF) expressed in the generator basis: z = SIMILARITY_BASIS @ w,
# w = [tx, ty, rotation, log-scale/3]; rotation = A4 - A3, isotropic scale = A5 - 2 A6
# (= diag(1, 1, -2), which moves (x, y) by 3 (x, y)).
SIMILARITY_BASIS = np.array([
    [1, 0, 0, 0],
    [0, 1, 0, 0],
    [0, 0, -1, 0],
    [0, 0, 1, 0],
    [0, 0, 0, 1],
    [0, 0, 0, -2],
    [0, 0, 0, 0],
    [0, 0, 0, 0],
], dtype=float)


def sl3_algebra(z: np.ndarray) -> np.ndarray:
    """(8,) parameters -> the (3,3) trace-free matrix ``A(z) = sum z_i A_i``."""
    z1, z2, z3, z4, z5, z6, z7, z8 = (float(v) for v in z)
    return np.array([[z5, z3, z1], [z4, -z5 - z6, z2], [z7, z8, z6]])


_I3 = np.eye(3)


def expm3(A: np.ndarray) -> np.ndarray:
    """Matrix exponential of a (3,3) matrix: scaling and squaring with a degree-6 Taylor
    polynomial (relative error < 1e-10 once scaled below norm 0.25)."""
    norm = float(np.abs(A).sum(axis=1).max())
    s = 0
    if norm > 0.25:
        s = int(math.ceil(math.log2(norm / 0.25)))
        A = A * (0.5 ** s)
    E = _I3 + A @ (_I3 + (A / 2.0) @ (_I3 + (A / 3.0) @ (_I3 + (A / 4.0) @ (_I3 + (A / 5.0) @ (_I3 + A / 6.0)))))
    for _ in range(s):
        E = E @ E
    return E


def sl3_exp(z: np.ndarray) -> np.ndarray:
    """(8,) -> (3,3) ``G(z) = exp(A(z))`` with det G = 1."""
    return expm3(sl3_algebra(z))


def sl3_exp_step(z, radius: float = 1.0) -> np.ndarray:
    """Fast ``exp(A(z))`` for tracker steps.

    ``radius``: the template's size scale (px) in the coordinates z acts on; the step is judged
    small on the conjugated algebra ``S^-1 A S`` (S = diag(r, r, 1)), which has the same
    exponential up to conjugation but unit-free entries.  Small steps (all conjugated entries
    <= 0.02) use a degree-3 Taylor polynomial (relative error < 1e-7), others :func:`expm3`.
    """
    z1, z2, z3, z4, z5, z6, z7, z8 = z.tolist() if isinstance(z, np.ndarray) else z
    A = np.array([[z5, z3, z1], [z4, -z5 - z6, z2], [z7, z8, z6]])
    ir = 1.0 / radius
    if max(abs(z1) * ir, abs(z2) * ir, abs(z3), abs(z4), abs(z5), abs(z6), abs(z7) * radius,
           abs(z8) * radius) > 0.02:
        return expm3(A)
    A2 = A @ A
    return _I3 + A + A2 @ (0.5 * _I3 + A / 6.0)


def sl3_log(G: np.ndarray) -> np.ndarray:
    """Inverse of :func:`sl3_exp` (principal logarithm; G is first scaled to det 1): (3,3) -> (8,).

    Computed by eigen-decomposition, so it needs a diagonalizable G whose eigenvalues are not on
    the negative real axis (true for the homographies of a visible plane near the identity).
    """
    G = normalize_det(G)
    w, V = np.linalg.eig(G)
    L = (V @ np.diag(np.log(w.astype(complex))) @ np.linalg.inv(V)).real
    B = SL3_GENERATORS.reshape(8, 9).T
    z, *_ = np.linalg.lstsq(B, L.reshape(9), rcond=None)
    return z


def normalize_det(G: np.ndarray) -> np.ndarray:
    """Scale a homography to det = 1 (keeps the sign of the mapping)."""
    d = float(np.linalg.det(G))
    if d == 0.0 or not math.isfinite(d):
        raise ValueError("singular homography")
    return G / (math.copysign(abs(d) ** (1.0 / 3.0), d))


def apply_homography(G: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """(3,3), (N,2) -> (N,2) mapped points (perspective division)."""
    pts = np.asarray(pts, dtype=float)
    q = pts @ G[:2, :2].T + G[:2, 2]
    w = pts @ G[2, :2] + G[2, 2]
    return q / w[:, None]


def translation(tx: float, ty: float) -> np.ndarray:
    """(3,3) homography of a pure translation."""
    return np.array([[1.0, 0.0, tx], [0.0, 1.0, ty], [0.0, 0.0, 1.0]])


def scaling(s: float) -> np.ndarray:
    """(3,3) homography of an isotropic scaling of the pixel coordinates."""
    return np.diag([s, s, 1.0])


def level_homography(G0: np.ndarray, level: int) -> np.ndarray:
    """Express ``G0`` (level-0 template coords -> level-0 image px) at pyramid level ``level``
    (template and image coordinates both divided by 2^level)."""
    if level == 0:
        return G0
    f = 2.0 ** level
    D = scaling(1.0 / f)
    Di = scaling(f)
    return D @ G0 @ Di


def template_corners(width: int, height: int) -> np.ndarray:
    """(4,2) corners of a width x height template in template pixel coordinates (pixel centres
    of the outermost pixels), order: top-left, top-right, bottom-right, bottom-left."""
    return np.array([[0.0, 0.0], [width - 1.0, 0.0], [width - 1.0, height - 1.0], [0.0, height - 1.0]])


def homography_from_corners(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """The exact homography mapping 4 points ``src`` (4,2) onto ``dst`` (4,2)."""
    return cv2.getPerspectiveTransform(np.asarray(src, np.float32), np.asarray(dst, np.float32)).astype(float)


def is_plausible_quad(corners: np.ndarray, min_area_px2: float = 16.0) -> bool:
    """True when the (4,2) warped template corners form a convex, non-degenerate quad in the
    template's orientation (no fold-over, no mirror)."""
    c = np.asarray(corners, dtype=float)
    if c.shape != (4, 2) or not np.all(np.isfinite(c)):
        return False
    p = c.tolist()
    area2 = 0.0
    for i in range(4):
        (x0, y0), (x1, y1), (x2, y2) = p[i], p[(i + 1) % 4], p[(i + 2) % 4]
        if (x1 - x0) * (y2 - y1) - (y1 - y0) * (x2 - x1) <= 0.0:
            return False
        area2 += x0 * y1 - x1 * y0
    return 0.5 * area2 > min_area_px2


def pyramid(image: np.ndarray, levels: int) -> list[np.ndarray]:
    """``levels + 1`` images, level 0 = ``image`` (float32), each next one ``cv2.pyrDown``."""
    out = [image if image.dtype == np.float32 else image.astype(np.float32)]
    for _ in range(levels):
        out.append(cv2.pyrDown(out[-1]))
    return out


def pyramid_levels_for(width: int, height: int, coarsest_px: float = 12.0, max_levels: int = 5) -> int:
    """Number of pyrDown steps so the coarsest template side stays >= ``coarsest_px``."""
    n = 0
    side = float(min(width, height))
    while n < max_levels and side / 2.0 >= coarsest_px:
        side /= 2.0
        n += 1
    return n


def central_gradients(img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Central differences on the interior: (H,W) -> gx, gy each (H-2, W-2), px^-1."""
    gx = (img[1:-1, 2:] - img[1:-1, :-2]) * 0.5
    gy = (img[2:, 1:-1] - img[:-2, 1:-1]) * 0.5
    return gx, gy


class MomentSystem:
    """Normal equations of the 8 SL(3) generators from separable image moments.

    Built for one template level: ``width`` x ``height`` pixels of which the interior
    (1-pixel ring dropped, where central gradients are defined) is used, template coordinates
    centred at ``centre`` (level px).  Moments are computed in coordinates scaled by
    ``radius`` (float32 stays accurate) and rescaled in float64.
    """

    DEG = 5  # monomial exponents 0..4 per axis

    def __init__(self, width: int, height: int, centre: tuple[float, float]):
        xs = np.arange(1, width - 1, dtype=float) - centre[0]
        ys = np.arange(1, height - 1, dtype=float) - centre[1]
        self.radius = max(1.0, 0.5 * max(width, height))
        r = self.radius
        self.Vx = np.stack([(xs / r) ** a for a in range(self.DEG)], axis=1).astype(np.float32)  # (w,5)
        self.VyT = np.stack([(ys / r) ** b for b in range(self.DEG)], axis=0).astype(np.float32)  # (5,h)
        rescale = np.array([[r ** (a + b) for a in range(self.DEG)] for b in range(self.DEG)]).reshape(-1)
        self.rescale = np.concatenate([np.tile(rescale, 3), np.tile(rescale, 2)])  # per moment column
        self._hess_map = _UNIT_MAPS[8][0] * self.rescale[None, :75]
        self._grad_map = _UNIT_MAPS[8][1] * self.rescale[None, 75:]
        self.n_pixels = (width - 2) * (height - 2)
        # the same maps restricted to the similarity sub-algebra: B^T (J^T J) B and B^T J^T e
        self._hess_map_sim = _UNIT_MAPS[4][0] * self.rescale[None, :75]
        self._grad_map_sim = _UNIT_MAPS[4][1] * self.rescale[None, 75:]

    def normal_map(self, dof: int) -> np.ndarray:
        """(dof*dof + dof, 125): all 5x25 moments -> [B^T J^T J B (flat), B^T J^T e] for the
        sub-algebra of ``dof`` parameters (4 similarity, 6 affine, 8 full SL(3))."""
        Hm, gm = _UNIT_MAPS[dof]
        out = np.zeros((dof * dof + dof, 125))
        out[:dof * dof, :75] = Hm
        out[dof * dof:, 75:] = gm
        return out * self.rescale[None, :]

    @classmethod
    def _build_hessian_map(cls) -> np.ndarray:
        """(64, 75): [M_xx, M_xy, M_yy] moments (each [b, a] flattened) -> J^T J (8x8 flat)."""
        D = cls.DEG
        L = np.zeros((64, 3 * D * D))

        def add(row, w, poly_a, poly_b, scale=1.0):
            for (a1, b1), c1 in poly_a.items():
                for (a2, b2), c2 in poly_b.items():
                    L[row, w * D * D + (b1 + b2) * D + (a1 + a2)] += scale * c1 * c2

        for i in range(8):
            for j in range(8):
                row = i * 8 + j
                add(row, 0, _FIELD_X[i], _FIELD_X[j])
                add(row, 1, _FIELD_X[i], _FIELD_Y[j])
                add(row, 1, _FIELD_Y[i], _FIELD_X[j])
                add(row, 2, _FIELD_Y[i], _FIELD_Y[j])
        return L

    @classmethod
    def _build_gradient_map(cls) -> np.ndarray:
        """(8, 50): [M_xe, M_ye] moments -> J^T e (8,)."""
        D = cls.DEG
        L = np.zeros((8, 2 * D * D))
        for i in range(8):
            for (a, b), c in _FIELD_X[i].items():
                L[i, b * D + a] += c
            for (a, b), c in _FIELD_Y[i].items():
                L[i, D * D + b * D + a] += c
        return L

    def moments(self, weights: np.ndarray) -> np.ndarray:
        """(k, h, w) float32 weight images -> (k, 25) float32 moments (scaled coordinates)."""
        m = np.matmul(np.matmul(self.VyT, weights), self.Vx)
        return m.reshape(weights.shape[0], -1)

    def hessian(self, m_xx_xy_yy: np.ndarray) -> np.ndarray:
        """(3, 25) moments -> (8, 8) J^T J."""
        return (self._hess_map @ m_xx_xy_yy.reshape(-1)).reshape(8, 8)

    def gradient(self, m_xe_ye: np.ndarray) -> np.ndarray:
        """(2, 25) moments -> (8,) J^T e."""
        return self._grad_map @ m_xe_ye.reshape(-1)

    def hessian_similarity(self, m_xx_xy_yy: np.ndarray) -> np.ndarray:
        """(3, 25) moments -> (4, 4) B^T J^T J B (similarity parameters)."""
        return (self._hess_map_sim @ m_xx_xy_yy.reshape(-1)).reshape(4, 4)

    def gradient_similarity(self, m_xe_ye: np.ndarray) -> np.ndarray:
        """(2, 25) moments -> (4,) B^T J^T e."""
        return self._grad_map_sim @ m_xe_ye.reshape(-1)

    def jacobian(self, gx: np.ndarray, gy: np.ndarray, centre: tuple[float, float]) -> np.ndarray:
        """The explicit (q, 8) Jacobian (for tests and for masked solves); gx, gy interior."""
        h, w = gx.shape
        X, Y = np.meshgrid(np.arange(1, w + 1) - centre[0], np.arange(1, h + 1) - centre[1])
        X = X.reshape(-1)
        Y = Y.reshape(-1)
        gxf = gx.reshape(-1).astype(float)
        gyf = gy.reshape(-1).astype(float)
        J = np.zeros((X.size, 8))
        for i in range(8):
            for (a, b), c in _FIELD_X[i].items():
                J[:, i] += c * gxf * X ** a * Y ** b
            for (a, b), c in _FIELD_Y[i].items():
                J[:, i] += c * gyf * X ** a * Y ** b
        return J


def _unit_maps() -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Constant moment -> normal-equation maps (unscaled coordinates) per sub-algebra."""
    H = MomentSystem._build_hessian_map()
    g = MomentSystem._build_gradient_map()
    out = {}
    for dof, B in ((4, SIMILARITY_BASIS), (6, np.eye(8)[:, :6]), (8, np.eye(8))):
        Hd = np.einsum("ia,ijk,jb->abk", B, H.reshape(8, 8, -1), B).reshape(dof * dof, -1)
        out[dof] = (Hd, B.T @ g)
    return out


_UNIT_MAPS = _unit_maps()  # computed once at import; read-only


def warp_patch(image: np.ndarray, M: np.ndarray, width: int, height: int,
               border: int = cv2.BORDER_REPLICATE) -> np.ndarray:
    """Sample ``image`` at ``M @ [col, row, 1]`` for every pixel of a width x height patch
    (bilinear): patch[r, c] = image(M (c, r)).  float32 (H, W)."""
    return cv2.warpPerspective(image, M, (width, height),
                               flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=border)


def warp_visible(image: np.ndarray, M: np.ndarray, dsize: tuple[int, int], need_mask: bool,
                 dst: np.ndarray | None = None, min_visible: float = 0.05):
    """The patch ESM and LK iterate on, with what of it lies inside the image.

    Returns ``(patch, mask, visible)``: ``patch`` = image sampled at ``M @ [c, r, 1]``
    (bilinear, border replicated; written into ``dst`` when given); ``visible`` the fraction of
    the patch inside the image (1 when ``need_mask`` is False); ``mask`` a uint8 (H, W) mask of
    those pixels, or None when all are visible.  ``patch`` is None when less than
    ``min_visible`` is inside (nothing to align).
    """
    patch = cv2.warpPerspective(image, M, dsize, dst=dst, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                borderMode=cv2.BORDER_REPLICATE)
    if not need_mask:
        return patch, None, 1.0
    ones = np.ones(image.shape, np.uint8)
    inside = cv2.warpPerspective(ones, M, dsize, flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                                 borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    visible = float(inside.mean())
    if visible < min_visible:
        return None, None, visible
    return patch, (inside if visible < 0.999 else None), visible
