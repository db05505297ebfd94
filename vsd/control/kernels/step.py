"""The fused servo command: latency-compensating prediction, the law and the twist mapping in
one compiled call, the compiled twin of ``ServoController._servo_command``'s numpy path.

Frames as in :mod:`vsd.runtime.controller`: b the robot base, e the end effector (flange/TCP
or tilt link), c the camera, o the target.  Inputs (SI units, float64), few so the call is
cheap (numba checks every argument's type on each call, ~0.1-0.2 us each):
``flags`` (HAS_POSE, PREDICT, ESTIMATE, TWIST bits); ``consts`` (5,6,6) the controller's
constant matrices (:func:`pack_consts`: K, c_T_e, e_T_c, e_V_c, c_V_e); ``points_px`` (N,2)
measured pixels, ``Z`` (N,) depths (m) and ``c_T_o`` (4,4) at the frame's capture time
``capture_s``; the pose-history ring (``hist_t``, ``hist_T``, ``hist_n``) to look the pose at
capture up (PREDICT: move the features to now with the robot's motion since); ``b_T_e`` (4,4)
the pose now; ESTIMATE: add the target's velocity ``v_target_b`` (3,) (base frame, m/s) over
``dt_s`` (now - capture) and feed it forward; ``goal`` the packed goal terms
(:func:`pack_goal`); TWIST: an end-effector twist (b's orientation, e's origin) into ``out``
(6,), else joint velocities (n,) through ``e_J_q`` (6,n) (rad/s).
Returns ``(status, rank, error_x)``: COMMAND when ``out`` holds the command, else why not
(:mod:`vsd.control.kernels.codes`; the controller then reports target_lost); ``rank`` and
``error_x`` (= ||e||_inf) are valid for COMMAND and NOT_FINITE, as in the reference.
"""

from __future__ import annotations

import math

import numpy as np
from numba import types

from vsd.control.kernels._jit import helper, kernel
from vsd.control.kernels.geometry import point_interaction_matrix
from vsd.control.kernels.laws import OK, PTU, law_dispatch
from vsd.control.kernels.linalg import pinv_rank
from vsd.control.pinv import RCOND

from vsd.control.kernels.codes import BEHIND_CAMERA, COMMAND, LAW_REFUSED, NOT_FINITE
from vsd.control.kernels import guard as _guard  # noqa: F401 (the safety guard's kernels load with the step)

_f8 = types.float64
_i8 = types.int64
_b1 = types.boolean
_A2 = types.float64[:, :]
_A1 = types.float64[:]
_A3 = types.float64[:, :, :]


@helper
def matmul44(A, B):
    C = np.empty((4, 4))
    for i in range(4):
        for j in range(4):
            C[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j] + A[i, 3] * B[3, j]
    return C


@helper
def inv_pose(T):
    """inv(a_T_b) = b_T_a for a rigid (4,4), as :func:`vsd.geometry.se3.inv`."""
    Ti = np.zeros((4, 4))
    for i in range(3):
        for j in range(3):
            Ti[i, j] = T[j, i]
    for i in range(3):
        Ti[i, 3] = -(T[0, i] * T[0, 3] + T[1, i] * T[1, 3] + T[2, i] * T[2, 3])
    Ti[3, 3] = 1.0
    return Ti


@helper
def predict_features(xy, Z, c_T_o, has_pose, b_T_e, b_T_e_cap, c_T_e, e_T_c, estimate,
                     v_target_b, dt_s, u_c):
    """Move the capture-time features to now: returns (ok, xy (N,2), Z (N,), c_T_o (4,4));
    ``u_c`` (3,) <- the target velocity in the current camera frame (zero unless estimate).
    ok False when a predicted point is at depth <= 1 mm."""
    n = xy.shape[0]
    c_T_b = matmul44(c_T_e, inv_pose(b_T_e))
    M = matmul44(matmul44(c_T_b, b_T_e_cap), e_T_c)  # c_now_T_c_cap
    P = np.empty((n, 3))
    for i in range(n):
        q0 = xy[i, 0] * Z[i]
        q1 = xy[i, 1] * Z[i]
        q2 = Z[i]
        for r in range(3):
            P[i, r] = q0 * M[r, 0] + q1 * M[r, 1] + q2 * M[r, 2] + M[r, 3]
    T = c_T_o.copy()
    for r in range(3):
        u_c[r] = 0.0
    if estimate:
        for r in range(3):
            u_c[r] = c_T_b[r, 0] * v_target_b[0] + c_T_b[r, 1] * v_target_b[1] + c_T_b[r, 2] * v_target_b[2]
        for i in range(n):
            for r in range(3):
                P[i, r] += u_c[r] * dt_s
        if has_pose:
            for r in range(3):  # the target moved during dt too: M^T u_c dt, in the capture frame
                T[r, 3] += (M[0, r] * u_c[0] + M[1, r] * u_c[1] + M[2, r] * u_c[2]) * dt_s
    xy_now = np.empty((n, 2))
    Z_now = np.empty(n)
    for i in range(n):
        if P[i, 2] <= 1e-3:
            return False, xy_now, Z_now, T
    for i in range(n):
        Z_now[i] = P[i, 2]
        xy_now[i, 0] = P[i, 0] / P[i, 2]
        xy_now[i, 1] = P[i, 1] / P[i, 2]
    if has_pose:
        T = matmul44(M, T)
    return True, xy_now, Z_now, T


@helper
def pose_at(hist_t, hist_T, hist_n, t_s):
    """Index in the pose history ring of the newest pose recorded at or before ``t_s``, or -1:
    :meth:`vsd.runtime.controller.PoseHistory.at` (same guess from the period, same walk)."""
    cap = hist_t.shape[0]
    n = min(hist_n, cap)
    if n == 0:
        return -1
    newest = (hist_n - 1) % cap
    t_new = hist_t[newest]
    if t_s >= t_new:
        return newest
    k = 0
    if n > 1:
        period = t_new - hist_t[(newest - 1) % cap]
        k = int((t_new - t_s) / period) if period > 0 else 0
    k = min(max(k, 0), n - 1)
    while k > 0 and hist_t[(newest - k + 1) % cap] <= t_s:
        k -= 1
    while k < n and hist_t[(newest - k) % cap] > t_s:
        k += 1
    return -1 if k >= n else (newest - k) % cap


#: ``flags`` bits of :func:`servo_command`
HAS_POSE, PREDICT, ESTIMATE, TWIST, BLEND = 1, 2, 4, 8, 16
#: ``consts`` planes of :func:`servo_command` (each (6,6), top-left block used)
C_K, C_C_T_E, C_E_T_C, C_E_V_C, C_C_V_E = range(5)


def pack_consts(K, c_T_e, e_T_c, e_V_c, c_V_e) -> np.ndarray:
    """(5,6,6) the controller's constant matrices, zero-padded, for :func:`servo_command`."""
    out = np.zeros((5, 6, 6))
    for i, M in enumerate((K, c_T_e, e_T_c, e_V_c, c_V_e)):
        M = np.asarray(M, dtype=float)
        out[i, :M.shape[0], :M.shape[1]] = M
    return out


def pack_goal(gxy, gZ, cd_T_o, gL, gLp, meta) -> np.ndarray:
    """One C-contiguous (27N+21,) vector of the goal terms (see :func:`unpack_goal`)."""
    return np.ascontiguousarray(np.concatenate([np.ravel(gxy), np.ravel(gZ), np.ravel(cd_T_o),
                                                np.ravel(gL), np.ravel(gLp), np.ravel(meta)]), dtype=float)


@helper
def unpack_goal(goal):
    """(xy* (N,2), Z* (N,), cd_T_o (4,4), L* (2N,6), L*^+ (6,2N), meta (5,)) views of a
    :func:`pack_goal` vector."""
    n = (goal.shape[0] - 21) // 27
    o = 0
    gxy = goal[o:o + 2 * n].reshape((n, 2))
    o += 2 * n
    gZ = goal[o:o + n]
    o += n
    cd = goal[o:o + 16].reshape((4, 4))
    o += 16
    gL = goal[o:o + 12 * n].reshape((2 * n, 6))
    o += 12 * n
    gLp = goal[o:o + 12 * n].reshape((6, 2 * n))
    o += 12 * n
    return gxy, gZ, cd, gL, gLp, goal[o:o + 5]


@helper
def _blend_into(out, n, blend_offset, blend_factor):
    """The start-up blend of :meth:`vsd.control.gains.StartupBlend.apply_values` on ``out``
    (n,), summed into a zeroed target as the controller does: ``0.0 + (o * f + v)``."""
    for i in range(n):
        out[i] = 0.0 + (blend_offset[i] * blend_factor + out[i])


@kernel(types.UniTuple(_f8, 3)(
    _i8, _i8, _A3, _A2, _A1, _A2, _A1, _A3, _i8, _f8, _A2, _A1, _f8, types.float64[::1],
    _f8, _f8, _A2, _A1, _A1, _f8))
def servo_command(law, flags, consts, points_px, Z, c_T_o, hist_t, hist_T, hist_n, capture_s,
                  b_T_e, v_target_b, dt_s, goal, gain, rcond, e_J_q, out, blend_offset, blend_factor):
    """One servo command into ``out``; returns (status, rank, error_x) as floats.

    ``flags``: HAS_POSE (c_T_o is an estimate), PREDICT, ESTIMATE, TWIST, BLEND bits (BLEND:
    the command then has the start-up blend applied, ``blend_offset`` (n,) times
    ``blend_factor`` added, see :func:`_blend_into`); ``consts``
    from :func:`pack_consts`; ``goal`` from :func:`pack_goal`.  With PREDICT the pose at
    ``capture_s`` comes from the history ring (``hist_t`` (cap,) s, ``hist_T`` (cap,4,4),
    ``hist_n`` poses pushed); none that old: no prediction (the caller knew: ``covers``)."""
    has_pose = (flags & HAS_POSE) != 0
    predict = (flags & PREDICT) != 0
    estimate = (flags & ESTIMATE) != 0
    twist = (flags & TWIST) != 0
    blend = (flags & BLEND) != 0
    K = consts[C_K]
    c_T_e = consts[C_C_T_E]
    e_T_c = consts[C_E_T_C]
    e_V_c = consts[C_E_V_C]
    c_V_e = consts[C_C_V_E]
    goal_xy, goal_Z, cd_T_o, gL, gLp, meta = unpack_goal(goal)
    n_pts = points_px.shape[0]
    xy = np.empty((n_pts, 2))
    for i in range(n_pts):  # pixels -> normalized
        xy[i, 0] = (points_px[i, 0] - K[0, 2]) / K[0, 0]
        xy[i, 1] = (points_px[i, 1] - K[1, 2]) / K[1, 1]
    u_c = np.zeros(3)
    T = c_T_o
    Zc = Z
    i_cap = pose_at(hist_t, hist_T, hist_n, capture_s) if predict else -1
    predict = i_cap >= 0
    if predict:
        ok, xy, Zc, T = predict_features(xy, Z, c_T_o, has_pose, b_T_e, hist_T[i_cap], c_T_e, e_T_c,
                                         estimate, v_target_b, dt_s, u_c)
        if not ok:
            return float(BEHIND_CAMERA), 0.0, 0.0
    n_q = e_J_q.shape[1] if not twist else 0
    c_J_q = np.empty((6, n_q))
    for i in range(6):
        for j in range(n_q):
            acc = 0.0
            for k in range(6):
                acc += c_V_e[i, k] * e_J_q[k, j]
            c_J_q[i, j] = acc
    v_c = np.zeros(6)
    qdot = np.zeros(n_q)
    e = np.zeros(max(2 * n_pts, 6))
    status, rank, cond, e_len, extra = law_dispatch(law, xy, Zc, T, has_pose, c_J_q, goal_xy, goal_Z,
                                                    cd_T_o, gL, gLp, meta, gain, rcond, v_c, qdot, e)
    if status != OK:
        return float(LAW_REFUSED), 0.0, 0.0
    error_x = 0.0
    for i in range(e_len):
        a = abs(e[i])
        if a > error_x or a != a:  # NaN propagates, as np.max
            error_x = a
            if a != a:
                break
    for j in range(6):
        if not math.isfinite(v_c[j]):
            return float(NOT_FINITE), float(rank), error_x
    ff = estimate and predict
    if twist:
        if ff:
            for j in range(3):
                v_c[j] = v_c[j] + u_c[j]
        v_e = np.empty(6)
        for i in range(6):
            acc = 0.0
            for k in range(6):
                acc += e_V_c[i, k] * v_c[k]
            v_e[i] = acc
        for i in range(3):  # to the base orientation, velocity kept at e's origin
            out[i] = b_T_e[i, 0] * v_e[0] + b_T_e[i, 1] * v_e[1] + b_T_e[i, 2] * v_e[2]
            out[3 + i] = b_T_e[i, 0] * v_e[3] + b_T_e[i, 1] * v_e[4] + b_T_e[i, 2] * v_e[5]
        if blend:
            _blend_into(out, 6, blend_offset, blend_factor)
        return float(COMMAND), float(rank), error_x
    if law != PTU:  # any law but ptu: joint velocities through the pseudo-inverse of c_J_q
        J_pinv, j_rank, _c = pinv_rank(c_J_q, RCOND)
        if j_rank < 0:
            return float(NOT_FINITE), float(rank), error_x
        for j in range(n_q):
            acc = 0.0
            for k in range(6):
                acc += J_pinv[j, k] * v_c[k]
            qdot[j] = acc
    if ff:
        L = point_interaction_matrix(xy, Zc)
        m = L.shape[0]
        LJ = np.empty((m, n_q))
        Lv = np.empty(m)
        for i in range(m):
            for j in range(n_q):
                acc = 0.0
                for k in range(6):
                    acc += L[i, k] * c_J_q[k, j]
                LJ[i, j] = acc
            Lv[i] = L[i, 0] * u_c[0] + L[i, 1] * u_c[1] + L[i, 2] * u_c[2]
        LJ_pinv, lj_rank, _c = pinv_rank(LJ, RCOND)
        if lj_rank < 0:
            return float(NOT_FINITE), float(rank), error_x
        for j in range(n_q):
            acc = 0.0
            for i in range(m):
                acc += LJ_pinv[j, i] * Lv[i]
            qdot[j] = qdot[j] + acc
    for j in range(n_q):
        out[j] = qdot[j]
    if blend:
        _blend_into(out, n_q, blend_offset, blend_factor)
    return float(COMMAND), float(rank), error_x


@kernel(_b1(_A2, _A2, _A2, _A2, _A2, _A2, _A1, _A2))
def observed_points(K, c_T_e, b_T_e, b_T_o, points_o, points_px, Z, c_T_o):
    """The target's points seen from the camera now, from the observer's pose ``b_T_o`` (4,4):
    ``c_T_o`` (4,4) <- c_T_e inv(b_T_e) b_T_o, ``Z`` (N,) <- the points' depths (m) and
    ``points_px`` (N,2) <- their pixels, for ``points_o`` (N,3) in the target frame: the numpy
    of ``ServoController._observed_now``.  False (outputs then unspecified) when a point is at
    depth <= 1 mm or not finite."""
    c_T_b = matmul44(c_T_e, inv_pose(b_T_e))
    T = matmul44(c_T_b, b_T_o)
    for r in range(4):
        for c in range(4):
            c_T_o[r, c] = T[r, c]
    n = points_o.shape[0]
    ok = True
    for i in range(n):
        p = np.empty(3)
        for r in range(3):
            p[r] = points_o[i, 0] * T[r, 0] + points_o[i, 1] * T[r, 1] + points_o[i, 2] * T[r, 2] + T[r, 3]
            if not math.isfinite(p[r]):
                ok = False
        if p[2] <= 1e-3:
            ok = False
        Z[i] = p[2]
        x = p[0] / p[2]
        y = p[1] / p[2]
        points_px[i, 0] = x * K[0, 0] + y * K[0, 1] + K[0, 2]
        points_px[i, 1] = x * K[1, 0] + y * K[1, 1] + K[1, 2]
    return ok
