"""UR arm kinematics: standard DH forward kinematics, the geometric Jacobian, numerical IK.

Parameters are UR's published DH tables (m, rad).  Frames: base at the robot's base flange,
z up; the flange frame at the tool flange (z out of the flange).  The TCP is the flange frame
moved by a TCP offset ``flange_T_tcp``.  Poses are (4,4) ``b_T_x`` matrices; the Jacobian is
(6,6), rows ``[v_tcp; w]`` in the base frame (the linear velocity of the TCP point), columns
the joints, which is exactly the twist speedL takes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vsd.geometry.se3 import thetau_from_rot

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class URModel:
    name: str
    a: tuple[float, ...]
    d: tuple[float, ...]
    alpha: tuple[float, ...]
    joint_speed_max: tuple[float, ...]  # rad/s
    reach_m: float
    q_limits: tuple[tuple[float, float], ...] = ((-TWO_PI, TWO_PI),) * 6


_HALF_PI = math.pi / 2.0
_ALPHA = (_HALF_PI, 0.0, 0.0, _HALF_PI, -_HALF_PI, 0.0)
_D180 = math.radians(180.0)
_D120 = math.radians(120.0)

MODELS: dict[str, URModel] = {
    "ur5e": URModel("ur5e", (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0),
                    (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996), _ALPHA, (_D180,) * 6, 0.85),
    "ur10e": URModel("ur10e", (0.0, -0.6127, -0.57155, 0.0, 0.0, 0.0),
                     (0.1807, 0.0, 0.0, 0.17415, 0.11985, 0.11655), _ALPHA,
                     (_D120, _D120, _D180, _D180, _D180, _D180), 1.30),
    "ur5": URModel("ur5", (0.0, -0.425, -0.39225, 0.0, 0.0, 0.0),
                   (0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823), _ALPHA, (_D180,) * 6, 0.85),
    "ur10": URModel("ur10", (0.0, -0.612, -0.5723, 0.0, 0.0, 0.0),
                    (0.1273, 0.0, 0.0, 0.163941, 0.1157, 0.0922), _ALPHA,
                    (_D120, _D120, _D180, _D180, _D180, _D180), 1.30),
}

#: a tool-down "home" configuration used as the first IK seed (rad)
HOME_Q = np.array([0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0])


def _dh(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    return np.array([[ct, -st * ca, st * sa, a * ct],
                     [st, ct * ca, -ct * sa, a * st],
                     [0.0, sa, ca, d],
                     [0.0, 0.0, 0.0, 1.0]])


def joint_frames(model: URModel, q: np.ndarray) -> list[np.ndarray]:
    """The 7 frames b_T_0 (= I) ... b_T_6 (flange) for joint vector q (6,)."""
    T = np.eye(4)
    frames = [T]
    for i in range(6):
        T = T @ _dh(float(q[i]), model.d[i], model.a[i], model.alpha[i])
        frames.append(T)
    return frames


def forward(model: URModel, q: np.ndarray, flange_T_tcp: np.ndarray | None = None) -> np.ndarray:
    """(4,4) b_T_tcp (or b_T_flange when no offset) for q (6,)."""
    T = joint_frames(model, q)[-1]
    return T if flange_T_tcp is None else T @ flange_T_tcp


def jacobian(model: URModel, q: np.ndarray, flange_T_tcp: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(J (6,6), b_T_tcp (4,4)): base-frame geometric Jacobian of the TCP point."""
    frames = joint_frames(model, q)
    T = frames[-1] if flange_T_tcp is None else frames[-1] @ flange_T_tcp
    F = np.array(frames[:6])  # (6,4,4): the frames of joints 1..6 axes
    z = F[:, :3, 2]
    r = T[:3, 3] - F[:, :3, 3]
    J = np.empty((6, 6))
    # z x r, written out (np.cross costs ~20 us per call; this runs every control cycle)
    J[0] = z[:, 1] * r[:, 2] - z[:, 2] * r[:, 1]
    J[1] = z[:, 2] * r[:, 0] - z[:, 0] * r[:, 2]
    J[2] = z[:, 0] * r[:, 1] - z[:, 1] * r[:, 0]
    J[3:] = z.T
    return J, T


def pose_error(b_T_now: np.ndarray, b_T_goal: np.ndarray) -> np.ndarray:
    """(6,) [p_goal - p_now, theta-u of R_goal R_now^T] in the base frame."""
    e = np.empty(6)
    e[:3] = b_T_goal[:3, 3] - b_T_now[:3, 3]
    e[3:] = thetau_from_rot(b_T_goal[:3, :3] @ b_T_now[:3, :3].T)
    return e


def inverse(model: URModel, b_T_goal: np.ndarray, seeds: list[np.ndarray] | None = None,
            flange_T_tcp: np.ndarray | None = None, tol: float = 1e-9,
            max_iter: int = 200) -> tuple[np.ndarray, float]:
    """Numerical IK (damped least squares from several seeds).

    Returns (q (6,), residual) with residual = |pose error| (m + rad).  Among the seeds that
    converge, the solution farthest from a singularity (largest smallest singular value of J)
    wins, so an emulated arm starts in a well-conditioned posture.  The caller decides
    whether the residual is good enough.
    """
    if seeds is None:
        seeds = [HOME_Q]
        for base in np.linspace(-math.pi, math.pi, 9):
            for wrist in (-math.pi / 2, math.pi / 2):
                seeds.append(np.array([base, -math.pi / 2, math.pi / 2, -math.pi / 2, wrist, 0.0]))
    best: tuple[float, float, np.ndarray] | None = None  # (residual class, -sigma_min, q)
    for seed in seeds:
        q = np.array(seed, dtype=float)
        for _ in range(max_iter):
            J, T = jacobian(model, q, flange_T_tcp)
            e = pose_error(T, b_T_goal)
            r = float(np.linalg.norm(e))
            if r < tol:
                break
            lam = 1e-4 + 1e-2 * min(r, 1.0)
            dq = J.T @ np.linalg.solve(J @ J.T + lam * np.eye(6), e)
            n = float(np.linalg.norm(dq))
            if n > 0.5:
                dq *= 0.5 / n
            q = q + dq
        q = (q + math.pi) % TWO_PI - math.pi  # wrap into [-pi, pi): well inside +-2 pi limits
        J, T = jacobian(model, q, flange_T_tcp)
        r = float(np.linalg.norm(pose_error(T, b_T_goal)))
        key = (0.0 if r < 1e-6 else r, -manipulability(J), q)
        if best is None or key[:2] < best[:2]:
            best = key
    assert best is not None
    q = best[2]
    return q, float(np.linalg.norm(pose_error(forward(model, q, flange_T_tcp), b_T_goal)))


def manipulability(J: np.ndarray) -> float:
    """Smallest singular value of J (0 at a singularity)."""
    return float(np.linalg.svd(J, compute_uv=False)[-1])
