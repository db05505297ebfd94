"""Interaction matrices (image Jacobians) of the course.

A point feature with normalized coordinates (x, y) at depth Z (m) in the camera frame moves
as ``s_dot = L(x, y, Z) v_c`` with v_c = [v, w] the camera twist in the camera frame
(m/s, rad/s).  Also the blocks the hybrid laws use: the 2-1/2-D Jacobian of (x, y, log Z)
and the image area / segment angle of the partitioned law.  (theta-u's Jacobian lives in
:mod:`vsd.geometry.se3`.)
"""

from __future__ import annotations

import math

import numpy as np


def point_interaction_matrix(xy: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """(N,2) normalized points and (N,) depths (m) -> the stacked (2N,6) interaction matrix.

    Row pair i:  [-1/Z, 0, x/Z, x y, -(1 + x^2), y]
                 [0, -1/Z, y/Z, 1 + y^2, -x y, -x]

    Up to 8 points the rows are built from Python floats (one array allocation: about half
    the cost of a dozen strided numpy assignments on 4 points); beyond, vectorized.
    """
    n = xy.shape[0]
    if n <= 8:
        rows = []
        for (x, y), z in zip(xy.tolist(), Z.tolist()):
            iz = 1.0 / z
            xy_ = x * y
            rows.append((-iz, 0.0, x * iz, xy_, -1.0 - x * x, y))
            rows.append((0.0, -iz, y * iz, 1.0 + y * y, -xy_, -x))
        return np.array(rows, dtype=float).reshape(2 * n, 6)
    x = xy[:, 0]
    y = xy[:, 1]
    iz = 1.0 / Z
    xy_ = x * y
    L = np.zeros((2 * n, 6))
    L[0::2, 0] = -iz
    L[0::2, 2] = x * iz
    L[0::2, 3] = xy_
    L[0::2, 4] = -1.0 - x * x
    L[0::2, 5] = y
    L[1::2, 1] = -iz
    L[1::2, 2] = y * iz
    L[1::2, 3] = 1.0 + y * y
    L[1::2, 4] = -xy_
    L[1::2, 5] = -x
    return L


def xy_logz_jacobian(x: float, y: float, Z: float) -> np.ndarray:
    """(3,6) Jacobian of s = (x, y, log Z) of one point w.r.t. the camera twist [v, w]:
    ``[J_v | J_w]`` with ``J_v = 1/Z [[-1,0,x],[0,-1,y],[0,0,-1]]`` and
    ``J_w = [[xy, -(1+x^2), y], [1+y^2, -xy, -x], [-y, x, 0]]`` (course, 2-1/2-D slide;
    Malis, Chaumette & Boudet 1999).  Z = rho_Z Z* (m)."""
    iz = 1.0 / Z
    return np.array([
        [-iz, 0.0, x * iz, x * y, -(1.0 + x * x), y],
        [0.0, -iz, y * iz, 1.0 + y * y, -x * y, -x],
        [0.0, 0.0, -iz, -y, x, 0.0],
    ])


def polygon_area(xy: np.ndarray) -> float:
    """Area (normalized units^2, >= 0) of the polygon through the (N,2) points in the given
    order (shoelace formula).  The partitioned law's sigma."""
    pts = xy.tolist()  # a handful of points: plain floats beat np.roll
    acc = 0.0
    x0, y0 = pts[-1]
    for x1, y1 in pts:
        acc += x0 * y1 - y0 * x1
        x0, y0 = x1, y1
    return 0.5 * abs(acc)


def segment_angle(xy: np.ndarray, i: int = 0, j: int = 1) -> float:
    """Angle (rad, (-pi, pi]) of the image segment from point i to point j w.r.t. the image
    x axis, in normalized coordinates (y down).  A camera rotation w_z about the optical
    axis changes it at ``d(angle)/dt = -w_z``."""
    return math.atan2(float(xy[j, 1] - xy[i, 1]), float(xy[j, 0] - xy[i, 0]))


def wrap_angle(a: float) -> float:
    """An angle (rad) wrapped to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi
