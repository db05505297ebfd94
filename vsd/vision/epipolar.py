"""Two-view geometry without a model: the essential matrix by the course's normalised eight-point
algorithm, its four motions, the one with the points in front of both cameras, and
triangulation.

Frames and conventions (OpenCV's, so results compare directly with ``cv2.findEssentialMat`` /
``cv2.recoverPose``): camera 1 and camera 2 see the same points; ``x1``, ``x2`` are (N, 2)
normalised image coordinates (``K^-1 [u v 1]^T``, no distortion) of the same N points.  The
motion ``c2_T_c1 = (R, t)`` maps camera-1 coordinates to camera-2 coordinates,
``X2 = R X1 + t``; the essential matrix is ``E = [t]x R`` and ``x2^T E x1 = 0`` for every pair.
(The course writes ``m1^T E m2 = 0`` with ``E = [t]x R`` for the motion the other way round:
the same matrix with the cameras' roles swapped.)  Two views fix t only up to scale: ``t`` is
returned with unit norm, depths in units of the baseline.

The course's eight-point algorithm: each pair gives one row of ``B e = 0`` (e the 9 entries of
E); the e minimising ``|B e|`` with ``|e| = 1`` is B's last right singular vector; E is then
projected onto the essential matrices (singular values ``sigma, sigma, 0``).  Hartley's
normalisation (centroid at the origin, mean distance sqrt 2) comes first, so B is well
conditioned.  The motion: ``E = U diag(1, 1, 0) V^T``, ``t = +-u3``, ``R = U Rz V^T`` or
``U Rz^T V^T`` (the course's Rz, a quarter turn about z), the one that puts the points in front
of both cameras (cheirality).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: The course's quarter turn about z.
RZ = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def skew(t: np.ndarray) -> np.ndarray:
    """(3,3) ``[t]x`` with ``[t]x a = t x a``."""
    return np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])


def essential_from_motion(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(3,3) ``E = [t]x R`` of ``c2_T_c1 = (R, t)``."""
    return skew(np.asarray(t, float)) @ np.asarray(R, float)


def _normalising_transform(x: np.ndarray) -> np.ndarray:
    """(3,3) similarity moving the points' centroid to the origin and their mean distance from
    it to sqrt 2 (Hartley)."""
    c = x.mean(axis=0)
    d = float(np.mean(np.linalg.norm(x - c, axis=1)))
    s = np.sqrt(2.0) / d if d > 0 else 1.0
    return np.array([[s, 0.0, -s * c[0]], [0.0, s, -s * c[1]], [0.0, 0.0, 1.0]])


def project_to_essential(M: np.ndarray) -> np.ndarray:
    """The essential matrix nearest to ``M`` in the Frobenius norm: its singular values set to
    ``(1, 1, 0)`` (unit scale: ``|E|_F = sqrt 2``)."""
    U, _, Vt = np.linalg.svd(M)
    return U @ np.diag([1.0, 1.0, 0.0]) @ Vt


def essential_8point(x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """(3,3) E with ``x2^T E x1 = 0`` from N >= 8 correspondences (N, 2) in normalised image
    coordinates, by the normalised eight-point algorithm (least squares for N > 8).  Scaled to
    singular values (1, 1, 0); its sign is arbitrary (E and -E are the same constraint).
    ValueError for fewer than 8 pairs or a degenerate configuration (rank of B below 8)."""
    x1 = np.asarray(x1, float)
    x2 = np.asarray(x2, float)
    if x1.shape != x2.shape or x1.ndim != 2 or x1.shape[1] != 2:
        raise ValueError(f"x1 and x2 must both be (N, 2), got {x1.shape} and {x2.shape}")
    if x1.shape[0] < 8:
        raise ValueError(f"the eight-point algorithm needs >= 8 correspondences, got {x1.shape[0]}")
    T1, T2 = _normalising_transform(x1), _normalising_transform(x2)
    h1 = np.column_stack([x1, np.ones(len(x1))]) @ T1.T
    h2 = np.column_stack([x2, np.ones(len(x2))]) @ T2.T
    # row j: kron(x2_j, x1_j), so B e = 0 is x2^T E x1 = 0 with e = E.ravel() (row-major)
    B = (h2[:, :, None] * h1[:, None, :]).reshape(len(h1), 9)
    _, s, Vt = np.linalg.svd(B)
    if s.size >= 8 and s[7] <= 1e-12 * s[0]:
        raise ValueError("degenerate correspondences: B has rank below 8 (too few distinct points, or all "
                         "on a critical surface)")
    E_normalised = Vt[-1].reshape(3, 3)
    # back to the original coordinates, then onto the essential matrices (which the
    # normalising transforms do not preserve)
    return project_to_essential(T2.T @ E_normalised @ T1)


def motions_from_essential(E: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """The four motions ``(R, t)`` (t of unit norm) with ``[t]x R ~ E``: R = U Rz V^T or
    U Rz^T V^T, t = +-u3 (U, V with determinant +1)."""
    U, _, Vt = np.linalg.svd(np.asarray(E, float))
    if np.linalg.det(U) < 0:
        U = -U
    if np.linalg.det(Vt) < 0:
        Vt = -Vt
    t = U[:, 2]
    out = []
    for R in (U @ RZ @ Vt, U @ RZ.T @ Vt):
        for sign in (1.0, -1.0):
            out.append((R, sign * t))
    return out


def triangulate(x1: np.ndarray, x2: np.ndarray, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Depths ``(Z1, Z2)`` (N,) of each point in camera 1 and camera 2, in the units of t, by
    least squares on ``Z2 x2 = Z1 R x1 + t`` (the midpoint of the two rays' closest points in
    the sense of that equation).  x1, x2 (N, 2) normalised."""
    x1 = np.asarray(x1, float)
    x2 = np.asarray(x2, float)
    h1 = np.column_stack([x1, np.ones(len(x1))])
    h2 = np.column_stack([x2, np.ones(len(x2))])
    a = h1 @ np.asarray(R, float).T  # R x1, (N, 3)
    b = -h2
    # per point: [a b] [Z1 Z2]^T = -t, normal equations of a 3x2 system
    aa = np.einsum("ij,ij->i", a, a)
    bb = np.einsum("ij,ij->i", b, b)
    ab = np.einsum("ij,ij->i", a, b)
    at = a @ t
    bt = b @ t
    det = aa * bb - ab * ab
    with np.errstate(divide="ignore", invalid="ignore"):
        Z1 = (-bb * at + ab * bt) / det
        Z2 = (ab * at - aa * bt) / det
    return Z1, Z2


@dataclass(frozen=True)
class TwoViewMotion:
    """``c2_T_c1 = (R, t)`` with |t| = 1, and the points' depths in both cameras in units of
    the baseline; ``in_front`` how many of the N points have both depths positive."""

    R: np.ndarray
    t: np.ndarray
    Z1: np.ndarray
    Z2: np.ndarray
    in_front: int


def motion_from_essential(E: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> TwoViewMotion:
    """Of E's four motions, the one that puts the most points in front of both cameras."""
    best = None
    for R, t in motions_from_essential(E):
        Z1, Z2 = triangulate(x1, x2, R, t)
        n = int(np.count_nonzero((Z1 > 0) & (Z2 > 0)))
        if best is None or n > best.in_front:
            best = TwoViewMotion(R=R, t=t, Z1=Z1, Z2=Z2, in_front=n)
    return best
