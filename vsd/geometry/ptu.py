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


def _chain(q: np.ndarray, geom: PanTiltGeometry):
    """Plain floats of the chain (no numpy call per element: this runs every control cycle):
    (cos, sin of pan), R = Rz(q0) Ry(q1) as 9 floats row-major, p_e (3 floats), and the tilt
    axis point R_pan tilt_offset (3 floats)."""
    c0, s0 = math.cos(float(q[0])), math.sin(float(q[0]))
    c1, s1 = math.cos(float(q[1])), math.sin(float(q[1]))
    # Rz(q0) Ry(q1) = [[c0 c1, -s0, c0 s1], [s0 c1, c0, s0 s1], [-s1, 0, c1]]
    R = (c0 * c1, -s0, c0 * s1, s0 * c1, c0, s0 * s1, -s1, 0.0, c1)
    tx, ty, tz = geom.tilt_offset_m.tolist()
    ex, ey, ez = geom.e_offset_m.tolist()
    pt = (c0 * tx - s0 * ty, s0 * tx + c0 * ty, tz)  # R_pan tilt_offset
    p = (pt[0] + R[0] * ex + R[1] * ey + R[2] * ez,
         pt[1] + R[3] * ex + R[4] * ey + R[5] * ez,
         pt[2] + R[6] * ex + R[7] * ey + R[8] * ez)
    return c0, s0, R, p, pt


def forward(q: np.ndarray, geom: PanTiltGeometry = PanTiltGeometry()) -> np.ndarray:
    """(2,) joint angles [pan, tilt] (rad) -> (4,4) ``b_T_e``, the tilt link in the base."""
    _c0, _s0, R, p, _pt = _chain(q, geom)
    return np.array([[R[0], R[1], R[2], p[0]], [R[3], R[4], R[5], p[1]], [R[6], R[7], R[8], p[2]],
                     [0.0, 0.0, 0.0, 1.0]])


def jacobian(q: np.ndarray, geom: PanTiltGeometry = PanTiltGeometry()) -> np.ndarray:
    """(6,2) ``e_J_q``: joint velocities (rad/s) -> twist of e in e, ``[v (m/s), w (rad/s)]``.

    In the base: column i is ``[a_i x (p_e - p_i), a_i]`` with the pan axis a_0 = z through
    the origin and the tilt axis a_1 = R_pan y through R_pan tilt_offset; then rotated into e
    (``e_R_b``).  Plain floats: ~20x cheaper than the array version on the control thread."""
    c0, s0, R, p, pt = _chain(q, geom)
    # pan: a = (0, 0, 1), r = p_e:  a x r = (-r_y, r_x, 0)
    v0 = (-p[1], p[0], 0.0)
    w0 = (0.0, 0.0, 1.0)
    # tilt: a = (-s0, c0, 0), r = p_e - R_pan tilt_offset
    rx, ry, rz = p[0] - pt[0], p[1] - pt[1], p[2] - pt[2]
    ax, ay = -s0, c0
    v1 = (ay * rz, -ax * rz, ax * ry - ay * rx)
    w1 = (ax, ay, 0.0)

    def to_e(v):  # e_R_b v = R^T v
        return (R[0] * v[0] + R[3] * v[1] + R[6] * v[2],
                R[1] * v[0] + R[4] * v[1] + R[7] * v[2],
                R[2] * v[0] + R[5] * v[1] + R[8] * v[2])

    a, b, c, d = to_e(v0), to_e(v1), to_e(w0), to_e(w1)
    return np.array([[a[0], b[0]], [a[1], b[1]], [a[2], b[2]], [c[0], d[0]], [c[1], d[1]], [c[2], d[2]]])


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
