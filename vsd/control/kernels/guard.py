"""The safety guard's per-cycle arithmetic in two compiled calls, the twin of
:class:`vsd.control.safety.SafetyGuard`'s numpy path (``constrain`` and ``check_output``), the
same operations in the same order (tests/safety/test_guard_compiled.py: the same commands to
1e-12 on trajectories that hit every kind of boundary).

The UR arm's model (vsd.sim_drivers.ur_emulator.kinematics: DH chain, geometric Jacobian) with
its inverse and condition number is here too (:func:`ur_inverse_jacobian`, :func:`ur_condition`:
the joint rows and the singularity guard's probe).  What stays in Python around them: the
singularity scale, the limiter's restart, the counters.  Frames and units as :mod:`vsd.control.envelope`: rows ``g . v <= b`` on the command
(TCP twist in the base frame b, or joint velocities), distances in m or rad.
"""

from __future__ import annotations

import math

import numpy as np
from numba import types

from vsd.control.kernels._jit import helper, kernel

_f8 = types.float64
_i8 = types.int64
_A1 = types.float64[:]
_A2 = types.float64[:, :]
_A3 = types.float64[:, :, :]
_I1 = types.int64[:]

#: ``flags`` bits of :func:`constrain_rows`
TWIST, WORKSPACE, TILT, DISTANCE, JOINTS, JOINTS_VIA_JINV = 1, 2, 4, 8, 16, 32
#: ``params`` layout of :func:`constrain_rows` (see :func:`pack_params`)
P_WS_MIN, P_WS_MAX, P_TOOL_AXIS, P_TILT_REF = 0, 3, 6, 9
P_MAX_TILT, P_MAX_DIST, P_MARGIN_M, P_MARGIN_RAD, P_LATENCY, P_LOOKAHEAD, P_RESTORE = 12, 13, 14, 15, 16, 17, 18
N_PARAMS = 19
#: reason bits (vsd.control.envelope.REASON_BITS; tests check they agree)
_WORKSPACE, _KEEPOUT, _TILT, _DISTANCE, _JOINT = 2, 4, 8, 16, 32
_ANGULAR = _TILT | _JOINT
#: :func:`check_rows` results
NOTHING, CLIP, OVERRIDE = 0, 1, 2


def pack_params(envelope, margin_m, margin_rad, latency_s, lookahead_s, restore_s) -> np.ndarray:
    """(N_PARAMS,) the guard's constants for :func:`constrain_rows` (unset ones NaN, unused)."""
    p = np.full(N_PARAMS, np.nan)
    for off, v in ((P_WS_MIN, envelope.workspace_min_b), (P_WS_MAX, envelope.workspace_max_b),
                   (P_TOOL_AXIS, envelope.tool_axis_e), (P_TILT_REF, envelope.tilt_reference_b)):
        if v is not None:
            p[off:off + 3] = v
    if envelope.max_tilt_rad is not None:
        p[P_MAX_TILT] = envelope.max_tilt_rad
    if envelope.max_distance_m is not None:
        p[P_MAX_DIST] = envelope.max_distance_m
    p[P_MARGIN_M], p[P_MARGIN_RAD] = margin_m, margin_rad
    p[P_LATENCY], p[P_LOOKAHEAD], p[P_RESTORE] = latency_s, lookahead_s, restore_s
    return p


@helper
def _stop_distance(v, a, j, latency_s):
    return v * (a / j + latency_s) + v * v / (2.0 * a)


@helper
def _dot(G, i, v, n):
    acc = 0.0
    for k in range(n):
        acc += G[i, k] * v[k]
    return acc


@helper
def _box_face(boxes, b, i, p):
    """Keep-out box ``b`` along axis ``i`` from the point ``p``: (sign, gap) of its nearer face
    (+1: the box's low face, -1: its high face; gap > 0: outside the box on that side, m)."""
    below = boxes[b, 0, i] - p[i]
    above = p[i] - boxes[b, 1, i]
    if below >= above:
        return 1.0, below
    return -1.0, above


@helper
def _rows(flags, params, boxes, b_T_e, p0, v_now, limits3, q, dq, lim_q, J_inv, n, G, D, D_ahead, bits):
    """The rows of ``SafetyGuard._rows_for`` into G (m,n), D, D_ahead (m,), bits; returns m."""
    m = 0
    if flags & TWIST:
        p = (b_T_e[0, 3], b_T_e[1, 3], b_T_e[2, 3])
        if flags & WORKSPACE:
            for i in range(6):
                for k in range(n):
                    G[m + i, k] = 0.0
            for i in range(min(3, n)):
                G[m + i, i] = 1.0
                G[m + 3 + i, i] = -1.0
            for i in range(3):
                D[m + i] = params[P_WS_MAX + i] - p[i]
                D[m + 3 + i] = p[i] - params[P_WS_MIN + i]
            for i in range(6):
                bits[m + i] = _WORKSPACE
            m += 6
        nb = boxes.shape[0]
        a = min(limits3[0, 0], limits3[0, 1], limits3[0, 2])  # the linear axes' smallest limits
        j = min(limits3[1, 0], limits3[1, 1], limits3[1, 2])
        for b in range(nb):
            best_i, best_sign, best_gap, best_slack, found = 0, 1.0, 0.0, 0.0, False
            any_out = False
            for i in range(3):
                sign, gap = _box_face(boxes, b, i, p)
                if gap > 0.0:
                    any_out = True
                    slack = gap - _stop_distance(max(0.0, sign * v_now[i]), a, j, params[P_LATENCY])
                    if not found or slack > best_slack:
                        best_i, best_sign, best_gap, best_slack, found = i, sign, gap, slack, True
            if not any_out:
                # inside: the shallowest axis (the first largest gap), distance 0
                best_gap = -math.inf
                for i in range(3):
                    sign, gap = _box_face(boxes, b, i, p)
                    if gap > best_gap:
                        best_i, best_sign, best_gap = i, sign, gap
                best_gap = 0.0
            for k in range(n):
                G[m, k] = 0.0
            G[m, best_i] = best_sign
            D[m] = best_gap
            bits[m] = _KEEPOUT
            m += 1
        if flags & TILT:
            t0, t1, t2 = params[P_TOOL_AXIS], params[P_TOOL_AXIS + 1], params[P_TOOL_AXIS + 2]
            z0 = b_T_e[0, 0] * t0 + b_T_e[0, 1] * t1 + b_T_e[0, 2] * t2
            z1 = b_T_e[1, 0] * t0 + b_T_e[1, 1] * t1 + b_T_e[1, 2] * t2
            z2 = b_T_e[2, 0] * t0 + b_T_e[2, 1] * t1 + b_T_e[2, 2] * t2
            r0, r1, r2 = params[P_TILT_REF], params[P_TILT_REF + 1], params[P_TILT_REF + 2]
            c = min(1.0, max(-1.0, z0 * r0 + z1 * r1 + z2 * r2))
            theta = math.acos(c)
            u0, u1, u2 = r1 * z2 - r2 * z1, r2 * z0 - r0 * z2, r0 * z1 - r1 * z0
            s = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
            row = True
            if s < 1e-9:
                if theta < 0.5 * math.pi:
                    row = False
                else:
                    u0, u1, u2, s = 1.0, 0.0, 0.0, 1.0
            if row:
                for k in range(n):
                    G[m, k] = 0.0
                G[m, 3], G[m, 4], G[m, 5] = u0 / s, u1 / s, u2 / s
                D[m] = params[P_MAX_TILT] - theta
                bits[m] = _TILT
                m += 1
        if flags & DISTANCE:
            r0, r1, r2 = p[0] - p0[0], p[1] - p0[1], p[2] - p0[2]
            dist = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
            if dist >= 1e-9:
                for k in range(n):
                    G[m, k] = 0.0
                G[m, 0], G[m, 1], G[m, 2] = r0 / dist, r1 / dist, r2 / dist
                D[m] = params[P_MAX_DIST] - dist
                bits[m] = _DISTANCE
                m += 1
    for i in range(m):
        D_ahead[i] = D[i] - 0.0
    if flags & JOINTS:
        kq = lim_q.shape[0]
        la = params[P_LOOKAHEAD]
        for i in range(kq):
            for k in range(n):
                g = J_inv[i, k] if flags & JOINTS_VIA_JINV else (1.0 if k == i else 0.0)
                G[m + i, k] = g
                G[m + kq + i, k] = -g
            D[m + i] = lim_q[i, 1] - q[i]
            D[m + kq + i] = q[i] - lim_q[i, 0]
            ahead = dq[i] * la
            D_ahead[m + i] = D[m + i] - ahead
            D_ahead[m + kq + i] = D[m + kq + i] - (-ahead)
            bits[m + i] = _JOINT
            bits[m + kq + i] = _JOINT
        m += 2 * kq
    return m


@kernel(types.UniTuple(_i8, 2)(
    _i8, _A1, _A3, _A2, _A1, _A1, _A1, _A2, _A1, _A1, _A2, _A2, _A1, _A2, _A1, _A1, _I1, _A1, _A1))
def constrain_rows(flags, params, boxes, b_T_e, p0, v_now, a_now, limits3, q, dq, lim_q, J_inv, target,
                   G, D, D_ahead, bits, md, v_out):
    """``SafetyGuard.constrain`` up to the singularity guard: the rows for the state now into
    ``G`` (mmax,n), ``D``, ``D_ahead`` (mmax,), ``bits`` (mmax,) (the first m used; the output
    check reads them), the per-reason smallest distances folded into ``md`` (7,) (index = the
    reason bit's position), and the target (n,) held to the rows' soft bounds into ``v_out``.
    ``boxes`` (nb,2,3) keep-out [min, max]; ``limits3`` (3,n) the limiter's acceleration, jerk
    and velocity limits; ``v_now``/``a_now`` (n,) its velocity and acceleration; ``J_inv``
    (6,n) with JOINTS_VIA_JINV (else unused).  Returns (m, reason bits of the rows that acted)."""
    n = target.shape[0]
    m = _rows(flags, params, boxes, b_T_e, p0, v_now, limits3, q, dq, lim_q, J_inv, n, G, D, D_ahead, bits)
    for i in range(m):  # the closest each kind of boundary came (the measured state's distances)
        k = 0
        b = bits[i]
        while b > 1:
            b >>= 1
            k += 1
        if D[i] < md[k]:
            md[k] = D[i]
    for k in range(n):
        v_out[k] = target[k]
    if m == 0:
        return 0, 0
    latency = params[P_LATENCY]
    restore = params[P_RESTORE]
    bnd = np.empty(m)
    norms2 = np.empty(m)
    for i in range(m):
        # _effective: |g|^2 / max_k(|g_k| / limit_k) for acceleration, jerk, velocity
        g2 = 0.0
        ma = 0.0
        mj = 0.0
        mv = 0.0
        for k in range(n):
            g = G[i, k]
            g2 += g * g
            ag = abs(g)
            ma = max(ma, ag / limits3[0, k])
            mj = max(mj, ag / limits3[1, k])
            mv = max(mv, ag / limits3[2, k])
        norms2[i] = g2
        a = g2 / ma
        j = g2 / mj
        vmax = g2 / mv
        margin = params[P_MARGIN_RAD] if bits[i] & _ANGULAR else params[P_MARGIN_M]
        # accelerating_extra: a command still accelerating toward the boundary needs more room
        a0 = max(_dot(G, i, a_now, n), 0.0)
        v = max(_dot(G, i, v_now, n), 0.0)
        v_peak = v + a0 * a0 / (2.0 * j)
        ramp = v_peak * a0 / j
        T = a / j + latency
        extra = ramp + (v_peak - v) * T + (v_peak * v_peak - v * v) / (2.0 * a)
        d = D_ahead[i] - extra
        # soft_bounds
        dp = max(d, 0.0)
        b = a * (math.sqrt(T * T + 2.0 * dp / a) - T)
        if dp < margin:
            b = min(b, vmax * dp / margin)
        if d < 0.0:
            b = max(d / restore, -vmax)
        bnd[i] = b
    # project_onto_rows (8 rounds of cyclic projections, then a uniform scale)
    acted = np.zeros(m, dtype=np.bool_)
    for _ in range(8):
        changed = False
        for i in range(m):
            excess = _dot(G, i, v_out, n) - bnd[i]
            if excess > 1e-12 * (1.0 + abs(bnd[i])) and norms2[i] > 0.0:
                f = excess / norms2[i]
                for k in range(n):
                    v_out[k] -= f * G[i, k]
                acted[i] = True
                changed = True
        if not changed:
            break
    any_over = False
    negative = False
    s = math.inf
    for i in range(m):
        rate = _dot(G, i, v_out, n)
        if rate - bnd[i] > 1e-12 * (1.0 + abs(bnd[i])):  # met to rounding is met (envelope.py)
            any_over = True
            acted[i] = True
            if bnd[i] < 0.0:
                negative = True
            else:
                s = min(s, bnd[i] / rate)
    if any_over:
        if negative:
            s = 0.0
        f = max(0.0, min(1.0, s))
        for k in range(n):
            v_out[k] *= f
    reasons = 0
    for i in range(m):
        if acted[i]:
            reasons |= bits[i]
    return m, reasons


@kernel(types.UniTuple(_i8, 2)(_A2, _A1, _I1, _i8, _A1, _A1, _A1, _f8, _f8, _A1))
def check_rows(G, D, bits, m, out, last_out, max_acceleration, period_s, age_s, held):
    """``SafetyGuard.check_output``'s arithmetic: ``out`` (n,) scaled into the hard bounds
    ``max(D - max(G last_out, 0) age_s, 0) / period_s`` of the first m rows (the reading's
    distances less what the commands since its ``age_s`` covered), then held within one
    period's acceleration of ``last_out`` into ``held`` (n,).  Returns (NOTHING, 0) when no row was exceeded, else
    (CLIP or OVERRIDE, reason bits of the exceeded rows); ``held`` is valid then."""
    n = out.shape[0]
    s = math.inf
    reasons = 0
    for i in range(m):
        covered = max(_dot(G, i, last_out, n), 0.0) * age_s
        hard = max(D[i] - covered, 0.0) / period_s
        rate = _dot(G, i, out, n)
        if rate - hard > 1e-12 * (1.0 + hard):  # met to rounding is met (envelope.scale_into_rows)
            s = min(s, hard / rate)
            reasons |= bits[i]
    if reasons == 0 and s == math.inf:
        return NOTHING, 0
    f = max(0.0, min(1.0, s))
    status = CLIP
    for k in range(n):
        clipped = out[k] * f
        step = max_acceleration[k] * period_s
        h = min(max(clipped, last_out[k] - step), last_out[k] + step)
        held[k] = h
        if abs(h - clipped) > 1e-12:
            status = OVERRIDE
    return status, reasons


# -- the UR arm's model for the joint rows and the singularity guard ------------------------------
def pack_dh(model) -> np.ndarray:
    """(3,6) a, d, alpha of a :class:`vsd.sim_drivers.ur_emulator.kinematics.URModel`."""
    return np.array([model.a, model.d, model.alpha], dtype=float)


@helper
def _ur_jacobian(dh, q, J, T):
    """``kinematics.jacobian(model, q)`` into J (6,6) and T (4,4) (b_T_flange): the DH chain
    b_T_0 = I, b_T_i = b_T_(i-1) DH_i, then J's columns [z_i x (p - p_i); z_i] for i = 0..5."""
    F = np.zeros((7, 4, 4))
    for r in range(4):
        F[0, r, r] = 1.0
    D = np.zeros((4, 4))
    for i in range(6):
        ct, st = math.cos(q[i]), math.sin(q[i])
        ca, sa = math.cos(dh[2, i]), math.sin(dh[2, i])
        a, d = dh[0, i], dh[1, i]
        D[0, 0], D[0, 1], D[0, 2], D[0, 3] = ct, -st * ca, st * sa, a * ct
        D[1, 0], D[1, 1], D[1, 2], D[1, 3] = st, ct * ca, -ct * sa, a * st
        D[2, 0], D[2, 1], D[2, 2], D[2, 3] = 0.0, sa, ca, d
        D[3, 0], D[3, 1], D[3, 2], D[3, 3] = 0.0, 0.0, 0.0, 1.0
        for r in range(4):
            for c in range(4):
                F[i + 1, r, c] = (F[i, r, 0] * D[0, c] + F[i, r, 1] * D[1, c] + F[i, r, 2] * D[2, c]
                                  + F[i, r, 3] * D[3, c])
    for r in range(4):
        for c in range(4):
            T[r, c] = F[6, r, c]
    for i in range(6):
        z0, z1, z2 = F[i, 0, 2], F[i, 1, 2], F[i, 2, 2]
        r0, r1, r2 = T[0, 3] - F[i, 0, 3], T[1, 3] - F[i, 1, 3], T[2, 3] - F[i, 2, 3]
        J[0, i] = z1 * r2 - z2 * r1
        J[1, i] = z2 * r0 - z0 * r2
        J[2, i] = z0 * r1 - z1 * r0
        J[3, i], J[4, i], J[5, i] = z0, z1, z2


@helper
def _inverse6(J, J_inv):
    """J_inv (6,6) <- J^-1 by Gauss-Jordan elimination with partial pivoting (what
    ``np.linalg.solve(J, I)`` computes, to rounding); False for an exactly singular J."""
    n = 6
    A = np.empty((n, 2 * n))
    for r in range(n):
        for c in range(n):
            A[r, c] = J[r, c]
            A[r, n + c] = 1.0 if r == c else 0.0
    for c in range(n):
        p = c
        best = abs(A[c, c])
        for r in range(c + 1, n):
            if abs(A[r, c]) > best:
                best, p = abs(A[r, c]), r
        if best == 0.0 or best != best:
            return False
        if p != c:
            for k in range(2 * n):
                A[c, k], A[p, k] = A[p, k], A[c, k]
        inv_p = 1.0 / A[c, c]
        for k in range(2 * n):
            A[c, k] *= inv_p
        for r in range(n):
            if r != c:
                f = A[r, c]
                if f != 0.0:
                    for k in range(2 * n):
                        A[r, k] -= f * A[c, k]
    for r in range(n):
        for c in range(n):
            J_inv[r, c] = A[r, n + c]
    return True


@helper
def _frobenius(M):
    acc = 0.0
    for r in range(M.shape[0]):
        for c in range(M.shape[1]):
            acc += M[r, c] * M[r, c]
    return math.sqrt(acc)


@kernel(_f8(_A2, _A1, _A2, _A2, _A2))
def ur_inverse_jacobian(dh, q, J, T, J_inv):
    """The arm's Jacobian J (6,6) at q (6,) (rad), its flange pose T (4,4) and J^-1 into
    ``J_inv``; returns the Frobenius condition number |J| |J^-1| (inf: singular, J_inv unset)."""
    _ur_jacobian(dh, q, J, T)
    if not _inverse6(J, J_inv):
        return math.inf
    return _frobenius(J) * _frobenius(J_inv)


@kernel(_f8(_A2, _A1))
def ur_condition(dh, q):
    """The Frobenius condition number of the arm's Jacobian at q (6,) (inf when singular)."""
    J = np.empty((6, 6))
    T = np.empty((4, 4))
    J_inv = np.empty((6, 6))
    return ur_inverse_jacobian(dh, q, J, T, J_inv)
