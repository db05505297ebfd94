"""Pan-tilt unit kinematics: forward kinematics ``b_T_e(q)`` and the Jacobian ``e_J_q``.

Frames (SI units, DESIGN.md conventions):
  * b, the base: z up along the pan axis, x the pointing direction at q = 0.
  * the pan joint turns about b's z axis through b's origin by ``q[0]`` (rad, right hand).
  * the tilt joint turns about the pan link's y axis, through the point ``tilt_offset_m``
    (pan-link frame, m), by ``q[1]`` (rad, right hand about +y: positive tilt pitches the x
    axis *down*, toward -z).
  * e, the tilt link (end effector): the tilt frame translated by ``e_offset_m`` (tilt frame, m);
    x is the pointing direction, y left, z up at q = 0.  A camera looking along e's x axis has
    ``e_R_c = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]`` (see :data:`E_R_C_FORWARD`).

So ``b_T_e(q) = Rz(q0) . Trans(tilt_offset) . Ry(q1) . Trans(e_offset)``.
All functions are pure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

#: rotation of a camera (z forward, x right, y down) looking along e's x axis, in e
E_R_C_FORWARD = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class PanTiltGeometry:
    """Offsets of the pan-tilt chain (m): ``tilt_offset_m`` of the tilt axis in the pan link,
    ``e_offset_m`` of the end-effector frame in the tilt link."""

    tilt_offset_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    e_offset_m: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self):
        object.__setattr__(self, "tilt_offset_m", np.asarray(self.tilt_offset_m, float).reshape(3))
        object.__setattr__(self, "e_offset_m", np.asarray(self.e_offset_m, float).reshape(3))


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def forward(q: np.ndarray, geom: PanTiltGeometry = PanTiltGeometry()) -> np.ndarray:
    """(2,) joint angles [pan, tilt] (rad) -> (4,4) ``b_T_e``, the tilt link in the base."""
    R_pan = rot_z(float(q[0]))
    R = R_pan @ rot_y(float(q[1]))
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = R_pan @ geom.tilt_offset_m + R @ geom.e_offset_m
    return T


def jacobian(q: np.ndarray, geom: PanTiltGeometry = PanTiltGeometry()) -> np.ndarray:
    """(6,2) ``e_J_q``: joint velocities (rad/s) -> twist of e in e, ``[v (m/s), w (rad/s)]``."""
    R_pan = rot_z(float(q[0]))
    b_T_e = forward(q, geom)
    p_e = b_T_e[:3, 3]
    axes = (np.array([0.0, 0.0, 1.0]), R_pan @ np.array([0.0, 1.0, 0.0]))
    points = (np.zeros(3), R_pan @ geom.tilt_offset_m)
    b_J = np.zeros((6, 2))
    for i, (a, p) in enumerate(zip(axes, points)):
        b_J[:3, i] = np.cross(a, p_e - p)
        b_J[3:, i] = a
    e_R_b = b_T_e[:3, :3].T
    e_J = np.empty((6, 2))
    e_J[:3] = e_R_b @ b_J[:3]
    e_J[3:] = e_R_b @ b_J[3:]
    return e_J


def base_twist(q: np.ndarray, dq: np.ndarray, geom: PanTiltGeometry = PanTiltGeometry()) -> np.ndarray:
    """(6,) twist of e expressed in the base frame (velocity of e's origin, angular velocity)."""
    v_e = jacobian(q, geom) @ np.asarray(dq, float)
    R = forward(q, geom)[:3, :3]
    return np.concatenate([R @ v_e[:3], R @ v_e[3:]])


def pointing_angles(b_p: np.ndarray, geom: PanTiltGeometry = PanTiltGeometry()) -> np.ndarray:
    """(2,) [pan, tilt] (rad) that point e's x axis at the point ``b_p`` (3,) of the base frame.

    Exact for ``e_offset_m`` with zero y and z (the usual case: the camera sits on the pointing
    axis); otherwise an approximation good far from the unit.
    """
    b_p = np.asarray(b_p, float)
    pan = math.atan2(b_p[1], b_p[0])
    p_pan = rot_z(pan).T @ b_p - geom.tilt_offset_m  # in the pan link, from the tilt axis
    tilt = math.atan2(-p_pan[2], p_pan[0])
    return np.array([pan, tilt])
