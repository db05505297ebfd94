"""The offline closed loop: a case, a law, no realtime pacing.

Each iteration measures (ideal camera: exact projection of the target points, exact depths
and pose; or a :class:`Measurer` such as the rendered camera + tracker), evaluates the law,
applies the gain schedule (optional adaptive gain, delay-aware clamp, start-up blend) and
moves the camera.  The command is held for ``dt`` the way a velocity-controlled robot holds
a ``speedL`` twist: the camera centre moves with the linear velocity fixed in the world
(``w_p += w_R_c v dt``) and the camera turns by ``w dt`` about its own axes
(``w_R_c <- w_R_c exp([w dt]x)``).  (Holding the twist fixed in the moving camera frame
instead, i.e. the SE(3) exponential, would bend PBVS's straight line into helix pieces.)

The target frame o is the world frame w, so ``c_T_o = c_T_w``.  With a fixed camera
(``mount``, :mod:`vsd.sim.eye_to_hand`) ``w_T_c`` is still the camera relative to the target,
but the tool carrying the target moves, not the camera.  A measurement delay of d
iterations hands the law the measurement taken d iterations earlier.

Stop rules: ``converged`` (every point within ``tolerance_px`` of its goal), ``stalled``
(a command of norm < 1e-10 while not converged: nothing will change any more),
``crossed-target-plane`` (a target point at Z <= 0: the camera reached the target plane or
went through it), ``diverged`` (the camera went more than 50 times its start distance
away, or a command stopped being finite), ``law-error`` (the law rejected its input), or
``max-iterations``.  Points leaving the image are recorded, not stopped on: the ideal
camera is the course's, with an unbounded sensor.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from vsd.control.depth import DepthEstimator
from vsd.control.gains import StartupBlend, adaptive_gain, clamp_gain, error_measure
from vsd.control.laws import Features, Goal, LawInputError, get_law
from vsd.control.pinv import RCOND
from vsd.geometry.camera import in_image, pixels_to_normalized, project, transform_points
from vsd.geometry.se3 import inv, rot_from_thetau, thetau_from_rot
from vsd.sim.cases import Case

DIVERGENCE_FACTOR = 50.0
STALL_COMMAND_NORM = 1e-10


@dataclass(frozen=True)
class Measurement:
    """What a camera + tracker delivers: ``xy`` (N,2) normalized, ``Z`` (N,) [m], ``c_T_o``
    (4,4) or None, ``uv`` (N,2) [px]."""

    xy: np.ndarray
    Z: np.ndarray
    c_T_o: np.ndarray | None
    uv: np.ndarray


class Measurer(Protocol):
    """Turns the true camera pose into a measurement (None when the target is lost)."""

    def measure(self, w_T_c: np.ndarray, iteration: int) -> Measurement | None: ...


class IdealCamera:
    """Exact projection of the case's points; depths and pose exact (o = w)."""

    def __init__(self, case: Case):
        self.case = case

    def measure(self, w_T_c: np.ndarray, iteration: int) -> Measurement:
        c_T_w = inv(w_T_c)
        p_c = transform_points(c_T_w, self.case.points_w)
        Z = p_c[:, 2].copy()
        xy = p_c[:, :2] / Z[:, None]
        uv = np.column_stack([xy[:, 0] * self.case.K[0, 0] + self.case.K[0, 2],
                              xy[:, 1] * self.case.K[1, 1] + self.case.K[1, 2]])
        return Measurement(xy=xy, Z=Z, c_T_o=c_T_w, uv=uv)


@dataclass(frozen=True)
class GainSchedule:
    """``gain`` [1/s]; optional adaptive gain (lambda_0, lambda_inf, slope_0) replacing it;
    ``delay_aware``: clamp to the oscillation-free bound for period dt and the delay;
    ``startup_time_constant_s``: Mansard-Chaumette start-up blend (0 = off)."""

    gain: float
    adaptive: tuple[float, float, float] | None = None
    delay_aware: bool = False
    startup_time_constant_s: float = 0.0


@dataclass
class SimResult:
    """Per-iteration history of one run; :meth:`to_json` gives the documented JSON."""

    law: str
    case: str
    dt: float
    gain: float
    delay_iterations: int
    max_iterations: int = 0
    converged: bool = False
    stop_reason: str = "max-iterations"
    message: str = ""
    camera_positions: list = field(default_factory=list)   # (k+1) x [x, y, z] world [m]
    camera_axes: list = field(default_factory=list)        # (k+1) x 3x3 w_R_c
    feature_error_px: list = field(default_factory=list)   # (k+1) max over points [px]
    image_points: list = field(default_factory=list)       # (k+1) x N x [u, v] [px]
    command: list = field(default_factory=list)            # k x [vx, vy, vz, wx, wy, wz]
    qdot: list = field(default_factory=list)               # k x n (joint-space laws)
    task_error_norm: list = field(default_factory=list)    # k x ||e||_2
    depth: str = "true"                                    # the depths the law got (simulate)
    depth_estimates: list = field(default_factory=list)    # k x N [m] (depth = "estimate")
    rank: list = field(default_factory=list)               # k
    gain_used: list = field(default_factory=list)          # k [1/s]
    gain_clamped: bool = False
    gain_bound: float | None = None
    min_point_depth_m: float = math.inf
    max_camera_distance_m: float = 0.0
    points_left_image: bool = False
    desired_uv: list = field(default_factory=list)
    width: int = 0
    height: int = 0
    points_w: list = field(default_factory=list)
    w_T_cd: list = field(default_factory=list)
    limits: dict | None = None  # vsd sim --limits: what the daemon's limiter and envelope did
    mount: str = "hand"  # "fixed": eye-to-hand (the tool carries the target)
    tool_positions: list = field(default_factory=list)     # fixed: (k+1) x b_p_e [m]

    @property
    def iterations(self) -> int:
        return len(self.command)

    @property
    def final_feature_error_px(self) -> float:
        return self.feature_error_px[-1] if self.feature_error_px else math.inf

    def to_json(self) -> dict:
        """JSON-ready dict (non-finite numbers become null)."""
        out = {
            "law": self.law, "case": self.case, "converged": self.converged,
            "stop_reason": self.stop_reason, "message": self.message,
            "iterations": self.iterations, "dt_s": self.dt, "gain": self.gain,
            "delay_iterations": self.delay_iterations, "max_iterations": self.max_iterations,
            "final_feature_error_px": self.final_feature_error_px,
            "max_camera_distance_m": self.max_camera_distance_m,
            "min_point_depth_m": self.min_point_depth_m,
            "points_left_image": self.points_left_image,
            "min_rank": min(self.rank) if self.rank else None,
            "final_rank": self.rank[-1] if self.rank else None,
            "gain_clamped": self.gain_clamped, "gain_bound": self.gain_bound,
            "camera_positions": self.camera_positions,
            "feature_error_px": self.feature_error_px,
            "command": self.command,
            "rank": self.rank,
            "gain_used": self.gain_used,
            "task_error_norm": self.task_error_norm,
        }
        if self.qdot:
            out["qdot"] = self.qdot
        if self.depth != "true":
            out["depth"] = self.depth
            if self.depth_estimates:
                out["depth_estimates"] = self.depth_estimates
        if self.limits is not None:
            out["limits"] = self.limits
        if self.mount != "hand":
            out["mount"] = self.mount
            out["tool_positions"] = self.tool_positions
        return _finite(out)


def _finite(x):
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    return x


def _executed_twist(w_T_a: np.ndarray, w_T_b: np.ndarray, dt: float) -> np.ndarray:
    """(6,) the camera twist that moved the camera from pose a to pose b in ``dt`` as the sim
    holds one: linear velocity of the centre in frame a, rotation vector / dt in frame a."""
    R = w_T_a[:3, :3]
    v = R.T @ (w_T_b[:3, 3] - w_T_a[:3, 3]) / dt
    w = thetau_from_rot(R.T @ w_T_b[:3, :3]) / dt
    return np.concatenate([v, w])


def goal_for(case: Case) -> Goal:
    """The law's goal from the case: s* from the desired image points, Z* and cd_T_o from
    the desired pose."""
    cd_T_w = inv(case.w_T_cd)
    Z = transform_points(cd_T_w, case.points_w)[:, 2]
    return Goal(xy=pixels_to_normalized(case.K, case.desired_uv), Z=Z, cd_T_o=cd_T_w)


def _ptu_jacobian(w_T_c: np.ndarray, pan_axis_w: np.ndarray) -> np.ndarray:
    """(6,2) c_J_q of a pan-tilt head rotating about the camera centre: pan about a fixed
    world axis, tilt about the camera's own x axis; no translation."""
    J = np.zeros((6, 2))
    J[3:, 0] = w_T_c[:3, :3].T @ pan_axis_w
    J[3, 1] = 1.0
    return J


def simulate(case: Case, law_name: str, gain: float | GainSchedule | None = None,
             dt: float | None = None, max_iterations: int | None = None,
             delay_iterations: int = 0, rcond: float = RCOND, tolerance_px: float = 1.0,
             measurer: Measurer | None = None, limits=None, depth: str = "true",
             depth_smoothing: float = 0.0, goal: Goal | None = None, mount=None) -> SimResult:
    """Run ``law_name`` on ``case``; gain/dt/max_iterations default to the case's.  ``limits``:
    a :class:`vsd.sim.limits.DaemonLimits`, moving the camera as the daemon's limiter and
    envelope would (None: the law's command is held exactly).  ``depth``: the point depths the
    law gets: "true" (the measurement's), "estimate" (from the camera's own motion,
    vsd.control.depth.DepthEstimator, starting at the goal's Z*; ``depth_smoothing`` its
    filter) or "constant" (Z = Z*).  ``goal``: the law's goal (default: from the case's desired
    pose, :func:`goal_for`; teach by showing gives one from the reference image alone).
    ``mount``: None (eye-in-hand) or a :class:`vsd.sim.eye_to_hand.FixedCamera` (eye-to-hand:
    the same relative start, the tool moves the target; not with ``limits`` nor ``ptu``)."""
    if depth not in ("true", "estimate", "constant"):
        raise ValueError(f"depth must be true, estimate or constant, got {depth!r}")
    if mount is not None and (limits is not None or law_name == "ptu"):
        raise ValueError("a fixed camera (eye-to-hand) runs the camera laws without --limits "
                         "(ptu is a pan-tilt law; the daemon's limiter acts on the camera here)")
    law = get_law(law_name)
    schedule = gain if isinstance(gain, GainSchedule) else GainSchedule(
        gain=case.gain if gain is None else float(gain))
    dt = case.dt if dt is None else float(dt)
    max_iterations = case.max_iterations if max_iterations is None else int(max_iterations)
    measurer = measurer or IdealCamera(case)
    goal = goal_for(case) if goal is None else goal
    centroid = case.points_w.mean(axis=0)
    w_T_c = case.w_T_c0.copy()
    pan_axis_w = -case.w_T_c0[:3, 1]  # the camera's "up" at the start
    start_distance = float(np.linalg.norm(w_T_c[:3, 3] - centroid))
    blend = StartupBlend(schedule.startup_time_constant_s)
    blend.start(None)
    history: deque[Measurement] = deque(maxlen=delay_iterations + 1)
    estimator = DepthEstimator(goal.Z, smoothing=depth_smoothing) if depth == "estimate" else None
    executed: deque = deque(maxlen=delay_iterations + 1)  # twists held, aligned with history
    res = SimResult(law=law_name, case=case.name, dt=dt, gain=schedule.gain,
                    delay_iterations=delay_iterations, max_iterations=max_iterations,
                    desired_uv=case.desired_uv.tolist(),
                    width=case.width, height=case.height, points_w=case.points_w.tolist(),
                    w_T_cd=case.w_T_cd.tolist(), depth=depth,
                    mount="hand" if mount is None else "fixed")
    if schedule.delay_aware:
        decision = clamp_gain(schedule.gain, dt, delay_iterations * dt)
        res.gain_bound = decision.bound

    k = 0
    while True:
        # --- true state and its record
        c_T_w = inv(w_T_c)
        Z_true = transform_points(c_T_w, case.points_w)[:, 2]
        res.min_point_depth_m = min(res.min_point_depth_m, float(Z_true.min()))
        res.camera_positions.append(w_T_c[:3, 3].tolist())
        res.camera_axes.append(w_T_c[:3, :3].tolist())
        if mount is not None:
            res.tool_positions.append(mount.tool_pose(w_T_c)[:3, 3].tolist())
        res.max_camera_distance_m = max(res.max_camera_distance_m,
                                        float(np.linalg.norm(w_T_c[:3, 3] - centroid)))
        if Z_true.min() <= 0.0:
            res.stop_reason = "crossed-target-plane"
            res.message = f"a target point is at Z = {float(Z_true.min()):.3f} m (behind the camera)"
            res.feature_error_px.append(math.inf)
            res.image_points.append(res.image_points[-1] if res.image_points else [])
            res.points_left_image = True
            break
        uv_true = project(case.K, transform_points(c_T_w, case.points_w))
        err_px = float(np.linalg.norm(uv_true - case.desired_uv, axis=1).max())
        res.feature_error_px.append(err_px)
        res.image_points.append(uv_true.tolist())
        if not np.all(in_image(uv_true, case.width, case.height)):
            res.points_left_image = True
        if err_px <= tolerance_px:
            res.converged = True
            res.stop_reason = "converged"
            break
        if res.max_camera_distance_m > DIVERGENCE_FACTOR * start_distance:
            res.stop_reason = "diverged"
            res.message = f"camera more than {DIVERGENCE_FACTOR:g} x its start distance away"
            break
        if k >= max_iterations:
            break
        # --- measure (possibly delayed)
        m = measurer.measure(w_T_c, k)
        if m is None:
            res.stop_reason = "target-lost"
            res.message = "the tracker lost the target"
            break
        history.append(m)
        m = history[0]
        c_J_q = _ptu_jacobian(w_T_c, pan_axis_w) if law_name == "ptu" else None
        Z = m.Z
        if estimator is not None:
            # the twist held between the previous (delayed) measurement and this one
            Z = estimator.update(m.xy, executed[0] if len(executed) == executed.maxlen else None, dt)
            res.depth_estimates.append(Z.tolist())
        elif depth == "constant":
            Z = goal.Z
        features = Features(xy=m.xy, Z=Z, c_T_o=m.c_T_o, c_J_q=c_J_q)
        # --- gain schedule
        g = schedule.gain
        try:
            if schedule.adaptive is not None:
                probe = law(features, goal, 1.0)  # x = ||e||_inf does not depend on the gain
                g = adaptive_gain(error_measure(probe.error), *schedule.adaptive)
            if schedule.delay_aware:
                decision = clamp_gain(g, dt, delay_iterations * dt)
                g = decision.gain
                res.gain_clamped = res.gain_clamped or decision.clamped
            out = law(features, goal, g) if rcond == RCOND else law(features, goal, g, rcond=rcond)
        except LawInputError as exc:
            res.stop_reason = "law-error"
            res.message = str(exc)
            break
        v = blend.apply(out.v_c, k * dt).copy()
        res.command.append(v.tolist())
        res.rank.append(int(out.rank))
        res.gain_used.append(g)
        res.task_error_norm.append(float(np.linalg.norm(out.error)))
        if out.qdot is not None:
            res.qdot.append(out.qdot.tolist())
        if not np.all(np.isfinite(v)):
            res.stop_reason = "diverged"
            res.message = "the law's command is not finite"
            break
        if float(np.linalg.norm(out.v_c)) < STALL_COMMAND_NORM:
            res.stop_reason = "stalled"
            res.message = f"zero command away from the goal (rank {out.rank})"
            break
        # --- move: speedL-style hold of the twist for dt
        w_T_c_before = w_T_c.copy()
        if limits is not None:
            w_T_c = limits.move(w_T_c, v, dt)
        elif mount is not None:
            w_T_c = mount.move(w_T_c, v, dt)
        else:
            R = w_T_c[:3, :3]
            w_T_c[:3, 3] += (R @ v[:3]) * dt
            w_T_c[:3, :3] = R @ rot_from_thetau(v[3:] * dt)
        if estimator is not None:
            # what the robot executed, in the camera frame at the start of the step (the
            # commanded twist unless a limiter changed it; a robot reports it from its encoders)
            executed.append(_executed_twist(w_T_c_before, w_T_c, dt))
        k += 1
    if limits is not None:
        res.limits = limits.summary()
    return res
