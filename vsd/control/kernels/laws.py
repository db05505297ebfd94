"""Compiled control laws: the laws of :mod:`vsd.control.laws` as kernels on plain arrays.

Each ``law_*`` kernel mirrors its numpy reference step for step (same equations, same order
of checks, same threshold rule) and writes into caller-owned buffers:
``v_c`` (6,) camera twist in the camera frame c (m/s, rad/s), ``qdot`` (n,) joint velocities
(joint-space law only), ``e`` (>= max(2N, 6),) the task error (its length is returned).
Inputs: ``xy`` (N,2) normalized points, ``Z`` (N,) depths (m), ``c_T_o`` (4,4) pose of the
target in the camera (``has_pose`` False: none), ``c_J_q`` (6,n) robot Jacobian in the camera
frame (n = 0: none), and the goal terms of :func:`goal_terms`.
Every kernel returns ``(status, rank, cond, e_len, extra)``: status 0 for a command, else a
code of :data:`STATUS_MESSAGES` (the reference raises LawInputError then); ``extra`` is the
law's second diagnostic (theta, rho_z, area ratio) or NaN.

:data:`LAWS` wraps every kernel as ``law(features, goal, gain, rcond) -> LawOutput`` with the
reference's signature and diagnostics, for tests, benchmarks and callers outside the step.
"""

from __future__ import annotations

import math

import numpy as np

from vsd.control.kernels._jit import helper
from vsd.control.kernels.geometry import (point_interaction_matrix, polygon_area, relative_pose,
                                          segment_angle, thetau_from_rot,
                                          thetau_jacobian_body_into, wrap_angle,
                                          xy_logz_jacobian_into)
from vsd.control.kernels.linalg import pinv_rank, solve_pinv
from vsd.control.laws import LAWS as REFERENCE_LAWS
from vsd.control.laws import Features, Goal, LawInputError, LawOutput
from vsd.control.pinv import RCOND

OK = 0
POINT_COUNT = 1
DEPTH = 2
NO_POSE = 3
NO_GOAL_POSE = 4
TOO_FEW_POINTS = 5
NO_AREA = 6
NO_JACOBIAN = 7
NOT_FINITE = 8

#: Law ids as the kernels know them: the reference registry's order.
LAW_IDS: dict[str, int] = {name: i for i, name in enumerate(REFERENCE_LAWS)}
_ID = LAW_IDS
IBVS, IBVS_DESIRED, IBVS_MEAN = _ID["ibvs"], _ID["ibvs-desired"], _ID["ibvs-mean"]
PBVS, PBVS_OBJECT, TWO_HALF_D = _ID["pbvs"], _ID["pbvs-object"], _ID["2.5d"]
DEGUCHI, PARTITIONED, PTU = _ID["deguchi"], _ID["partitioned"], _ID["ptu"]

# goal_meta layout: (has cd_T_o, rank of L*, condition of L*, area sigma*, angle theta*)
G_HAS_POSE, G_RANK, G_COND, G_AREA, G_ANGLE = range(5)


@helper
def goal_terms(goal_xy, goal_Z, rcond):
    """(L* (2N,6), L*^+ (6,2N), meta (5,)) of a goal: everything the laws use that depends on
    the goal only (computed once per goal).  meta[G_HAS_POSE] is set by the caller."""
    gL = point_interaction_matrix(goal_xy, goal_Z)
    gLp, rank, cond = pinv_rank(gL, rcond)
    meta = np.zeros(5)
    meta[G_RANK] = rank
    meta[G_COND] = cond
    meta[G_AREA] = polygon_area(goal_xy)
    meta[G_ANGLE] = segment_angle(goal_xy, 0, 1) if goal_xy.shape[0] > 1 else 0.0
    return gL, gLp, meta


@helper
def _point_error(xy, goal_xy, e):
    n = xy.shape[0]
    if n != goal_xy.shape[0]:
        return False
    for i in range(n):
        e[2 * i] = xy[i, 0] - goal_xy[i, 0]
        e[2 * i + 1] = xy[i, 1] - goal_xy[i, 1]
    return True


@helper
def _depths_ok(Z):
    for i in range(Z.shape[0]):
        if not Z[i] > 0.0:  # also rejects NaN
            return False
    return True


@helper
def _rank_status(rank):
    return NOT_FINITE if rank < 0 else OK


@helper
def law_dispatch(law, xy, Z, c_T_o, has_pose, c_J_q, goal_xy, goal_Z, cd_T_o, gL, gLp, meta,
                 gain, rcond, v_c, qdot, e):
    """Run law number ``law`` (:data:`LAW_IDS`); returns (status, rank, cond, e_len, extra)."""
    nan = np.nan
    n_pts = xy.shape[0]
    has_goal_pose = meta[G_HAS_POSE] > 0.5
    image_law = law == IBVS or law == IBVS_DESIRED or law == IBVS_MEAN or law == PARTITIONED or law == PTU
    if image_law:
        if not _point_error(xy, goal_xy, e):
            return POINT_COUNT, 0, nan, 0, nan
        e_len = 2 * n_pts
        if law == IBVS_DESIRED:
            for j in range(6):
                acc = 0.0
                for i in range(e_len):
                    acc += gLp[j, i] * e[i]
                v_c[j] = acc * -gain
            return OK, int(meta[G_RANK]), meta[G_COND], e_len, nan
        if not _depths_ok(Z):
            return DEPTH, 0, nan, e_len, nan
        if law == PARTITIONED and n_pts < 3:
            return TOO_FEW_POINTS, 0, nan, e_len, nan
        if law == PTU and c_J_q.shape[1] == 0:
            return NO_JACOBIAN, 0, nan, e_len, nan
        L = point_interaction_matrix(xy, Z)
        if law == IBVS or law == IBVS_MEAN:
            if law == IBVS_MEAN:
                for i in range(e_len):
                    for j in range(6):
                        L[i, j] = (L[i, j] + gL[i, j]) * 0.5
            rank, cond = solve_pinv(L, e[:e_len], rcond, v_c)
            for j in range(6):
                v_c[j] *= -gain
            return _rank_status(rank), rank, cond, e_len, nan
        if law == PTU:
            n = c_J_q.shape[1]
            LJ = np.empty((e_len, n))
            for i in range(e_len):
                for j in range(n):
                    acc = 0.0
                    for k in range(6):
                        acc += L[i, k] * c_J_q[k, j]
                    LJ[i, j] = acc
            rank, cond = solve_pinv(LJ, e[:e_len], rcond, qdot)
            for j in range(n):
                qdot[j] *= -gain
            for i in range(6):
                acc = 0.0
                for j in range(n):
                    acc += c_J_q[i, j] * qdot[j]
                v_c[i] = acc
            return _rank_status(rank), rank, cond, e_len, nan
        # partitioned
        sigma = polygon_area(xy)
        if not sigma > 0.0:
            return NO_AREA, 0, nan, e_len, nan
        z_sum = 0.0
        for i in range(n_pts):
            z_sum += Z[i]
        z_mean = z_sum / n_pts
        v_z = 0.5 * gain * z_mean * math.log(meta[G_AREA] / sigma)
        w_z = gain * wrap_angle(segment_angle(xy, 0, 1) - meta[G_ANGLE])
        rhs = np.empty(e_len)
        Lxy = np.empty((e_len, 4))
        for i in range(e_len):
            rhs[i] = -gain * e[i] - L[i, 2] * v_z - L[i, 5] * w_z
            Lxy[i, 0] = L[i, 0]
            Lxy[i, 1] = L[i, 1]
            Lxy[i, 2] = L[i, 3]
            Lxy[i, 3] = L[i, 4]
        u = np.empty(4)
        rank, cond = solve_pinv(Lxy, rhs, rcond, u)
        v_c[0] = u[0]
        v_c[1] = u[1]
        v_c[2] = v_z
        v_c[3] = u[2]
        v_c[4] = u[3]
        v_c[5] = w_z
        return _rank_status(rank), rank, cond, e_len, sigma / meta[G_AREA]
    # pose-based and hybrid laws: c*_R_c, c*_t_c first
    if not has_pose:
        return NO_POSE, 0, nan, 0, nan
    if not has_goal_pose:
        return NO_GOAL_POSE, 0, nan, 0, nan
    R, t = relative_pose(c_T_o, cd_T_o)
    if law == DEGUCHI:
        if not _point_error(xy, goal_xy, e):
            return POINT_COUNT, 0, nan, 0, nan
        e_len = 2 * n_pts
        if not _depths_ok(Z):
            return DEPTH, 0, nan, e_len, nan
        L = point_interaction_matrix(xy, Z)
        e_v = np.empty(3)
        for j in range(3):  # t @ R == R^T t
            e_v[j] = t[0] * R[0, j] + t[1] * R[1, j] + t[2] * R[2, j]
        rhs = np.empty(e_len)
        Lw = np.empty((e_len, 3))
        for i in range(e_len):
            rhs[i] = e[i] - (L[i, 0] * e_v[0] + L[i, 1] * e_v[1] + L[i, 2] * e_v[2])
            Lw[i, 0] = L[i, 3]
            Lw[i, 1] = L[i, 4]
            Lw[i, 2] = L[i, 5]
        w = np.empty(3)
        rank, cond = solve_pinv(Lw, rhs, rcond, w)
        for j in range(3):
            v_c[j] = -gain * e_v[j]
            v_c[3 + j] = -gain * w[j]
        return _rank_status(rank), rank, cond, e_len, nan
    tu = thetau_from_rot(R)
    theta = math.sqrt(tu[0] * tu[0] + tu[1] * tu[1] + tu[2] * tu[2])
    if law == PBVS:
        for j in range(3):
            e[j] = t[j]
            e[3 + j] = tu[j]
            v_c[j] = -gain * (t[0] * R[0, j] + t[1] * R[1, j] + t[2] * R[2, j])
            v_c[3 + j] = -gain * tu[j]
        return OK, 6, nan, 6, theta
    if law == PBVS_OBJECT:
        tx = c_T_o[0, 3]
        ty = c_T_o[1, 3]
        tz = c_T_o[2, 3]
        cross0 = -tz * tu[1] + ty * tu[2]  # skew(c_t_o) @ tu, row by row
        cross1 = tz * tu[0] - tx * tu[2]
        cross2 = -ty * tu[0] + tx * tu[1]
        for j in range(3):
            e[j] = c_T_o[j, 3] - cd_T_o[j, 3]
            e[3 + j] = tu[j]
        v_c[0] = gain * (e[0] - cross0)
        v_c[1] = gain * (e[1] - cross1)
        v_c[2] = gain * (e[2] - cross2)
        for j in range(3):
            v_c[3 + j] = gain * -tu[j]
        return OK, 6, nan, 6, theta
    # 2.5d
    if not _depths_ok(Z):
        return DEPTH, 0, nan, 0, nan
    x = xy[0, 0]
    y = xy[0, 1]
    z0 = Z[0]
    e[0] = x - goal_xy[0, 0]
    e[1] = y - goal_xy[0, 1]
    e[2] = math.log(z0 / goal_Z[0])
    e[3] = tu[0]
    e[4] = tu[1]
    e[5] = tu[2]
    J = np.zeros((6, 6))
    xy_logz_jacobian_into(x, y, z0, J)
    thetau_jacobian_body_into(tu, J, 3, 3)
    rank, cond = solve_pinv(J, e[:6], rcond, v_c)
    for j in range(6):
        v_c[j] *= -gain
    return _rank_status(rank), rank, cond, 6, z0 / goal_Z[0]


STATUS_MESSAGES = {
    POINT_COUNT: "features have {n} points, the goal {m}",
    DEPTH: "every depth must be > 0 m",
    NO_POSE: "law {law} needs a pose estimate (features.c_T_o)",
    NO_GOAL_POSE: "law {law} needs the desired pose (goal.cd_T_o)",
    TOO_FEW_POINTS: "law partitioned needs at least 3 points",
    NO_AREA: "law partitioned: the image points span no area",
    NO_JACOBIAN: "law ptu needs the robot Jacobian in the camera frame (features.c_J_q)",
    NOT_FINITE: "law {law}: the matrix to invert is not finite",
}

_NO_POSE = np.full((4, 4), np.nan)
_NO_JACOBIAN = np.zeros((6, 0))
_GOAL_CACHE_KEY = "compiled_terms"


def goal_arrays(goal: Goal, rcond: float) -> tuple:
    """(xy*, Z*, cd_T_o, L*, L*^+, meta) for the kernels, computed once per goal and rcond
    (cached on the immutable goal)."""
    cache = goal.derived
    key = (_GOAL_CACHE_KEY, rcond)
    hit = cache.get(key)
    if hit is None:
        gxy = np.ascontiguousarray(goal.xy, dtype=float)
        gZ = np.ascontiguousarray(goal.Z, dtype=float)
        gL, gLp, meta = goal_terms(gxy, gZ, rcond)
        cd = _NO_POSE if goal.cd_T_o is None else np.ascontiguousarray(goal.cd_T_o, dtype=float)
        meta[G_HAS_POSE] = 0.0 if goal.cd_T_o is None else 1.0
        hit = cache[key] = (gxy, gZ, cd, gL, gLp, meta)
    return hit


def _make(name: str):
    law_id = LAW_IDS[name]
    reference = REFERENCE_LAWS[name]
    extra_key = {"pbvs": "theta_rad", "pbvs-object": "theta_rad", "2.5d": "rho_z",
                 "partitioned": "area_ratio"}.get(name)

    def law(features: Features, goal: Goal, gain: float, rcond: float = RCOND) -> LawOutput:
        xy = np.ascontiguousarray(features.xy, dtype=float)
        Z = np.ascontiguousarray(features.Z, dtype=float)
        c_T_o = _NO_POSE if features.c_T_o is None else np.ascontiguousarray(features.c_T_o, dtype=float)
        c_J_q = _NO_JACOBIAN if features.c_J_q is None else np.ascontiguousarray(features.c_J_q, dtype=float)
        gxy, gZ, cd, gL, gLp, meta = goal_arrays(goal, rcond)
        v_c = np.zeros(6)
        qdot = np.zeros(c_J_q.shape[1])
        e = np.zeros(max(2 * xy.shape[0], 6))
        status, rank, cond, e_len, extra = law_dispatch(
            law_id, xy, Z, c_T_o, features.c_T_o is not None, c_J_q, gxy, gZ, cd, gL, gLp, meta,
            float(gain), float(rcond), v_c, qdot, e)
        if status != OK:
            raise LawInputError(STATUS_MESSAGES[status].format(n=xy.shape[0], m=gxy.shape[0], law=name))
        info = {} if name in ("pbvs", "pbvs-object") else {"cond": float(cond)}
        if extra_key is not None:
            info[extra_key] = float(extra)
        return LawOutput(v_c=v_c, error=e[:e_len].copy(), rank=int(rank), info=info,
                         qdot=qdot if name == "ptu" else None)

    law.__name__ = law.__qualname__ = reference.__name__
    law.__doc__ = f"Compiled {name!r}: same inputs, outputs and errors as the reference.\n\n{reference.__doc__}"
    return law


#: Compiled laws by config name, with the reference signature.
LAWS = {name: _make(name) for name in REFERENCE_LAWS}
