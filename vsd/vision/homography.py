"""Homography geometry for the PBVS, 2-1/2-D and hybrid laws: decomposition, disambiguation,
theta-u, rho_Z = Z/Z*, translation and depth.

Convention (the course's): ``G`` (3,3) maps desired-image pixels ``m*`` to current-image pixels
``m``: ``s m = G m*``.  With intrinsics K, the Euclidean homography is
``H = K^-1 G K = R + t n*^T / d*`` where ``R = c_R_c*`` and ``t = c_t_c*`` move points from the
desired camera frame c* to the current frame c (``X = R X* + t``), ``n*`` is the target plane's
unit normal in c* and ``d* > 0`` its distance (``n*^T X* = d*`` for points X* on the plane, so
n* points from the camera towards the plane; a fronto-parallel target has ``n* = (0, 0, 1)``).

A homography alone has up to four (R, t/d*, n*) solutions.  Disambiguation, as in the course:
1. visible points: every target point must lie in front of both cameras, ``n*^T m*_i > 0`` and
   ``(R n*)^T m_i > 0`` (normalised coordinates), which leaves two solutions;
2. reference normal: keep the one whose n* is closest to a known normal (e.g. the goal's
   ``cd_T_o`` gives it exactly; (0, 0, 1) for a target seen roughly face-on).

Everything the laws need then follows without a 3-D model: ``theta u`` of ``c*_R_c = R^T``,
``rho_Z = Z/Z* = (H m*)_3`` for a point (equivalently ``det(H) n*^T m* / n^T m`` with
``n = R n*``), ``c*_t_c / d* = -R^T t / d*``, and, given Z* (or d*), metric translation and
depths ``Z = rho_Z Z*``.  :func:`inputs_from_poses` computes the same quantities from poses.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vsd.geometry.se3 import hom, inv, thetau_from_rot


@dataclass
class HomographyMotion:
    """One decomposition of a Euclidean homography ``H = R + t n*^T / d*``.

    ``R`` (3,3) = c_R_c*; ``t_over_d`` (3,) = c_t_c* / d*; ``n_star`` (3,) unit normal in c*.
    """

    R: np.ndarray
    t_over_d: np.ndarray
    n_star: np.ndarray

    @property
    def thetau(self) -> np.ndarray:
        """theta*u (3,) of c*_R_c (the rotation the 2-1/2-D and PBVS laws regulate)."""
        return thetau_from_rot(self.R.T)

    @property
    def cd_t_c_over_d(self) -> np.ndarray:
        """Position of the current camera in the desired frame, divided by d* (3,)."""
        return -self.R.T @ self.t_over_d


@dataclass
class ServoInputs:
    """What the PBVS / 2-1/2-D / hybrid laws take for one reference point.

    ``thetau`` (3,) of c*_R_c; ``rho_Z`` = Z/Z* of the reference point; ``log_rho_Z``;
    ``xy`` / ``xy_star`` (2,) its normalised coordinates now and at the goal;
    ``cd_t_c`` (3,) current camera position in c* (metric when Z* or d* was known, else / d*);
    ``t_scaled`` says which; ``Z`` the reference point's current depth when Z* was given.
    """

    thetau: np.ndarray
    rho_Z: float
    log_rho_Z: float
    xy: np.ndarray
    xy_star: np.ndarray
    cd_t_c: np.ndarray
    t_scaled: bool
    Z: float | None
    motion: HomographyMotion | None = None


def normalized(K: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(N,2) pixels -> (N,3) homogeneous normalised coordinates ``K^-1 [u, v, 1]``."""
    uv = np.atleast_2d(np.asarray(uv, float))
    return np.column_stack([uv, np.ones(len(uv))]) @ np.linalg.inv(K).T


def euclidean_homography(G: np.ndarray, K: np.ndarray, m_star_px: np.ndarray | None = None) -> np.ndarray:
    """``H = K^-1 G K`` scaled so its middle singular value is 1 (the scale of R + t n^T/d) and
    signed so visible points map with positive depth ratio ((H m*)_3 > 0 at ``m_star_px``, or at
    the principal point)."""
    H = np.linalg.inv(K) @ np.asarray(G, float) @ K
    H = H / np.linalg.svd(H, compute_uv=False)[1]
    m = normalized(K, m_star_px if m_star_px is not None else K[:2, 2][None, :])
    if np.median((m @ H.T)[:, 2]) < 0:
        H = -H
    return H


def decompose(G: np.ndarray, K: np.ndarray) -> list[HomographyMotion]:
    """All (up to 4) decompositions of the image homography G (``cv2.decomposeHomographyMat``)."""
    n, Rs, ts, ns = cv2.decomposeHomographyMat(np.asarray(G, float), np.asarray(K, float))
    H = euclidean_homography(G, K)
    out = []
    for R, t, nn in zip(Rs, ts, ns):
        t = t.reshape(3)
        nn = nn.reshape(3)
        # OpenCV's t is relative to its own scale of H; bring it to the sigma_2 = 1 scale
        # (R + t n^T must equal H up to sign) and use the sign that reproduces H.
        for sgn in (1.0, -1.0):
            if np.allclose(R + np.outer(sgn * t, nn), H, atol=1e-6 * max(1.0, np.abs(H).max())):
                t = sgn * t
                break
        norm = float(np.linalg.norm(nn))
        # a pure rotation (t = 0) leaves the normal undetermined: OpenCV may return a zero one
        out.append(HomographyMotion(np.asarray(R, float), t, nn / norm if norm > 0 else np.full(3, np.nan)))
    return out


def select(solutions: list[HomographyMotion], K: np.ndarray, m_star_px: np.ndarray | None = None,
           m_px: np.ndarray | None = None, n_ref: np.ndarray | None = None) -> HomographyMotion:
    """The course's disambiguation: drop solutions that put any point behind either camera
    (``m_star_px``/``m_px`` (N,2) matched points, desired / current images), then take the normal
    closest to ``n_ref`` (3,) (default (0, 0, 1): target roughly facing the desired camera).

    The default is a guess: two solutions pass the visibility test in about 80 % of poses and,
    with the goal view tilted by up to 15-25 deg, (0, 0, 1) is nearer the wrong normal in about
    2 % of random poses (measured; no face-on prior did better).  A homography alone cannot tell
    them apart: pass the goal's normal (``cd_T_o[:3, 2]``) whenever it is known."""
    if not solutions:
        raise ValueError("no homography decomposition")
    cands = list(solutions)
    if m_star_px is not None:
        ms = normalized(K, m_star_px)
        keep = [s for s in cands if np.all(ms @ s.n_star > 0)]
        if m_px is not None:
            mc = normalized(K, m_px)
            keep = [s for s in keep if np.all(mc @ (s.R @ s.n_star) > 0)]
        cands = keep or cands
    ref = np.array([0.0, 0.0, 1.0]) if n_ref is None else np.asarray(n_ref, float) / np.linalg.norm(n_ref)
    return max(cands, key=lambda s: float(s.n_star @ ref))


def rho_z(H: np.ndarray, m_star: np.ndarray) -> np.ndarray:
    """Depth ratio Z/Z* (N,) of points with desired normalised coordinates ``m_star`` (N,3), from
    the Euclidean homography (sigma_2 = 1 scale, see :func:`euclidean_homography`)."""
    return (np.atleast_2d(m_star) @ H.T)[:, 2]


def rho_z_course(H: np.ndarray, motion: HomographyMotion, m_star: np.ndarray, m: np.ndarray) -> np.ndarray:
    """The course's formula ``rho_Z = det(H) n*^T m* / (n^T m)``, ``n = R n*`` (same value as
    :func:`rho_z`; kept to show the equivalence)."""
    n = motion.R @ motion.n_star
    return np.linalg.det(H) * (np.atleast_2d(m_star) @ motion.n_star) / (np.atleast_2d(m) @ n)


def inputs_from_homography(G: np.ndarray, K: np.ndarray, ref_star_px, ref_px, points_star_px=None,
                           points_px=None, n_ref=None, Z_star: float | None = None,
                           d_star: float | None = None) -> ServoInputs:
    """Servo inputs from the image homography ``G`` (desired -> current pixels).

    ``ref_star_px`` / ``ref_px`` (2,): the reference point at the goal and now.
    ``points_star_px`` / ``points_px`` (N,2): points used for the visibility test.
    ``n_ref``: reference normal for the disambiguation.  ``Z_star`` (the reference point's
    desired depth) or ``d_star`` (the plane's desired distance) make the translation metric.
    """
    ms_ref = normalized(K, np.asarray(ref_star_px, float).reshape(1, 2))[0]
    m_ref = normalized(K, np.asarray(ref_px, float).reshape(1, 2))[0]
    motion = select(decompose(G, K), K, points_star_px, points_px, n_ref)
    H = euclidean_homography(G, K, np.asarray(ref_star_px, float).reshape(1, 2))
    rho = float(rho_z(H, ms_ref)[0])
    if d_star is None and Z_star is not None:
        d_star = float(Z_star * (motion.n_star @ ms_ref))  # n*^T X* = d* at the reference point
    t = motion.cd_t_c_over_d * (d_star if d_star is not None else 1.0)
    return ServoInputs(thetau=motion.thetau, rho_Z=rho, log_rho_Z=float(np.log(rho)),
                       xy=m_ref[:2] / m_ref[2], xy_star=ms_ref[:2] / ms_ref[2], cd_t_c=t,
                       t_scaled=d_star is not None, Z=rho * Z_star if Z_star is not None else None,
                       motion=motion)


def inputs_from_poses(c_T_o: np.ndarray, cd_T_o: np.ndarray, ref_point_o) -> ServoInputs:
    """The same quantities from the current and desired target poses (PnP route)."""
    p = np.append(np.asarray(ref_point_o, float).reshape(3), 1.0)
    X = (c_T_o @ p)[:3]
    Xs = (cd_T_o @ p)[:3]
    cd_T_c = cd_T_o @ inv(c_T_o)
    R = cd_T_c[:3, :3].T  # c_R_c*
    return ServoInputs(thetau=thetau_from_rot(cd_T_c[:3, :3]), rho_Z=float(X[2] / Xs[2]),
                       log_rho_Z=float(np.log(X[2] / Xs[2])), xy=X[:2] / X[2], xy_star=Xs[:2] / Xs[2],
                       cd_t_c=cd_T_c[:3, 3], t_scaled=True, Z=float(X[2]),
                       motion=HomographyMotion(R, -R @ cd_T_c[:3, 3], np.zeros(3)))


def homography_from_poses(c_T_o: np.ndarray, cd_T_o: np.ndarray, K: np.ndarray) -> np.ndarray:
    """The image homography G (desired -> current pixels) induced by the target plane z_o = 0."""
    c_T_cd = c_T_o @ inv(cd_T_o)
    n_o = np.array([0.0, 0.0, 1.0])
    n_star = cd_T_o[:3, :3] @ n_o
    d_star = float(n_star @ cd_T_o[:3, 3])
    if d_star < 0:
        n_star, d_star = -n_star, -d_star
    H = c_T_cd[:3, :3] + np.outer(c_T_cd[:3, 3], n_star) / d_star
    G = K @ H @ np.linalg.inv(K)
    return G / G[2, 2]


def pose_from_plane_homography(H_plane: np.ndarray, K: np.ndarray, corners_o: np.ndarray | None = None) -> np.ndarray:
    """``c_T_o`` (4,4) from the plane -> image homography of a target in o's z = 0 plane (metres
    -> pixels), as the trackers report it.

    IPPE (``cv2.solvePnP(SOLVEPNP_IPPE)``) on ``corners_o`` (N,2) (m, the target's extent in its
    plane, e.g. the template's corners) mapped through H: the pose with the least reprojection
    error there.  The closed form ``K^-1 H = lambda [r1 r2 t]`` orthonormalised is about 3x less
    accurate on a noisy H (it weighs r1, r2 and t alike, whatever the target's size).  Without
    ``corners_o`` a square of side 0.2 x the closed form's distance, centred on o, stands in.
    """
    H = np.asarray(H_plane, float)
    closed = _pose_closed_form(H, K)
    if corners_o is None:
        half = 0.1 * float(np.linalg.norm(closed[:3, 3]))
        corners_o = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
    pts = np.ascontiguousarray(np.asarray(corners_o, float).reshape(-1, 2))
    img = cv2.perspectiveTransform(pts[None], H)[0]
    obj = np.column_stack([pts, np.zeros(len(pts))])
    try:
        ok, rvec, tvec = cv2.solvePnP(obj, img, np.asarray(K, float), None, flags=cv2.SOLVEPNP_IPPE)
    except cv2.error:
        ok = False
    if not ok or not np.all(np.isfinite(tvec)) or tvec[2, 0] <= 0:
        return closed
    return hom(cv2.Rodrigues(rvec)[0], tvec.reshape(3))


def _pose_closed_form(H_plane: np.ndarray, K: np.ndarray) -> np.ndarray:
    """``K^-1 H = lambda [r1 r2 t]``, the rotation orthonormalised (t_z > 0)."""
    A = np.linalg.inv(K) @ np.asarray(H_plane, float)
    lam = 2.0 / (np.linalg.norm(A[:, 0]) + np.linalg.norm(A[:, 1]))
    if A[2, 2] * lam < 0:  # the target is in front of the camera: t_z > 0
        lam = -lam
    r1, r2, t = A[:, 0] * lam, A[:, 1] * lam, A[:, 2] * lam
    R = np.column_stack([r1, r2, np.cross(r1, r2)])
    U, _, Vt = np.linalg.svd(R)
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return hom(R, t)


def depths_from_homography(G: np.ndarray, K: np.ndarray, points_star_px: np.ndarray,
                           Z_star: np.ndarray) -> np.ndarray:
    """Current depths Z (N,) for IBVS from the homography and the points' desired depths Z*."""
    H = euclidean_homography(G, K, points_star_px)
    return rho_z(H, normalized(K, points_star_px)) * np.asarray(Z_star, float)
