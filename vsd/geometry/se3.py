"""Rigid-body geometry: poses, the theta-u rotation vector, SE(3) exponential, twist transforms.

Conventions (DESIGN.md): ``a_T_b`` is the (4,4) pose of frame b in frame a, so a point
``p_b`` in b is ``a_T_b @ [p_b, 1]`` in a.  Twists are ``[v, w]`` (m/s, rad/s), (6,).
``a_V_b`` is the (6,6) twist transform taking a twist expressed in b to frame a.
All functions are pure and allocate their results.
"""

from __future__ import annotations

import math

import numpy as np


def skew(w: np.ndarray) -> np.ndarray:
    """(3,) -> (3,3) cross-product matrix, ``skew(a) @ b == cross(a, b)``."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def hom(R: np.ndarray, t) -> np.ndarray:
    """(3,3) rotation and (3,) translation -> (4,4) pose."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=float).reshape(3)
    return T


def inv(T: np.ndarray) -> np.ndarray:
    """Inverse of a (4,4) rigid transform: ``inv(a_T_b) == b_T_a``."""
    R = T[:3, :3]
    Ti = np.eye(4)
    Ti[:3, :3] = R.T
    Ti[:3, 3] = -R.T @ T[:3, 3]
    return Ti


def rot_from_thetau(thetau: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation vector theta*u (rad, (3,)) -> (3,3) rotation."""
    thetau = np.asarray(thetau, dtype=float)
    theta = float(np.linalg.norm(thetau))
    if theta < 1e-12:
        return np.eye(3) + skew(thetau)
    K = skew(thetau / theta)
    return np.eye(3) + math.sin(theta) * K + (1.0 - math.cos(theta)) * (K @ K)


def thetau_from_rot(R: np.ndarray) -> np.ndarray:
    """(3,3) rotation -> theta*u (3,), theta in [0, pi], accurate near 0 and near pi.

    theta = atan2(|a|, (tr R - 1)/2) with ``a = vee(R - R^T)/2 = sin(theta) u``.  For
    theta <= 3pi/4 the axis is ``a / sin(theta)`` (the course's formula).  Beyond, sin(theta)
    carries little information, so the axis comes from the symmetric part, which is exact
    for every theta: ``(R + R^T)/2 = cos(theta) I + (1 - cos(theta)) u u^T``; the column with
    the largest diagonal term of ``u u^T`` gives u up to sign, and the sign is fixed by
    ``a`` (at exactly theta = pi both signs describe the same rotation).
    """
    R = np.asarray(R, dtype=float)
    cos_theta = max(-1.0, min(1.0, (R[0, 0] + R[1, 1] + R[2, 2] - 1.0) * 0.5))
    a = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) * 0.5  # = sin(theta) u
    sin_theta = math.sqrt(float(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]))
    theta = math.atan2(sin_theta, cos_theta)
    if theta < 1e-9:
        return a  # first order: theta u ~= a
    if theta <= 0.75 * math.pi:
        return a * (theta / sin_theta)
    one_minus_cos = 1.0 - cos_theta
    uuT = ((R + R.T) * 0.5 - cos_theta * np.eye(3)) / one_minus_cos
    i = int(np.argmax(np.diag(uuT)))
    u = uuT[:, i] / math.sqrt(max(uuT[i, i], 1e-300))
    u /= math.sqrt(float(u @ u))
    if float(u @ a) < 0.0:  # sin(theta) u = a fixes the sign while theta < pi
        u = -u
    return u * theta


def thetau_jacobian(thetau: np.ndarray) -> np.ndarray:
    """The (3,3) J_thetau of the course: d(theta u)/dt = J_thetau @ w (w in the current frame).

    ``J = I - theta/2 [u]x + (1 - sinc(theta)/sinc^2(theta/2)) [u]x^2`` (Malis et al. 1999).
    """
    thetau = np.asarray(thetau, dtype=float)
    theta = float(np.linalg.norm(thetau))
    if theta < 1e-12:
        return np.eye(3)
    u = thetau / theta
    U = skew(u)

    def sinc(x: float) -> float:
        return 1.0 if abs(x) < 1e-12 else math.sin(x) / x

    return np.eye(3) - (theta / 2.0) * U + (1.0 - sinc(theta) / sinc(theta / 2.0) ** 2) * (U @ U)


def thetau_jacobian_body(thetau: np.ndarray) -> np.ndarray:
    """(3,3) J such that d(theta u)/dt = J @ w_b for ``R = a_R_b`` and w_b the angular velocity
    of frame b expressed in b (the case of theta u of ``c*_R_c`` and the camera's own w_c).

    The course's :func:`thetau_jacobian` is derived from ``[w]x = dR/dt R^T`` (w in frame a);
    with ``w_a = R w_b`` one gets ``J_course(theta u) R = J_course(-theta u)``, i.e.
    ``I + theta/2 [u]x + (1 - sinc(theta)/sinc^2(theta/2)) [u]x^2``.  Both satisfy
    ``J @ (theta u) = theta u``, so the laws' rotation ``w = -lambda theta u`` is the same.
    Singular only at theta = 2 pi (theta u from :func:`thetau_from_rot` has theta <= pi).
    """
    return thetau_jacobian(-np.asarray(thetau, dtype=float))


def transform_twist(a_T_b: np.ndarray, v_b: np.ndarray) -> np.ndarray:
    """``twist_transform(a_T_b) @ v_b`` without building the (6,6): (4,4), (6,) -> (6,)."""
    R = a_T_b[:3, :3]
    w_a = np.matmul(R, v_b[3:])
    return np.concatenate([np.matmul(R, v_b[:3]) + np.cross(a_T_b[:3, 3], w_a), w_a])


def camera_twist_to_end_effector(e_T_c: np.ndarray, v_c: np.ndarray) -> np.ndarray:
    """The camera's twist v_c (camera frame, velocity of the camera centre) -> the same rigid
    motion as the end effector's twist in the end-effector frame (velocity of its origin),
    through the hand-eye pose ``e_T_c``: ``v_e = e_V_c v_c``.  (6,) -> (6,)."""
    return transform_twist(e_T_c, v_c)


def camera_twist_in_base(b_T_e: np.ndarray, e_T_c: np.ndarray, v_c: np.ndarray) -> np.ndarray:
    """The camera's twist v_c (camera frame) -> the end effector's twist in the robot base
    frame with the velocity taken at the end-effector origin (UR ``speedL`` convention):
    ``rotate_twist(b_R_e, e_V_c v_c)``.  (4,4), (4,4), (6,) -> (6,)."""
    return rotate_twist(b_T_e[:3, :3], transform_twist(e_T_c, v_c))


def rpy_to_rot(rpy_rad) -> np.ndarray:
    """Roll, pitch, yaw (rad) about fixed x, y, z -> R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = (float(v) for v in rpy_rad)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def exp_twist(v: np.ndarray, dt: float) -> np.ndarray:
    """SE(3) exponential: the (4,4) motion ``a_T_a'`` of a frame moving with constant twist
    ``v`` (6,), expressed in its own frame a, for ``dt`` seconds."""
    v = np.asarray(v, dtype=float)
    rho = v[:3] * dt
    phi = v[3:] * dt
    theta = float(np.linalg.norm(phi))
    R = rot_from_thetau(phi)
    if theta < 1e-9:
        V = np.eye(3) + 0.5 * skew(phi)
    else:
        K = skew(phi / theta)
        V = (np.eye(3) + ((1 - math.cos(theta)) / theta) * K
             + ((theta - math.sin(theta)) / theta) * (K @ K))
    return hom(R, V @ rho)


def log_pose(T: np.ndarray) -> np.ndarray:
    """(4,4) pose -> (6,) [translation, theta u].  (Not the SE(3) log: translation kept as is.)"""
    return np.concatenate([T[:3, 3], thetau_from_rot(T[:3, :3])])


def twist_transform(a_T_b: np.ndarray) -> np.ndarray:
    """(6,6) ``a_V_b``: a twist of frame b expressed in b -> the same motion expressed in a,
    with the velocity taken at a's origin: ``v_a = R v_b + [t]x R w_b``, ``w_a = R w_b``."""
    R = a_T_b[:3, :3]
    t = a_T_b[:3, 3]
    V = np.zeros((6, 6))
    V[:3, :3] = R
    V[:3, 3:] = skew(t) @ R
    V[3:, 3:] = R
    return V


def rotate_twist(a_R_b: np.ndarray, v_b: np.ndarray) -> np.ndarray:
    """Express a twist in another orientation without moving the reference point (speedL's
    convention for the TCP twist in the base frame): (3,3), (6,) -> (6,)."""
    return np.concatenate([a_R_b @ v_b[:3], a_R_b @ v_b[3:]])


def is_pose(T: np.ndarray, tol: float = 1e-6) -> bool:
    """True when T is a finite (4,4) rigid transform."""
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return False
    R = T[:3, :3]
    return (np.allclose(R.T @ R, np.eye(3), atol=tol) and abs(np.linalg.det(R) - 1) < tol
            and np.allclose(T[3], [0, 0, 0, 1]))


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """w_T_c of a camera at ``eye`` whose optical axis (z) points at ``target``; y down."""
    eye = np.asarray(eye, float)
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, np.array([0.0, 1.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return hom(np.column_stack([x, y, z]), eye)
