"""Tracking a moving target offline: the daemon's control step on a simulated robot, simulated time.

One run wires what ``vsd run`` wires in the control process, without threads or realtime pacing:
the config's simulated robot driver (``sim-arm`` or ``sim-ptu``) on a :class:`FakeClock`, and the
daemon's :class:`~vsd.runtime.controller.ServoController` (numpy step), one step per control
period.  The camera is a model, not the renderer: every ``1/fps`` it projects the target's
points from the camera pose at that control tick, adds Gaussian pixel noise (and, if asked, a
whole-frame outlier), estimates the pose by PnP (OpenCV IPPE, as the dots tracker does) and
hands the measurement over ``latency_s`` later, stamped with its capture time.

The target moves in the base frame (:class:`TargetMotion`): ``circle`` in its own plane
(radius, period), ``line`` along its own x axis (a conveyor, speed), ``step`` (a jump along x at
``step_at_s``), ``random-walk`` (the velocity integrates white acceleration noise, seeded).

Observers (``observer``): ``none`` (no target-motion estimate), ``lowpass`` (today's low-pass
velocity estimate + feed-forward, ``control.target_motion = "estimate"``) and ``kalman``
(vsd/control/observer.py); ``lq`` turns on the LQ servo (vsd/control/lq.py).

The error is the true one: the target's points projected from the true camera pose at each
control tick against the goal's, max over points (px), as the daemon's ``feature_error_px``;
for the pan-tilt unit, which can only centre the target (its scale and perspective change as it
moves and no pan or tilt undoes that), the distance of the points' centroid from the goal's.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field

import cv2
import numpy as np

from vsd.config import default_config_text, merge, parse_config
from vsd.geometry.camera import in_image, project, transform_points
from vsd.geometry.se3 import hom, inv
from vsd.interfaces import RobotCommand
from vsd.vision.measurement import Measurement

MOTIONS = ("none", "circle", "line", "step", "random-walk")
OBSERVERS = ("none", "lowpass", "kalman")
ROBOTS = ("arm", "ptu")
TARGET_MOTION_KEY = {"none": "none", "lowpass": "estimate", "kalman": "kalman"}


@dataclass(frozen=True)
class TargetMotion:
    """The target's displacement in the base frame, ``offset_b(t_s)`` (3,) m, along the target's
    own axes ``b_R_o`` (circle in its plane, line and step along its x axis).  ``speed_mps``:
    line speed, or the random walk's velocity scale; ``radius_m``/``period_s``: the circle;
    ``step_m``/``step_at_s``: the step."""

    kind: str = "none"
    speed_mps: float = 0.1
    radius_m: float = 0.03
    period_s: float = 2.0
    step_m: float = 0.02
    step_at_s: float = 1.0
    seed: int = 0

    def __post_init__(self):
        if self.kind not in MOTIONS:
            raise ValueError(f"unknown target motion {self.kind!r} (known: {', '.join(MOTIONS)})")

    def local_offset(self, t_s: float) -> np.ndarray:
        """(3,) displacement in the target's own frame at ``t_s`` (s since the start)."""
        k = self.kind
        if k == "circle":
            ph = 2.0 * math.pi * t_s / self.period_s
            return np.array([self.radius_m * (math.cos(ph) - 1.0), self.radius_m * math.sin(ph), 0.0])
        if k == "line":
            return np.array([self.speed_mps * t_s, 0.0, 0.0])
        if k == "step":
            return np.array([self.step_m if t_s >= self.step_at_s else 0.0, 0.0, 0.0])
        if k == "random-walk":
            return self._walk(t_s)
        return np.zeros(3)

    def _walk(self, t_s: float) -> np.ndarray:
        # velocity random walk on a 10 ms grid (120 s), clipped to +-speed per axis, deterministic
        # in the seed; built once per instance and cached on it
        path = self.__dict__.get("_path")
        if path is None:
            rng = np.random.default_rng(self.seed)
            n = 100 * 120  # 120 s
            acc = rng.normal(0.0, 3.0 * self.speed_mps, size=(n, 2))  # m/s^2 per 10 ms sample
            v = np.cumsum(acc * 0.01, axis=0)
            v = np.clip(v, -self.speed_mps, self.speed_mps)
            p = np.vstack([np.zeros((1, 2)), np.cumsum(v * 0.01, axis=0)])
            object.__setattr__(self, "_path", p)
            path = p
        i = min(max(t_s, 0.0) * 100.0, len(path) - 1.001)
        j = int(i)
        xy = path[j] + (i - j) * (path[j + 1] - path[j])
        return np.array([xy[0], xy[1], 0.0])


@dataclass(frozen=True)
class CameraModel:
    """``fps``; ``latency_s`` from capture to the measurement reaching the control step;
    ``pixel_noise_px`` (1 sigma, each coordinate); ``outlier_every`` (0: none): every n-th frame
    is shifted by ``outlier_px`` along the image's u axis (a wrong detection); ``seed``."""

    fps: float = 30.0
    latency_s: float = 0.05
    pixel_noise_px: float = 0.5
    outlier_every: int = 0
    outlier_px: float = 10.0
    seed: int = 0


@dataclass
class TrackingResult:
    """Per control tick: ``t_s``, ``error_px`` (true, max over points), ``tool_m`` (3,) tool
    position; and the summary of :meth:`summary`."""

    robot: str
    motion: str
    observer: str
    lq: bool
    t_s: list = field(default_factory=list)
    error_px: list = field(default_factory=list)
    tool_m: list = field(default_factory=list)
    frames: int = 0
    frames_lost: int = 0  # frames with a point outside the image or behind the camera
    lost_cycles: int = 0  # control cycles in target_lost after the first measurement
    rejected: int = 0  # measurements the observer's gate rejected
    restarts: int = 0
    outlier_s: list = field(default_factory=list)  # capture times of the outlier frames

    def summary(self, steady_from_s: float, lock_px: float) -> dict:
        """Steady-state RMS and max error (t >= ``steady_from_s``), time to lock (first time
        after which the error stays <= ``lock_px``; None if it never does) and the counters."""
        t = np.asarray(self.t_s)
        e = np.asarray(self.error_px)
        ss = e[t >= steady_from_s]
        above = np.nonzero(~(e <= lock_px))[0]
        if above.size == 0:
            lock = 0.0
        elif above[-1] + 1 < e.size:
            lock = float(t[above[-1] + 1])
        else:
            lock = None
        return {"robot": self.robot, "motion": self.motion, "observer": self.observer, "lq": self.lq,
                "rms_px": float(np.sqrt(np.mean(ss * ss))) if ss.size else None,
                "max_px": float(ss.max()) if ss.size else None,
                "time_to_lock_s": lock, "frames": self.frames, "frames_lost": self.frames_lost,
                "lost_cycles": self.lost_cycles, "target_lost": self.frames_lost > 0 or self.lost_cycles > 0,
                "rejected": self.rejected, "restarts": self.restarts}


def outlier_response_mm(clean: TrackingResult, bad: TrackingResult, window_s: float = 0.5) -> float:
    """How far each outlier frame moves the tool: the same run with (``bad``) and without
    (``clean``) outliers, same noise; for each outlier the largest change of their tool-position
    difference within ``window_s`` after its capture (mm), the largest over the outliers.  Per
    window, not the whole difference: the 4-point IBVS loop has a weakly restored orbit about the
    target, so two runs that differ by any frame drift apart slowly whatever that frame was."""
    t = np.asarray(bad.t_s)
    d = np.subtract(bad.tool_m, clean.tool_m)
    worst = 0.0
    for t_o in bad.outlier_s:
        i0 = int(np.searchsorted(t, t_o))
        i1 = int(np.searchsorted(t, t_o + window_s, side="right"))
        worst = max(worst, float(np.max(np.linalg.norm(d[i0:i1] - d[i0], axis=1))))
    return 1000.0 * worst


def config_for(robot: str, observer: str, lq: bool, overrides: dict | None = None):
    """The validated Config of a tracking run: the embedded default (sim-arm, 500 Hz) or, for
    ``ptu``, configs/ptu-emulated.toml with its driver replaced by ``sim-ptu`` (same geometry);
    the robot starts at the goal on the target's start pose."""
    if robot not in ROBOTS:
        raise ValueError(f"unknown robot {robot!r} (known: {', '.join(ROBOTS)})")
    if observer not in OBSERVERS:
        raise ValueError(f"unknown observer {observer!r} (known: {', '.join(OBSERVERS)})")
    if robot == "arm":
        data = tomllib.loads(default_config_text())
    else:
        from vsd.shipped import resolve_config

        with open(resolve_config("ptu-emulated.toml"), "rb") as f:
            data = tomllib.load(f)
        opts = data["robot"]["options"]
        data["robot"]["driver"] = "sim-ptu"
        data["robot"]["options"] = {"tilt_offset_m": opts["tilt_offset_m"],
                                    "position_limits_deg": opts["position_limits_deg"]}
        data["sim"]["target_motion"] = "none"
    data = merge(data, {"control": {"target_motion": TARGET_MOTION_KEY[observer], "lq": {"enabled": lq}},
                        "vision": {"process": False}})
    if overrides:
        data = merge(data, overrides)
    cfg = parse_config(data, f"<tracking {robot}>")
    if robot == "arm":  # start at the goal: b_T_e0 = b_T_o cd_T_o^-1 c_T_e
        b_T_o = inv(cfg.sim.w_T_b) @ cfg.sim.w_T_o
        b_T_e0 = b_T_o @ inv(cfg.goal.cd_T_o) @ inv(cfg.robot.e_T_c)
        data = merge(data, {"sim": {"b_T_e0": np.round(b_T_e0, 12).tolist()}})
        cfg = parse_config(data, f"<tracking {robot}>")
    return cfg


def _pnp(points_o: np.ndarray, uv: np.ndarray, K: np.ndarray) -> np.ndarray | None:
    ok, rvec, tvec = cv2.solvePnP(points_o.astype(np.float64), uv.astype(np.float64), K, None,
                                  flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        return None
    R, _ = cv2.Rodrigues(rvec)
    return hom(R, tvec.reshape(3))


def run_tracking(robot: str = "arm", motion: TargetMotion | None = None, observer: str = "kalman",
                 lq: bool = False, camera: CameraModel | None = None, duration_s: float = 8.0,
                 overrides: dict | None = None) -> TrackingResult:
    """One run (module docstring); deterministic for given arguments."""
    from vsd.registry import DriverContext, robot_driver_class
    from vsd.runtime.clock import FakeClock
    from vsd.runtime.controller import ServoController

    motion = motion or TargetMotion()
    camera = camera or CameraModel()
    cfg = config_for(robot, observer, lq, overrides)
    clock = FakeClock(start_ns=0)
    drv = robot_driver_class(cfg.robot.driver).from_config(cfg.robot.options,
                                                          DriverContext("robot.options", clock.now_ns, cfg))
    drv.open()
    try:
        joint = drv.info.command_space == "joint_velocity"
        ctrl = ServoController(cfg, drv.info, jacobian=drv.jacobian if joint else None, kernels="numpy")
        return _loop(cfg, drv, ctrl, clock, robot, motion, observer, lq, camera, duration_s)
    finally:
        drv.close()


def _loop(cfg, drv, ctrl, clock, robot, motion, observer, lq, camera, duration_s) -> TrackingResult:
    rng = np.random.default_rng(camera.seed)
    K, points_o, e_T_c = cfg.camera.K, cfg.target.points, cfg.robot.e_T_c
    width, height = cfg.camera.width, cfg.camera.height
    b_T_o0 = inv(cfg.sim.w_T_b) @ cfg.sim.w_T_o
    b_R_o = b_T_o0[:3, :3]
    period = 1.0 / cfg.robot.rate_hz
    kind = drv.info.command_space
    centring = drv.info.kind == "ptu"  # 2 joints can only centre the target: the centroid's error
    res = TrackingResult(robot=robot, motion=motion.kind, observer=observer, lq=lq)
    pending: list[Measurement] = []  # captured, not yet delivered (latency)
    latest: Measurement | None = None
    next_frame_s = 0.0
    seq = 0
    n = int(round(duration_s / period))
    for k in range(n + 1):
        t = k * period
        clock.advance_ns(int(round(t * 1e9)) - clock.now_ns())
        state = drv.read_state()
        b_T_o = b_T_o0.copy()
        b_T_o[:3, 3] += b_R_o @ motion.local_offset(t)
        c_T_o = inv(state.b_T_e @ e_T_c) @ b_T_o
        p_c = transform_points(c_T_o, points_o)
        uv_true = project(K, p_c) if np.all(p_c[:, 2] > 1e-6) else None
        res.t_s.append(t)
        res.tool_m.append(state.b_T_e[:3, 3].tolist())
        if uv_true is None:
            res.error_px.append(math.inf)
        elif centring:
            res.error_px.append(float(np.linalg.norm(uv_true.mean(axis=0) - ctrl.goal_px.mean(axis=0))))
        else:
            res.error_px.append(float(np.sqrt(np.max(np.sum((uv_true - ctrl.goal_px) ** 2, axis=1)))))
        if t + 1e-12 >= next_frame_s:  # a frame exposed at this tick
            next_frame_s += 1.0 / camera.fps
            res.frames += 1
            seq += 1
            visible = uv_true is not None and bool(np.all(in_image(uv_true, width, height)))
            m = None
            if visible:
                uv = uv_true + rng.normal(0.0, camera.pixel_noise_px, uv_true.shape)
                if camera.outlier_every and seq % camera.outlier_every == 0:
                    uv[:, 0] += camera.outlier_px
                    res.outlier_s.append(t)
                T = _pnp(points_o, uv, K)
                if T is not None:
                    Z = transform_points(T, points_o)[:, 2]
                    m = Measurement(valid=True, seq=seq, capture_s=t, done_s=t + camera.latency_s,
                                    points_px=uv, Z=Z, c_T_o=T)
            if m is None:
                res.frames_lost += 1
                m = Measurement(valid=False, seq=seq, capture_s=t, done_s=t + camera.latency_s,
                                points_px=np.zeros((len(points_o), 2)), Z=np.zeros(len(points_o)), c_T_o=None)
            pending.append(m)
        while pending and pending[0].done_s <= t + 1e-12:
            latest = pending.pop(0)
        cmd = ctrl.step(t, state, latest)
        if latest is not None and ctrl.status.mode == "target_lost":
            res.lost_cycles += 1
        drv.write_command(RobotCommand(kind, np.array(cmd, dtype=float)))
    if ctrl.observer is not None:
        res.rejected, res.restarts = ctrl.observer.rejected, ctrl.observer.restarts
    return res
