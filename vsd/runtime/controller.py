"""The control step: latest measurement + robot state -> limited robot command.  No I/O.

One :meth:`ServoController.step` per control cycle (ros2_control's update, ruckig's one
update per cycle).  In order:

1. apply setpoint changes queued by other threads (a deque: appends are atomic, so the
   control thread never takes a lock another thread could hold);
2. freshness: a measurement older than ``target_lost_timeout_s`` (camera stalled, target
   lost or hidden) means no servoing: the target velocity becomes zero and ruckig brings the
   robot to rest within its acceleration and jerk limits;
3. latency compensation: the measured points are moved from the frame's capture time to now
   with the robot's own motion since then (pose history), so the law runs on current
   features every cycle, not on a 30 Hz staircase;
   With ``target_motion = "estimate"`` the target's own (translational) velocity in the base
   frame is estimated from successive poses (camera pose at capture x PnP), low-pass filtered,
   used in that prediction and fed forward (the ``- L^+ de/dt`` term of the tracking law), so
   a moving target is followed without the lag v/lambda of a pure proportional law;
4. the law gives the camera twist v_c; start-up continuity (Mansard & Chaumette) subtracts
   the jump at (re)start decaying with ``startup_time_constant_s``;
5. v_c -> robot command space through the hand-eye pose (TCP twist in the base frame, or joint
   velocities through the robot Jacobian), then the ruckig limiter.
"""

from __future__ import annotations

import itertools
import threading
from collections import deque
from dataclasses import dataclass

import numpy as np

from vsd.control.gains import StartupBlend, adaptive_gain, clamp_gain, delay_periods, error_measure
from vsd.control.interaction import point_interaction_matrix
from vsd.control.kernels.codes import COMMAND as STEP_COMMAND
from vsd.control.kernels.codes import NOT_FINITE as STEP_NOT_FINITE
from vsd.control.kernels.prepare import load_servo_command
from vsd.control.laws import Features, Goal, get_law
from vsd.control.limiter import VelocityLimiter
from vsd.control.joint_limit_task import JointLimitTask
from vsd.control.mount import Mount
from vsd.control.lq import design as lq_design
from vsd.control.observer import TargetObserver, covariance_in_base, pose_covariance_from_pixels
from vsd.control.pinv import pinv_rank
from vsd.control.safety import SafetyGuard
from vsd.geometry.camera import pixels_to_normalized, project, transform_points
from vsd.geometry.se3 import inv, twist_transform
from vsd.interfaces import RobotInfo, RobotState
from vsd.vision.measurement import Measurement

PENDING_CAPACITY = 64  # setpoint changes waiting for one cycle (a few per cycle in a flood)
REQUEST_KINDS = ("stop", "disable", "enable")


@dataclass
class StepStatus:
    """What the last step did (read by telemetry; plain values).  ``mode`` is one of
    :data:`vsd.modes.SERVO_MODES`."""

    mode: str = "disabled"
    feature_error_px: float = float("nan")
    measurement_age_s: float = float("nan")
    gain: float = 0.0
    gain_bound: float = float("inf")
    gain_clamped: bool = False
    rank: int = 0
    limits_hit: bool = False
    limits_reason: int = 0  # bit mask of vsd.control.envelope.REASON_BITS: what limited the command


class PoseHistory:
    """The last ``capacity`` end-effector poses with their times (s), preallocated."""

    def __init__(self, capacity: int = 1024):
        self.t = np.full(capacity, -np.inf)
        self.T = np.zeros((capacity, 4, 4))
        self.n = 0
        self.capacity = capacity

    def push(self, t_s: float, b_T_e: np.ndarray) -> None:
        i = self.n % self.capacity
        self.t[i] = t_s
        self.T[i] = b_T_e
        self.n += 1

    def covers(self, t_s: float) -> bool:
        """True when :meth:`at` finds a pose for ``t_s`` (times are pushed in order)."""
        n = min(self.n, self.capacity)
        return n > 0 and t_s >= self.t[(self.n - n) % self.capacity]

    def at(self, t_s: float) -> np.ndarray | None:
        """The newest pose recorded at or before ``t_s`` (None if older than the history).

        Poses arrive once per control period, so the index is guessed from the time and then
        corrected by a step or two (no scan over the whole history on the hot path)."""
        n = min(self.n, self.capacity)
        if n == 0:
            return None
        newest = (self.n - 1) % self.capacity
        t, cap = self.t, self.capacity
        t_new = t[newest]
        if t_s >= t_new:
            return self.T[newest]
        if n > 1:
            period = (t_new - t[(newest - 1) % cap])
            k = int((t_new - t_s) / period) if period > 0 else 0
        else:
            k = 0
        k = min(max(k, 0), n - 1)
        while k > 0 and t[(newest - k + 1) % cap] <= t_s:  # guessed too far back
            k -= 1
        while k < n and t[(newest - k) % cap] > t_s:  # not far enough back
            k += 1
        return None if k >= n else self.T[(newest - k) % cap]


class ServoController:
    def __init__(self, cfg, info: RobotInfo, jacobian=None, kernels: str = "auto",
                 load_in_background: bool = False):
        """``cfg``: validated Config; ``info``: the robot's RobotInfo; ``jacobian``: for
        joint-velocity robots, a callable q -> (6,n) e_J_q; ``kernels``: "compiled" (the
        fused numba step), "numpy" (the reference) or "auto" (compiled when its cache is warm,
        see :mod:`vsd.control.kernels.prepare`).  Loaded here, never on the control thread;
        ``load_in_background``: in a helper thread instead, while the caller starts other
        things; the numpy step runs until :meth:`finish_loading` (call it before the control
        thread starts)."""
        self.cfg = cfg
        self.info = info
        self.jacobian = jacobian
        self.K = cfg.camera.K
        self.points_o = cfg.target.points
        self.e_T_c = cfg.robot.e_T_c
        self.c_T_e = inv(cfg.robot.e_T_c)
        self.e_V_c = twist_transform(cfg.robot.e_T_c)
        self.c_V_e = twist_transform(self.c_T_e)
        # robot.camera_mount: "fixed" (eye-to-hand) maps the law's twist with the current b_T_e
        # (vsd/control/mount.py), on the numpy step (the compiled kernel knows the hand only)
        self.mount = Mount.from_config(cfg.robot)
        if self.mount.fixed:
            kernels = "numpy"
        # [control.joint_limit_avoidance]: the null-space secondary task (twist robots, numpy step)
        self.joint_task = (JointLimitTask(cfg, self.mount)
                           if cfg.control.joint_limit_avoidance is not None and info.command_space == "twist" else None)
        if self.joint_task is not None:
            kernels = "numpy"
        self.law_name = cfg.control.law
        self.law = get_law(cfg.control.law)
        self.gain = cfg.control.gain
        self.adaptive = cfg.control.adaptive_gain
        self.timeout_s = cfg.control.target_lost_timeout_s
        self.convergence_px = cfg.control.convergence_px
        self.hold_s = cfg.control.convergence_hold_s
        self.set_goal_pose(cfg.goal.cd_T_o)
        lim = cfg.robot.limits
        n = lim.velocity.size
        self.n_axes = n
        self.hard_limits = (np.minimum(lim.velocity, info.max_velocity),
                            np.minimum(lim.acceleration, info.max_acceleration),
                            np.minimum(lim.jerk, info.max_jerk))
        self.limiter = VelocityLimiter(n, 1.0 / cfg.robot.rate_hz, *self.hard_limits)
        # () -> s on the step's clock: when a command computed now takes effect on the robot
        # (set by the daemon; None: at ``now_s``).  The limiter's steps are real intervals of it.
        self.command_time_s = None
        # the robot state's stamp_ns of now_s = 0 (the daemon's t0_ns; 0 in a replay): the
        # reading's age each cycle, for the safety guard.  None: readings taken as fresh.
        self.state_t0_ns: int | None = None
        # Setpoint changes waiting for the next cycle.  Bounded by submit() refusing (never by
        # dropping what was accepted); stop/disable/enable are sequence-numbered requests.
        self.pending: deque = deque()
        self.pending_capacity = PENDING_CAPACITY
        self._request_seq = itertools.count(1)
        self._requests = dict.fromkeys(REQUEST_KINDS, 0)
        self._requests_seen = dict.fromkeys(REQUEST_KINDS, 0)
        self.history = PoseHistory()
        self.enabled = True
        self.stopped = False
        self.resting = False  # set when the daemon is shutting down
        self.status = StepStatus()
        self.converged_since_s: float | None = None
        self.first_converged_s: float | None = None
        self._servoing = False
        # servoed since the start or the last enable: without a target, "target_lost" if so,
        # else "armed" (enabled, waiting for the target: lagadic/visp#1109)
        self._engaged = False
        self.blend = StartupBlend(cfg.control.startup_time_constant_s, n)
        # [safety]: envelope, joint margins, singularity guard around the limiter (issue 13)
        self.safety = SafetyGuard(cfg, info, 1.0 / cfg.robot.rate_hz) if cfg.safety.active else None
        self.delay_aware = cfg.control.delay_aware
        self.predict = cfg.control.predict
        self.rcond = cfg.control.rcond
        self.period_s = 1.0 / cfg.robot.rate_hz
        self._delay_s = 0.0  # filtered effective feedback delay (s), for the gain bound
        self._error_x = 0.0  # ||e||_inf of the previous cycle's law error (adaptive gain)
        self._last_meas: Measurement | None = None
        self._target = [0.0] * n  # the limiter's input this cycle (floats)
        self._rest = [0.0] * n
        # "kalman": the target observer (vsd/control/observer.py) replaces the low-pass estimate;
        # the law runs on the features of its pose predicted to now (gated outliers never reach it)
        self.estimate_target = cfg.control.target_motion in ("estimate", "kalman")
        self.observer = (TargetObserver(cfg.control.observer.params())
                         if cfg.control.target_motion == "kalman" else None)
        self._pixel_noise_px = cfg.control.observer.pixel_noise_px
        # [control.lq]: LQ gains per delay (vsd/control/lq.py); the in-flight terms run on the
        # numpy step only (the compiled kernel has none)
        self.lq = cfg.control.lq if cfg.control.lq.enabled else None
        self._lq_designs = ({d: lq_design(self.period_s, d, self.lq.q_error, self.lq.r_command)
                             for d in range(3)} if self.lq is not None else {})
        self._lq_in_flight: list = []
        self._lq_design = None  # the design of this cycle's delay (set by _lq_gain)
        if self.lq is not None:
            kernels = "numpy"
        self.target_filter_s = cfg.control.target_velocity_filter_s
        self.v_target_b = np.zeros(3)  # estimated target velocity, base frame (m/s)
        self._target_prev: tuple[float, np.ndarray] | None = None  # (capture_s, b_p_o)
        self._target_seen_s = -1.0
        self._gain_key = None  # (requested gain, delay in periods) of the cached decision
        self._gain_decision = None
        self._servo_kernel = None
        self._goal_packed = (None, None, None)  # (goal, rcond, pack) of _goal_pack
        self._blend_factor: float | None = None  # this cycle's blend, applied in the compiled step
        self.kernels = "numpy"
        self._command = np.zeros(n)  # the compiled step's output buffer (reused)
        self._kernel_loader: threading.Thread | None = None
        self._loaded: list = []
        if load_in_background:
            # The thread holds only the result list, not the controller: a start that fails
            # while it loads must be able to free the controller (and its ruckig objects) at once.
            loaded = self._loaded
            self._kernel_loader = threading.Thread(target=lambda: loaded.append(_load_kernels(kernels)),
                                                   name="vsd-kernel-load", daemon=True)
            self._kernel_loader.start()
        else:
            self._use(_load_kernels(kernels))

    def _use(self, loaded) -> None:
        if isinstance(loaded, Exception):
            raise loaded
        if loaded is None:
            return
        kernel, kstep, law_ids = loaded
        self._law_ids, self._kstep = law_ids, kstep
        self._consts = kstep.pack_consts(self.K, self.c_T_e, self.e_T_c, self.e_V_c, self.c_V_e)
        self._twist = self.info.command_space == "twist"
        # the flags fixed for the run (the pose and the prediction are decided per cycle)
        self._flags = (kstep.ESTIMATE if self.estimate_target else 0) | (kstep.TWIST if self._twist else 0)
        self._servo_kernel = kernel
        if self.safety is not None:
            self.safety.use_compiled()  # its kernels load with the step's (vsd/control/kernels/guard.py)
        self.kernels = "compiled"

    def finish_loading(self, timeout_s: float | None = None) -> str:
        """Wait for a background kernel load and switch to its result; returns ``kernels``."""
        t = self._kernel_loader
        if t is not None:
            t.join(timeout_s)
            if t.is_alive():
                return self.kernels  # still loading: stays on numpy (never switches later)
            self._kernel_loader = None
            self._use(self._loaded[0] if self._loaded else None)
        return self.kernels

    # -- goal -----------------------------------------------------------------------------
    def set_goal_pose(self, cd_T_o: np.ndarray) -> None:
        p_cd = transform_points(cd_T_o, self.points_o)
        self.goal_px = project(self.K, p_cd)
        self.goal = Goal(xy=pixels_to_normalized(self.K, self.goal_px), Z=p_cd[:, 2].copy(), cd_T_o=cd_T_o)
        self._goal_changed = True

    def set_goal_pixels(self, points_px: np.ndarray, Z: np.ndarray | None = None,
                        cd_T_o: np.ndarray | None = None) -> None:
        Z = self.goal.Z if Z is None else Z
        self.goal_px = np.asarray(points_px, float).copy()
        self.goal = Goal(xy=pixels_to_normalized(self.K, self.goal_px), Z=np.asarray(Z, float).copy(),
                         cd_T_o=cd_T_o if cd_T_o is not None else self.goal.cd_T_o)
        self.converged_since_s = None
        self._goal_changed = True

    # -- setpoints (called from other threads: queue, applied in step) --------------------
    def submit(self, name: str, *args) -> bool:
        """Queue a change for the next cycle (any thread).  ``stop``, ``disable`` and ``enable``
        are never refused nor lost: each is a sequence-numbered request (the latest of each kind
        counts, and their order is kept: stop then enable ends enabled, enable then stop ends
        stopped).  Any other change is queued, or refused (False) while ``pending_capacity``
        changes are already waiting: the caller answers "busy" instead of dropping it later."""
        if name in self._requests:
            self._requests[name] = next(self._request_seq)  # atomic under the GIL
            return True
        if len(self.pending) >= self.pending_capacity:
            return False
        self.pending.append((name, args))
        return True

    def _apply_pending(self, now_s: float) -> None:
        while self.pending:
            name, args = self.pending.popleft()
            self._apply(name, args)
        req, seen = self._requests, self._requests_seen
        s, d, e = req["stop"], req["disable"], req["enable"]
        if s != seen["stop"] or d != seen["disable"] or e != seen["enable"]:
            new = sorted((seq, kind) for kind, seq in (("stop", s), ("disable", d), ("enable", e))
                         if seq != seen[kind])
            seen["stop"], seen["disable"], seen["enable"] = s, d, e
            for _, kind in new:
                self._apply(kind, ())

    def _apply(self, name: str, args: tuple) -> None:
        if name == "enable":
            self.enabled, self.stopped = True, False
            self._servoing = self._engaged = False
        elif name == "disable":
            self.enabled = False
        elif name == "stop":
            self.enabled, self.stopped = False, True
            self.limiter.reset()  # the driver's own halt() decelerates the robot
        elif name == "law":
            self.law_name, self.law = args[0], get_law(args[0])
            self._servoing = False  # blend from the current command into the new law
        elif name == "gain":
            self.gain, self.adaptive = args
        elif name == "goal_pixels":
            self.set_goal_pixels(*args)
        elif name == "teach":
            m = self._last_meas
            if m is not None and m.valid:
                self.set_goal_pixels(m.points_px, m.Z, m.c_T_o)
        elif name == "limits":
            self.limiter.set_limits(*args)
        elif name == "timeout":
            self.timeout_s = args[0]

    @property
    def last_target(self) -> np.ndarray:
        """The limiter's input of the last step (n,): the law's command after the start-up
        blend, before the limits (zero when not servoing)."""
        return np.array(self._target, dtype=float)

    # -- the step -----------------------------------------------------------------------------
    def current_gain(self, error_x: float) -> float:
        """The gain for this cycle: fixed or adaptive in ``error_x`` (= ||e||_inf), clamped to
        the delay-aware oscillation-free bound for the control period and the feedback delay."""
        if self.lq is not None:
            return self._lq_gain()
        a = self.adaptive
        lam = self.gain if a is None else adaptive_gain(error_x, a.lambda_0, a.lambda_inf, a.slope_0)
        st = self.status
        if self.delay_aware:
            # the bound depends on the delay in whole periods only: decide again when that or
            # the requested gain changes (a few us of Python saved on most cycles)
            key = (lam, delay_periods(self.period_s, self._delay_s))
            if key != self._gain_key:
                self._gain_key, self._gain_decision = key, clamp_gain(lam, self.period_s, self._delay_s)
            dec = self._gain_decision
            st.gain_bound, st.gain_clamped = dec.bound, dec.clamped
            return dec.gain
        st.gain_bound, st.gain_clamped = float("inf"), False
        return lam

    def step(self, now_s: float, state: RobotState, meas: Measurement | None) -> np.ndarray:
        """Returns the limited command (n,) for this cycle (view into the limiter; copy to keep)."""
        self._apply_pending(now_s)
        self.history.push(now_s, state.b_T_e)
        st = self.status
        if meas is not None and (meas is not self._last_meas or self._goal_changed):
            if meas is not self._last_meas and self.estimate_target:
                self._update_target_velocity(meas)
            self._last_meas = meas
            self._goal_changed = False
            if meas.valid:
                d = meas.points_px - self.goal_px
                st.feature_error_px = float(np.sqrt(np.max(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])))
            else:
                st.feature_error_px = float("nan")  # target not seen: no error to report
        fresh = meas is not None and meas.valid and (now_s - meas.capture_s) <= self.timeout_s
        st.measurement_age_s = (now_s - meas.capture_s) if meas is not None else float("nan")
        target = self._rest
        if self.resting:
            st.mode = "stopped"
        elif self.stopped:
            st.mode = "stopped"
        elif not state.can_move:
            st.mode = "fault"
        elif not self.enabled:
            st.mode = "disabled"
        elif not fresh:
            st.mode = "target_lost" if self._engaged else "armed"
        else:
            if not self._servoing:  # (re)start: join the law from the current command
                self.blend.start(self.limiter.velocity)  # (armed again next cycle if no command)
            # the compiled step applies a joined blend itself (one call, same arithmetic)
            self._blend_factor = self.blend.factor(now_s) if self._servo_kernel is not None else None
            v_cmd = self._servo_command(now_s, state, meas)
            if v_cmd is None:
                st.mode = "target_lost" if self._engaged else "armed"
            else:
                self._servoing = self._engaged = True
                if self._blend_factor is not None:
                    target = v_cmd.tolist()
                else:
                    # 0.0 + x: the sum into a zeroed target the numpy path did (-0.0 becomes 0.0)
                    target = [0.0 + x for x in self.blend.apply_values(v_cmd.tolist(), now_s)]
                st.mode = "servoing"
        if st.mode != "servoing":
            self._servoing = False
        safety = self.safety
        if safety is not None:
            t0 = self.state_t0_ns
            age_s = 0.0 if t0 is None else now_s - (state.stamp_ns - t0) * 1e-9
            target = safety.constrain(target, state, self.limiter, age_s)
        self._target = target
        out = self.limiter.update(target, now_s if self.command_time_s is None else self.command_time_s())
        if safety is not None:
            out = safety.check_output(out, self.limiter)
            st.limits_reason = safety.reasons
        else:
            st.limits_reason = 1 if self.limiter.limits_hit else 0  # REASON_BITS["velocity"]
        st.limits_hit = st.limits_reason != 0
        self._track_convergence(now_s, fresh)
        if st.mode == "servoing" and self.converged_since_s is not None:
            st.mode = "converged"
        return out

    def _track_convergence(self, now_s: float, fresh: bool) -> None:
        if fresh and self.status.feature_error_px <= self.convergence_px:
            if self.converged_since_s is None:
                self.converged_since_s = now_s
            if self.first_converged_s is None and now_s - self.converged_since_s >= self.hold_s:
                self.first_converged_s = now_s
        else:
            self.converged_since_s = None

    @property
    def converged(self) -> bool:
        return self.first_converged_s is not None and self.converged_since_s is not None

    def _update_target_velocity(self, meas: Measurement) -> None:
        """Track the target's velocity in the base frame from consecutive valid measurements."""
        if self.observer is not None:
            self._observe(meas)
            return
        b_T_e_cap = self.history.at(meas.capture_s) if meas.valid and meas.c_T_o is not None else None
        if b_T_e_cap is None:
            self._target_prev = None
            self.v_target_b[:] = 0.0
            return
        b_p_o = (b_T_e_cap @ self.e_T_c @ meas.c_T_o)[:3, 3]
        prev = self._target_prev
        self._target_prev = (meas.capture_s, b_p_o)
        if prev is None:
            return
        dt = meas.capture_s - prev[0]
        if not 0.0 < dt <= 0.5:  # a gap: the old estimate says nothing about now
            self.v_target_b[:] = 0.0
            return
        alpha = 1.0 - np.exp(-dt / self.target_filter_s)
        self.v_target_b += alpha * ((b_p_o - prev[1]) / dt - self.v_target_b)

    def _servo_command(self, now_s: float, state: RobotState, meas: Measurement) -> np.ndarray | None:
        if self.observer is not None:
            meas = self._observed_now(now_s, state, meas)
            if meas is None:
                return None
        if self._servo_kernel is not None:
            return self._servo_command_compiled(now_s, state, meas)
        xy = pixels_to_normalized(self.K, meas.points_px)
        Z = meas.Z
        c_T_o = meas.c_T_o
        b_T_e_cap = self.history.at(meas.capture_s) if self.predict else None
        # Effective feedback delay: with prediction only the command's own hold (one period)
        # remains; without it, the measurement's age.  Filtered: the age saw-tooths between frames.
        delay = self.period_s if b_T_e_cap is not None else max(self.period_s, now_s - meas.capture_s)
        self._delay_s += 0.02 * (delay - self._delay_s)
        if b_T_e_cap is not None:
            # c_now_T_c_cap = c_T_e inv(b_T_e_now) b_T_e_cap e_T_c: camera motion since capture.
            c_T_b = self.c_T_e @ inv(state.b_T_e)
            # a fixed camera: the target moved since capture, not the camera
            M = (self.mount.features_motion(state.b_T_e, b_T_e_cap) if self.mount.fixed
                 else c_T_b @ b_T_e_cap @ self.e_T_c)
            P = np.column_stack([xy * Z[:, None], Z]) @ M[:3, :3].T + M[:3, 3]
            if self.estimate_target:
                u_c = np.matmul(c_T_b[:3, :3], self.v_target_b)  # target velocity, current camera frame
                P += u_c * (now_s - meas.capture_s)
                if c_T_o is not None:
                    c_T_o = c_T_o.copy()
                    c_T_o[:3, 3] += np.matmul(M[:3, :3].T, u_c) * (now_s - meas.capture_s)
            if np.any(P[:, 2] <= 1e-3):
                return None
            Z = P[:, 2]
            xy = P[:, :2] / Z[:, None]
            if c_T_o is not None:
                c_T_o = M @ c_T_o
        c_J_q = None
        if self.info.command_space == "joint_velocity":
            c_J_q = (self.mount.camera_jacobian(self.jacobian(state.q), state.b_T_e) if self.mount.fixed
                     else np.matmul(self.c_V_e, self.jacobian(state.q)))
        features = Features(xy=xy, Z=Z, c_T_o=c_T_o, c_J_q=c_J_q)
        gain = self.current_gain(self._error_x)
        self.status.gain = gain
        try:
            out = self.law(features, self.goal, gain, self.rcond)
        except ValueError:  # the law refused its input (e.g. a point at zero depth)
            return None
        self._error_x = error_measure(out.error)
        self.status.rank = out.rank
        v_c = out.v_c
        if not np.all(np.isfinite(v_c)):
            return None
        if self.lq is not None and self.info.command_space == "twist":
            v_c = self._lq_feedback(v_c)
        qdot_ff = None
        if self.estimate_target and b_T_e_cap is not None:
            # Feed-forward: moving with the target (camera twist [u_c, 0]) keeps every feature
            # still, so it cancels de/dt whatever the law (for a 2-DOF unit: its best share).
            v_ff = np.zeros(6)
            v_ff[:3] = u_c
            if self.info.command_space == "twist":
                v_c = v_c + v_ff
            else:
                L = point_interaction_matrix(xy, Z)
                LJ_pinv, _, _ = pinv_rank(np.matmul(L, c_J_q))
                qdot_ff = np.matmul(LJ_pinv, np.matmul(L, v_ff))
        if self.info.command_space == "twist":
            if self.mount.fixed:
                return self._with_joint_task(self.mount.tool_twist_base(v_c, state.b_T_e), state, xy, Z)
            # Camera twist -> end-effector twist (at e's origin, in e) -> orientation of the base.
            v_e = np.matmul(self.e_V_c, v_c)
            R = state.b_T_e[:3, :3]
            return self._with_joint_task(np.concatenate([np.matmul(R, v_e[:3]), np.matmul(R, v_e[3:])]),
                                         state, xy, Z)
        if out.qdot is not None:
            qdot = out.qdot
        else:
            J_pinv, _, _ = pinv_rank(c_J_q)
            qdot = np.matmul(J_pinv, v_c)
        if self.lq is not None:
            qdot = self._lq_feedback(qdot)
        return qdot if qdot_ff is None else qdot + qdot_ff

    def _with_joint_task(self, v_b: np.ndarray, state: RobotState, xy: np.ndarray, Z: np.ndarray) -> np.ndarray:
        """The law's tool twist plus the joint-limit secondary task's (when configured)."""
        if self.joint_task is None:
            return v_b
        dv = self.joint_task.tool_twist(state.q, state.b_T_e, xy, Z, self.goal.s)
        return v_b if dv is None else v_b + dv

    # -- moving targets: the observer and the LQ servo (issue 16) ------------------------------
    def _observe(self, meas: Measurement) -> None:
        """One measurement into the observer: the target pose in the base frame at its capture
        time (camera pose from the pose history), its covariance from the pixel noise."""
        b_T_e_cap = self.history.at(meas.capture_s) if meas.valid and meas.c_T_o is not None else None
        if b_T_e_cap is None:
            return
        b_T_c = b_T_e_cap @ self.e_T_c
        try:
            C_c = pose_covariance_from_pixels(self.K, meas.c_T_o, self.points_o, self._pixel_noise_px)
        except ValueError:  # a degenerate view: the pose says nothing reliable
            return
        self.observer.update(meas.capture_s, b_T_c @ meas.c_T_o, covariance_in_base(b_T_c[:3, :3], C_c))

    def _observed_now(self, now_s: float, state: RobotState, meas: Measurement) -> Measurement | None:
        """The measurement the law runs on with the observer: the target's points projected from
        its pose predicted to ``now_s`` (captured "now", so no further prediction), and its
        velocity for the feed-forward.  None before the observer has a pose or behind the camera."""
        est = self.observer.predict(now_s)
        if est is None:
            return None
        if self._servo_kernel is not None:  # the same arithmetic in one compiled call
            return self._observed_now_compiled(now_s, state, meas, est)
        c_T_o = self.c_T_e @ inv(state.b_T_e) @ est.b_T_o
        p_c = transform_points(c_T_o, self.points_o)
        if np.any(p_c[:, 2] <= 1e-3) or not np.all(np.isfinite(p_c)):
            return None
        self.v_target_b[:] = est.v
        return Measurement(valid=True, seq=meas.seq, capture_s=now_s, done_s=meas.done_s,
                           points_px=project(self.K, p_c), Z=p_c[:, 2].copy(), c_T_o=c_T_o)

    def _observed_now_compiled(self, now_s: float, state: RobotState, meas: Measurement, est) -> Measurement | None:
        n = self.points_o.shape[0]
        points_px, Z, c_T_o = np.empty((n, 2)), np.empty(n), np.empty((4, 4))
        try:
            ok = self._kstep.observed_points(self.K, self.c_T_e, state.b_T_e, est.b_T_o, self.points_o,
                                             points_px, Z, c_T_o)
        except TypeError:  # an input of another dtype or shape than the kernel's: no command
            return None
        if not ok:
            return None
        self.v_target_b[:] = est.v
        return Measurement(valid=True, seq=meas.seq, capture_s=now_s, done_s=meas.done_s,
                           points_px=points_px, Z=Z, c_T_o=c_T_o)

    def _lq_gain(self) -> float:
        """The LQ gain lambda for this cycle's delay in whole periods (held to the delay-aware
        bound by vsd.control.lq.design)."""
        d = delay_periods(self.period_s, self._delay_s)
        dsn = self._lq_designs.get(d)
        if dsn is None:  # a delay of 3+ periods: designed once, then cached
            dsn = self._lq_designs[d] = lq_design(self.period_s, d, self.lq.q_error, self.lq.r_command)
        self._lq_design = dsn
        self.status.gain_bound, self.status.gain_clamped = dsn.bound, dsn.clamped
        return dsn.gain

    def _lq_feedback(self, u: np.ndarray) -> np.ndarray:
        """``u_fb = lambda e - sum_i c_i u_fb[k-i]``: ``u`` is the law's command at the LQ gain
        (lambda e, in the command space), the commands in flight are this loop's previous ones
        (cleared at a (re)start)."""
        if not self._servoing:
            self._lq_in_flight = []
        dsn = self._lq_design
        fb = u.copy()
        for c, prev in zip(dsn.in_flight, self._lq_in_flight):
            fb -= c * prev
        self._lq_in_flight = ([fb.copy()] + self._lq_in_flight)[:dsn.delay_periods]
        return fb

    def _servo_command_compiled(self, now_s: float, state: RobotState, meas: Measurement) -> np.ndarray | None:
        """:meth:`_servo_command` in one compiled call (same result to rounding; the returned
        array is reused)."""
        h = self.history
        ks = self._kstep
        capture_s = meas.capture_s
        predict = self.predict and h.covers(capture_s)  # the kernel looks the pose up
        period_s = self.period_s
        delay = period_s if predict else max(period_s, now_s - capture_s)
        self._delay_s += 0.02 * (delay - self._delay_s)
        gain = self.current_gain(self._error_x)
        self.status.gain = gain
        c_T_o = meas.c_T_o
        twist = self._twist
        blend_factor = self._blend_factor
        flags = (self._flags | (ks.HAS_POSE if c_T_o is not None else 0) | (ks.PREDICT if predict else 0)
                 | (ks.BLEND if blend_factor is not None else 0))
        try:
            status, rank, error_x = self._servo_kernel(
                self._law_ids[self.law_name], flags, self._consts, meas.points_px, meas.Z,
                _NO_POSE if c_T_o is None else c_T_o, h.t, h.T, h.n, capture_s, state.b_T_e,
                self.v_target_b, now_s - capture_s, self._goal_pack(), gain, self.rcond,
                _NO_JACOBIAN if twist else self.jacobian(state.q), self._command, self.blend.offset,
                0.0 if blend_factor is None else blend_factor)
        except TypeError:  # an input of another dtype or shape than the kernel's: no command
            return None
        if status == STEP_COMMAND or status == STEP_NOT_FINITE:  # the law ran: error and rank count
            self._error_x = error_x
            self.status.rank = int(rank)
        return self._command if status == STEP_COMMAND else None

    def _goal_pack(self) -> np.ndarray:
        """The goal's terms for the compiled step, computed once per goal (cached on it, and
        the last one here: no dict look-up per cycle)."""
        goal, rcond, pack = self._goal_packed
        if goal is self.goal and rcond == self.rcond:
            return pack
        cache = self.goal.derived
        key = ("compiled_pack", self.rcond)
        pack = cache.get(key)
        if pack is None:
            from vsd.control.kernels.laws import goal_arrays  # noqa: PLC0415 (numba)
            pack = cache[key] = self._kstep.pack_goal(*goal_arrays(self.goal, self.rcond))
        self._goal_packed = (self.goal, self.rcond, pack)
        return pack


_NO_POSE = np.full((4, 4), np.nan)
_NO_JACOBIAN = np.zeros((6, 0))


def _load_kernels(kernels: str):
    """(servo_command, kstep, LAW_IDS) or None; an error is returned to be raised by the
    caller's thread (ServoController.finish_loading)."""
    try:
        kernel = load_servo_command(kernels)
        if kernel is None:
            return None
        from vsd.control.kernels import step as kstep  # noqa: PLC0415 (numba)
        from vsd.control.kernels.laws import LAW_IDS  # noqa: PLC0415
        return kernel, kstep, LAW_IDS
    except Exception as exc:  # noqa: BLE001 (re-raised in finish_loading)
        return exc
