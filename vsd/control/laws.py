"""Visual-servo control laws: pure functions from features to a camera twist.

Every law has the signature ``law(features, goal, gain) -> LawOutput`` and no hidden state.
``v_c`` is the commanded camera twist in the camera frame c (m/s, rad/s), ``e`` the task
error whose decay the law imposes (``e_dot = -gain e`` near the goal for every law here).
The registry ``LAWS`` maps config names to laws; :func:`get_law` raises a KeyError naming
the known laws.  The equations are those of the course (reference/visual-servo-course.md);
where a slide's sign or frame is ambiguous the docstring says what was derived instead.

Frames: c the current camera, c* ("cd") the desired camera, o the target object.
``R, t`` below are ``c*_R_c`` and ``c*_t_c`` (the current camera in the desired one),
computed from the pose estimate ``c_T_o`` and the goal ``cd_T_o``: ``c*_T_c = cd_T_o o_T_c``.
theta-u is always that of ``c*_R_c``.

Laws raise :class:`LawInputError` (a ValueError, one line) for inputs they cannot use (no
pose for a pose-based law, a non-positive depth, no robot Jacobian for ``ptu``); the daemon
turns that into a status and never into motion.  Hot path: np.matmul only (np.dot on small
arrays can release and re-take the GIL), few temporaries.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Callable

import numpy as np

from vsd.control.interaction import (point_interaction_matrix, polygon_area, segment_angle,
                                     wrap_angle, xy_logz_jacobian)
from vsd.control.pinv import RCOND, pinv_rank, solve_pinv
from vsd.geometry.se3 import skew, thetau_from_rot, thetau_jacobian_body


class LawInputError(ValueError):
    """The features cannot drive this law (one line saying why)."""


@dataclass(frozen=True)
class Features:
    """A measurement as the laws see it.

    ``xy``: (N,2) normalized image coordinates of the N target points, in target order.
    ``Z``: (N,) estimated depths (m).  ``c_T_o``: (4,4) estimated pose of the target in the
    camera frame, or None when no pose is available.  ``c_J_q``: (6,n) the robot Jacobian
    mapping joint velocities (rad/s) to the camera twist in the camera frame
    (``c_V_e e_J_q``), for joint-space laws (``ptu``); None otherwise.
    """

    xy: np.ndarray
    Z: np.ndarray
    c_T_o: np.ndarray | None = None
    c_J_q: np.ndarray | None = None  # (6,n) robot Jacobian in the camera frame (joint-space robots)


@dataclass(frozen=True)
class Goal:
    """The desired features: ``xy`` (N,2), ``Z`` (N,) and ``cd_T_o`` (4,4) the desired pose of
    the target in the desired camera frame c* (None when only image points are known).

    A goal is immutable, so matrices that depend on it only (L* and its pseudo-inverse) are
    computed once, on first use, and cached on the goal object.
    """

    xy: np.ndarray
    Z: np.ndarray
    cd_T_o: np.ndarray | None = None

    @cached_property
    def s(self) -> np.ndarray:
        """(2N,) the desired feature vector s* = [x1*, y1*, x2*, ...]."""
        return np.ascontiguousarray(self.xy, dtype=float).reshape(-1)

    @cached_property
    def L(self) -> np.ndarray:
        """(2N,6) L* = L(s*, Z*), the interaction matrix at the goal."""
        return point_interaction_matrix(self.xy, self.Z)

    @cached_property
    def _L_pinv_by_rcond(self) -> dict:
        return {}

    def L_pinv(self, rcond: float = RCOND) -> tuple[np.ndarray, int, float]:
        """(L*^+ (6,2N), rank, condition) for threshold ``rcond``, computed once per value."""
        cache = self._L_pinv_by_rcond
        hit = cache.get(rcond)
        if hit is None:
            hit = cache[rcond] = pinv_rank(self.L, rcond)
        return hit

    @cached_property
    def derived(self) -> dict:
        """Scratch cache for other implementations' goal-only terms (the compiled kernels')."""
        return {}

    @cached_property
    def area(self) -> float:
        """sigma*, the desired image area of the target polygon (normalized units^2)."""
        return polygon_area(self.xy)

    @cached_property
    def angle(self) -> float:
        """theta*, the desired angle of the segment from point 0 to point 1 (rad)."""
        return segment_angle(self.xy, 0, 1)


@dataclass
class LawOutput:
    """``v_c`` (6,) camera twist in the camera frame; ``error`` the task error e; ``rank`` of
    the matrix inverted; ``info`` diagnostics (floats/ints, JSON-friendly)."""

    v_c: np.ndarray
    error: np.ndarray
    rank: int
    info: dict = field(default_factory=dict)
    qdot: np.ndarray | None = None  # (n,) joint velocities, set by joint-space laws only


Law = Callable[[Features, Goal, float], LawOutput]


# --- helpers ---------------------------------------------------------------------------------

def _point_error(features: Features, goal: Goal) -> np.ndarray:
    """e = s - s* (2N,), stacked normalized coordinates."""
    xy = features.xy
    if xy.shape != goal.xy.shape:
        raise LawInputError(f"features have {xy.shape[0]} points, the goal {goal.xy.shape[0]}")
    return xy.reshape(-1) - goal.s


def _check_depths(Z: np.ndarray) -> None:
    # a Python loop over a handful of floats is cheaper than a numpy reduction
    if not all(z > 0.0 for z in Z.tolist()):  # also rejects NaN
        raise LawInputError(f"every depth must be > 0 m, got min {float(np.min(Z)):.3g}")


def _relative_pose(features: Features, goal: Goal, law: str) -> tuple[np.ndarray, np.ndarray]:
    """(c*_R_c (3,3), c*_t_c (3,)) from c_T_o and cd_T_o."""
    c_T_o = features.c_T_o
    cd_T_o = goal.cd_T_o
    if c_T_o is None:
        raise LawInputError(f"law {law} needs a pose estimate (features.c_T_o)")
    if cd_T_o is None:
        raise LawInputError(f"law {law} needs the desired pose (goal.cd_T_o)")
    # c*_T_c = cd_T_o inv(c_T_o):  R = Rd Rc^T,  t = td - R tc
    R = np.matmul(cd_T_o[:3, :3], c_T_o[:3, :3].T)
    t = cd_T_o[:3, 3] - np.matmul(R, c_T_o[:3, 3])
    return R, t


# --- image-based laws ------------------------------------------------------------------------

def ibvs(features: Features, goal: Goal, gain: float, rcond: float = RCOND) -> LawOutput:
    """Classical IBVS with the current interaction matrix: ``v_c = -lambda L^+ e``,
    ``e = s - s*`` (stacked normalized coordinates), L = L(s, Z) at the current points and
    estimated depths Z.  Near the goal ``e_dot = -lambda L L^+ e = -lambda e``."""
    e = _point_error(features, goal)
    _check_depths(features.Z)
    L = point_interaction_matrix(features.xy, features.Z)
    v, rank, cond = solve_pinv(L, e, rcond)
    v *= -gain
    return LawOutput(v_c=v, error=e, rank=rank, info={"cond": cond})


def ibvs_desired(features: Features, goal: Goal, gain: float, rcond: float = RCOND) -> LawOutput:
    """The course's fixed-gain law: ``v_c = -lambda L*^+ e`` with L* = L(s*, Z*) at the goal,
    computed once per goal (no current depth needed)."""
    e = _point_error(features, goal)
    L_pinv, rank, cond = goal.L_pinv(rcond)
    v = np.matmul(L_pinv, e)
    v *= -gain
    return LawOutput(v_c=v, error=e, rank=rank, info={"cond": cond})


def ibvs_mean(features: Features, goal: Goal, gain: float, rcond: float = RCOND) -> LawOutput:
    """The course's "ESM" law: ``v_c = -lambda ((L + L*)/2)^+ e``.  In the symmetric case
    (a 180 deg rotation about the optical axis) the columns of v_z and w_z cancel in the mean
    and the error lies outside the range of the matrix: rank 4, zero command (a stall)."""
    e = _point_error(features, goal)
    _check_depths(features.Z)
    L = point_interaction_matrix(features.xy, features.Z)
    L += goal.L
    L *= 0.5
    v, rank, cond = solve_pinv(L, e, rcond)
    v *= -gain
    return LawOutput(v_c=v, error=e, rank=rank, info={"cond": cond})


# --- position-based laws ---------------------------------------------------------------------

def pbvs(features: Features, goal: Goal, gain: float, rcond: float = RCOND) -> LawOutput:
    """PBVS on ``s = (c*_t_c, theta u)``, ``s* = 0`` (course, "position-based visual servo II").

    ``e_dot = J v`` with ``J = [[R, 0], [0, J_thetau]]``, so ``v = -lambda J^-1 e`` gives
    ``v = -lambda R^T t`` and ``w = -lambda theta u`` (since ``J_thetau theta u = theta u``).
    The camera centre moves on the straight line to the goal: ``t_dot = R v = -lambda t``.
    """
    R, t = _relative_pose(features, goal, "pbvs")
    tu = thetau_from_rot(R)
    e = np.concatenate([t, tu])
    v = np.concatenate([np.matmul(t, R), tu])  # t @ R == R^T t
    v *= -gain
    return LawOutput(v_c=v, error=e, rank=6, info={"theta_rad": float(math.sqrt(tu @ tu))})


def pbvs_object(features: Features, goal: Goal, gain: float, rcond: float = RCOND) -> LawOutput:
    """PBVS on ``s = (c_t_o, theta u)``, ``s* = (c*_t_o, 0)`` (course, "position-based I").

    ``d(c_t_o)/dt = -v + [c_t_o]x w``, so ``J = [[-I, [c_t_o]x], [0, J_thetau]]`` and
    ``v = -lambda J^-1 e`` gives ``w = -lambda theta u`` and
    ``v = lambda ((c_t_o - c*_t_o) - [c_t_o]x theta u)``.  (The slide prints the translation
    with the opposite overall sign, which would make ``e_dot = +lambda e``; the expression
    here is the one that inverts J, and the tests check ``e_dot = -lambda e``.)  The target
    origin moves on a straight line in the camera image; the camera does not.
    """
    R, _t = _relative_pose(features, goal, "pbvs-object")
    tu = thetau_from_rot(R)
    c_t_o = features.c_T_o[:3, 3]
    dt_o = c_t_o - goal.cd_T_o[:3, 3]
    e = np.concatenate([dt_o, tu])
    cross = np.matmul(skew(c_t_o), tu)  # np.cross costs ~10 us on 3-vectors
    v = np.concatenate([dt_o - cross, -tu])
    v *= gain
    return LawOutput(v_c=v, error=e, rank=6, info={"theta_rad": float(math.sqrt(tu @ tu))})


# --- hybrid laws -----------------------------------------------------------------------------

def two_half_d(features: Features, goal: Goal, gain: float, rcond: float = RCOND) -> LawOutput:
    """Malis' 2-1/2-D law on ``s = (x, y, log Z, theta u)`` of one reference point (point 0 of
    the target) with ``s* = (x*, y*, log Z*, 0)``; ``e_z = log rho_Z = log(Z/Z*)``.

    ``e_dot = J v``, ``J = [[J_v, J_w], [0, J_thetau]]`` (the course's Jacobian: J_v, J_w from
    :func:`xy_logz_jacobian` at ``Z = rho_Z Z*``; J_thetau of c*_R_c for the camera's own w),
    ``v = -lambda J^+ e`` (J is invertible away from Z = 0 and theta = 2 pi).  theta u and
    rho_Z come from the pose here; a homography gives the same quantities
    (``rho_Z = det(H) n*^T m* / n^T m``) for a planar target.
    """
    R, _t = _relative_pose(features, goal, "2.5d")
    _check_depths(features.Z)
    tu = thetau_from_rot(R)
    x, y = float(features.xy[0, 0]), float(features.xy[0, 1])
    Z = float(features.Z[0])
    e = np.array([x - goal.xy[0, 0], y - goal.xy[0, 1], math.log(Z / goal.Z[0]), tu[0], tu[1], tu[2]])
    J = np.zeros((6, 6))
    J[:3] = xy_logz_jacobian(x, y, Z)
    J[3:, 3:] = thetau_jacobian_body(tu)
    v, rank, cond = solve_pinv(J, e, rcond)
    v *= -gain
    return LawOutput(v_c=v, error=e, rank=rank, info={"cond": cond, "rho_z": Z / float(goal.Z[0])})


def deguchi(features: Features, goal: Goal, gain: float, rcond: float = RCOND) -> LawOutput:
    """The course's Deguchi hybrid: translation from the homography, rotation from the image.

    ``e_v = d*^ R^T t / d*`` (t/d* is what the homography of the target plane yields; with a
    pose estimate d*^ t/d* = t, so ``e_v = R^T t = c_R_c* c*_t_c``), then the rotation that
    makes the image error decay given that translation:
    ``e_w = J_w^+ (e - J_v e_v)`` with ``[J_v | J_w] = L(s, Z)``, and ``v = -lambda [e_v, e_w]``
    (so ``s_dot = J_v v + J_w w = -lambda e`` whenever J_w J_w^+ covers it).  The rank
    reported is that of J_w; in the symmetric case the error is orthogonal to J_w's range
    (it needs no rotation about x or y and is "blind" to the one about z), so w = 0.
    """
    R, t = _relative_pose(features, goal, "deguchi")
    e = _point_error(features, goal)
    _check_depths(features.Z)
    L = point_interaction_matrix(features.xy, features.Z)
    e_v = np.matmul(t, R)
    w, rank, cond = solve_pinv(L[:, 3:], e - np.matmul(L[:, :3], e_v), rcond)
    v = np.concatenate([e_v, w])
    v *= -gain
    return LawOutput(v_c=v, error=e, rank=rank, info={"cond": cond})


_XY_COLUMNS = np.array([0, 1, 3, 4])


def partitioned(features: Features, goal: Goal, gain: float, rcond: float = RCOND) -> LawOutput:
    """Corke & Hutchinson's partitioned law (the course's "PKSH"): v_z from the image area,
    w_z from a segment angle, the other four through J_xy^+.

    ``sigma`` is the area of the polygon through the points (target order), ``theta`` the
    angle of the segment from point 0 to point 1.  For a fronto-parallel target
    ``d(log sigma)/dt = 2 v_z / Z`` and ``theta_dot = -w_z``, so
    ``v_z = lambda Zbar log(sqrt(sigma*) / sqrt(sigma))`` (Zbar the mean depth) and
    ``w_z = lambda wrap(theta - theta*)`` make both decay at rate lambda.  The slide writes
    ``e_tz = -gamma_T (sigma - sigma*)``, the same to first order near the goal; the log of
    sqrt(area) is Corke & Hutchinson's own choice and stays sane far away, where the area of
    an oblique view is tiny (the linear form drove the camera through the target plane in
    4 iterations on the general case).  The slide's minus sign on e_wz is for an image y
    axis pointing up; ours points down.  Then
    ``u_z = (v_z, w_z)`` and ``u_xy = J_xy^+ (-lambda e - J_z u_z)`` where J_xy, J_z are
    columns (1,2,4,5) and (3,6) of L(s, Z).  Needs >= 3 points.
    """
    e = _point_error(features, goal)
    _check_depths(features.Z)
    xy = features.xy
    if xy.shape[0] < 3:
        raise LawInputError("law partitioned needs at least 3 points")
    L = point_interaction_matrix(xy, features.Z)
    sigma = polygon_area(xy)
    if not sigma > 0.0:
        raise LawInputError("law partitioned: the image points span no area")
    z_mean = float(features.Z.mean())
    v_z = 0.5 * gain * z_mean * math.log(goal.area / sigma)
    w_z = gain * wrap_angle(segment_angle(xy, 0, 1) - goal.angle)
    rhs = -gain * e - L[:, 2] * v_z - L[:, 5] * w_z
    u_xy, rank, cond = solve_pinv(L[:, _XY_COLUMNS], rhs, rcond)
    v = np.array([u_xy[0], u_xy[1], v_z, u_xy[2], u_xy[3], w_z])
    return LawOutput(v_c=v, error=e, rank=rank, info={"cond": cond, "area_ratio": sigma / goal.area})


# --- joint-space law -------------------------------------------------------------------------

def ptu(features: Features, goal: Goal, gain: float, rcond: float = RCOND) -> LawOutput:
    """Joint-space IBVS for a pan-tilt unit (any n-joint robot): ``qdot = -lambda (L c_J_q)^+ e``
    with ``c_J_q = c_V_e e_J_q`` (6,n) from ``features.c_J_q``; returns ``qdot`` (n,) (rad/s)
    and the camera twist it produces, ``v_c = c_J_q qdot``.  With 2 joints only the image
    motion the unit can make is servoed (least squares over all points)."""
    e = _point_error(features, goal)
    _check_depths(features.Z)
    c_J_q = features.c_J_q
    if c_J_q is None:
        raise LawInputError("law ptu needs the robot Jacobian in the camera frame (features.c_J_q)")
    L = point_interaction_matrix(features.xy, features.Z)
    qdot, rank, cond = solve_pinv(np.matmul(L, c_J_q), e, rcond)
    qdot *= -gain
    return LawOutput(v_c=np.matmul(c_J_q, qdot), error=e, rank=rank, info={"cond": cond}, qdot=qdot)


LAWS: dict[str, Law] = {
    "ibvs": ibvs,
    "ibvs-desired": ibvs_desired,
    "ibvs-mean": ibvs_mean,
    "pbvs": pbvs,
    "pbvs-object": pbvs_object,
    "2.5d": two_half_d,
    "deguchi": deguchi,
    "partitioned": partitioned,
    "ptu": ptu,
}

#: The laws that drive a free 6-DOF camera (everything but the joint-space ``ptu``).
CAMERA_LAWS: tuple[str, ...] = tuple(n for n in LAWS if n != "ptu")

#: Laws that need a pose estimate (features.c_T_o and goal.cd_T_o).
POSE_LAWS: frozenset[str] = frozenset({"pbvs", "pbvs-object", "2.5d", "deguchi"})


def get_law(name: str) -> Law:
    """The law registered as ``name``; KeyError naming the known laws otherwise."""
    try:
        return LAWS[name]
    except KeyError:
        raise KeyError(f"unknown law {name!r} (known: {', '.join(sorted(LAWS))})") from None
