"""Compiled geometry for the control step: interaction matrices, theta-u, the relative pose,
the partitioned law's image area and angle.  Each mirrors its numpy reference (named in its
docstring) operation for operation, so results agree to rounding."""

from __future__ import annotations

import math

import numpy as np

from vsd.control.kernels._jit import helper


@helper
def point_interaction_matrix(xy, Z):
    """(N,2) normalized points, (N,) depths (m) -> (2N,6) L, as
    :func:`vsd.control.interaction.point_interaction_matrix`."""
    n = xy.shape[0]
    L = np.zeros((2 * n, 6))
    for i in range(n):
        x = xy[i, 0]
        y = xy[i, 1]
        iz = 1.0 / Z[i]
        xy_ = x * y
        r = 2 * i
        L[r, 0] = -iz
        L[r, 2] = x * iz
        L[r, 3] = xy_
        L[r, 4] = -1.0 - x * x
        L[r, 5] = y
        L[r + 1, 1] = -iz
        L[r + 1, 2] = y * iz
        L[r + 1, 3] = 1.0 + y * y
        L[r + 1, 4] = -xy_
        L[r + 1, 5] = -x
    return L


@helper
def xy_logz_jacobian_into(x, y, Z, J):
    """Rows 0..2 of J (6,6) <- the (3,6) Jacobian of (x, y, log Z), as
    :func:`vsd.control.interaction.xy_logz_jacobian`."""
    iz = 1.0 / Z
    J[0, 0] = -iz
    J[0, 1] = 0.0
    J[0, 2] = x * iz
    J[0, 3] = x * y
    J[0, 4] = -(1.0 + x * x)
    J[0, 5] = y
    J[1, 0] = 0.0
    J[1, 1] = -iz
    J[1, 2] = y * iz
    J[1, 3] = 1.0 + y * y
    J[1, 4] = -x * y
    J[1, 5] = -x
    J[2, 0] = 0.0
    J[2, 1] = 0.0
    J[2, 2] = -iz
    J[2, 3] = -y
    J[2, 4] = x
    J[2, 5] = 0.0


@helper
def polygon_area(xy):
    """Shoelace area (>= 0) of the polygon through the (N,2) points, as
    :func:`vsd.control.interaction.polygon_area`."""
    n = xy.shape[0]
    acc = 0.0
    x0 = xy[n - 1, 0]
    y0 = xy[n - 1, 1]
    for i in range(n):
        x1 = xy[i, 0]
        y1 = xy[i, 1]
        acc += x0 * y1 - y0 * x1
        x0 = x1
        y0 = y1
    return 0.5 * abs(acc)


@helper
def segment_angle(xy, i, j):
    """Angle (rad) of the segment from point i to point j (y down)."""
    return math.atan2(xy[j, 1] - xy[i, 1], xy[j, 0] - xy[i, 0])


@helper
def wrap_angle(a):
    """An angle (rad) wrapped to [-pi, pi) (Python float modulo, as the reference)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@helper
def relative_pose(c_T_o, cd_T_o):
    """(c*_R_c (3,3), c*_t_c (3,)) = cd_T_o inv(c_T_o), as laws._relative_pose."""
    R = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                acc += cd_T_o[i, k] * c_T_o[j, k]
            R[i, j] = acc
    t = np.empty(3)
    for i in range(3):
        acc = 0.0
        for k in range(3):
            acc += R[i, k] * c_T_o[k, 3]
        t[i] = cd_T_o[i, 3] - acc
    return R, t


@helper
def thetau_from_rot(R):
    """(3,3) rotation -> theta u (3,), as :func:`vsd.geometry.se3.thetau_from_rot`."""
    cos_theta = max(-1.0, min(1.0, (R[0, 0] + R[1, 1] + R[2, 2] - 1.0) * 0.5))
    a = np.empty(3)
    a[0] = (R[2, 1] - R[1, 2]) * 0.5
    a[1] = (R[0, 2] - R[2, 0]) * 0.5
    a[2] = (R[1, 0] - R[0, 1]) * 0.5
    sin_theta = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    theta = math.atan2(sin_theta, cos_theta)
    if theta < 1e-9:
        return a
    if theta <= 0.75 * math.pi:
        f = theta / sin_theta
        return a * f
    one_minus_cos = 1.0 - cos_theta
    uuT = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            v = (R[i, j] + R[j, i]) * 0.5
            if i == j:
                v -= cos_theta
            uuT[i, j] = v / one_minus_cos
    k = 0
    for i in range(1, 3):
        if uuT[i, i] > uuT[k, k]:
            k = i
    d = math.sqrt(max(uuT[k, k], 1e-300))
    u = np.empty(3)
    for i in range(3):
        u[i] = uuT[i, k] / d
    nu = math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
    for i in range(3):
        u[i] /= nu
    if u[0] * a[0] + u[1] * a[1] + u[2] * a[2] < 0.0:
        for i in range(3):
            u[i] = -u[i]
    return u * theta


@helper
def _sinc(x):
    return 1.0 if abs(x) < 1e-12 else math.sin(x) / x


@helper
def thetau_jacobian_body_into(tu, J, r0, c0):
    """J[r0:r0+3, c0:c0+3] <- J_thetau(-theta u), as
    :func:`vsd.geometry.se3.thetau_jacobian_body`."""
    w0 = -tu[0]
    w1 = -tu[1]
    w2 = -tu[2]
    theta = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    for i in range(3):
        for j in range(3):
            J[r0 + i, c0 + j] = 1.0 if i == j else 0.0
    if theta < 1e-12:
        return
    u0 = w0 / theta
    u1 = w1 / theta
    u2 = w2 / theta
    U = np.empty((3, 3))
    U[0, 0] = 0.0
    U[0, 1] = -u2
    U[0, 2] = u1
    U[1, 0] = u2
    U[1, 1] = 0.0
    U[1, 2] = -u0
    U[2, 0] = -u1
    U[2, 1] = u0
    U[2, 2] = 0.0
    h = theta / 2.0
    s = _sinc(theta / 2.0)
    c = 1.0 - _sinc(theta) / (s * s)
    for i in range(3):
        for j in range(3):
            uu = 0.0
            for k in range(3):
                uu += U[i, k] * U[k, j]
            eye = 1.0 if i == j else 0.0
            J[r0 + i, c0 + j] = (eye - h * U[i, j]) + c * uu
