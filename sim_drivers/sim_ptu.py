"""Interface-level simulated pan-tilt unit (same interface as the Dynamixel PTU driver).

Model: each joint's velocity approaches the commanded one with the acceleration limit
(``robot.limits.acceleration``, rad/s^2), integrated in fixed substeps of 1/rate on an explicit
clock (``context.clock_ns``), lazily up to "now" on every call, so the model is the same under
the real and a fake clock.  Joint positions stop hard at the position limits (velocity zeroed
there; moving away is allowed).  Like the servos' Bus Watchdog, the joints ramp to rest when no
command arrived for ``watchdog_s`` (0 disables).  Kinematics: :mod:`vsd.geometry.ptu`.

Feedback faults (mock-hardware lessons, ros2_control GenericSystem): ``feedback_offset_deg``
(a constant encoder offset), ``feedback_noise_deg`` (Gaussian noise on q, seeded by sim.seed),
``feedback_lost_after_s`` (from then on read_state raises Timeout: a lost bus).
"""

from __future__ import annotations

import numpy as np

from vsd.config_reader import Section
from vsd.errors import ConfigError, HardwareError, Timeout
from vsd.geometry import ptu as kin
from vsd.interfaces import RobotCommand, RobotInfo, RobotState
from vsd.sim_drivers.clocked import ClockedVelocityModel


class SimPTU(ClockedVelocityModel):
    def __init__(self, info: RobotInfo, geometry: kin.PanTiltGeometry, q0: np.ndarray, clock_ns,
                 watchdog_s: float = 0.1, feedback_offset_rad=(0.0, 0.0), feedback_noise_rad: float = 0.0,
                 feedback_lost_after_s: float = 0.0, seed: int = 0):
        super().__init__(clock_ns, info.control_rate_hz, 2, watchdog_s)
        self.info = info
        self.geometry = geometry
        self._q0 = np.asarray(q0, float).copy()
        self._q = self._q0.copy()
        self._dq = np.zeros(2)
        self._offset = np.asarray(feedback_offset_rad, float)
        self._noise = feedback_noise_rad
        self._lost_after_ns = int(feedback_lost_after_s * 1e9)
        self._rng = np.random.default_rng(seed)

    @classmethod
    def from_config(cls, options: dict, context) -> "SimPTU":
        s = Section(options, context.section)
        cfg = context.config
        rate = cfg.robot.rate_hz if cfg is not None else 200.0
        lim = cfg.robot.limits if cfg is not None else None
        if lim is not None and len(lim.velocity) != 2:
            raise ConfigError("robot.axes", f"sim-ptu has 2 joints; set robot.axes = 2 (limits have {len(lim.velocity)})")
        vel = lim.velocity if lim is not None else np.array([1.0, 1.0])
        acc = lim.acceleration if lim is not None else np.array([8.0, 8.0])
        jerk = lim.jerk if lim is not None else np.array([200.0, 200.0])
        q0 = np.radians(s.vec("initial_deg", 2, [0.0, 0.0], lo=-180.0, hi=180.0))
        plim = np.radians(s.array("position_limits_deg", (2, 2), [[-180.0, 180.0], [-90.0, 90.0]],
                                  lo=-180.0, hi=180.0))
        if np.any(plim[:, 0] >= plim[:, 1]):
            raise ConfigError(s.key("position_limits_deg"), "each row must be [min, max] with min < max")
        geom = kin.PanTiltGeometry(tilt_offset_m=s.vec("tilt_offset_m", 3, [0.0, 0.0, 0.0], lo=-1.0, hi=1.0),
                                   e_offset_m=s.vec("e_offset_m", 3, [0.0, 0.0, 0.0], lo=-1.0, hi=1.0))
        watchdog_s = s.float("watchdog_s", 0.1, lo=0.0, hi=10.0)
        offset = np.radians(s.vec("feedback_offset_deg", 2, [0.0, 0.0], lo=-180.0, hi=180.0))
        noise = np.radians(s.float("feedback_noise_deg", 0.0, lo=0.0, hi=10.0))
        lost = s.float("feedback_lost_after_s", 0.0, lo=0.0, hi=1e6)
        s.finish()
        if np.any(q0 < plim[:, 0]) or np.any(q0 > plim[:, 1]):
            raise ConfigError(s.key("initial_deg"), "must lie inside position_limits_deg")
        info = RobotInfo(name="sim-ptu", kind="ptu", command_space="joint_velocity", joint_names=("pan", "tilt"),
                         control_rate_hz=rate, max_velocity=np.asarray(vel, float),
                         max_acceleration=np.asarray(acc, float), max_jerk=np.asarray(jerk, float),
                         joint_position_limits_rad=plim)
        seed = cfg.sim.seed if cfg is not None else 0
        return cls(info, geom, q0, context.clock_ns, watchdog_s, offset, float(noise), lost, seed)

    # -- driver interface ---------------------------------------------------------------
    def read_state(self, timeout_s: float = 0.05) -> RobotState:
        if not self._open:
            raise HardwareError("sim-ptu: read_state before open()")
        with self._lock:
            self._advance()
            if self._lost_after_ns and self._t_ns - self._open_ns >= self._lost_after_ns:
                raise Timeout("sim-ptu: no feedback (feedback_lost_after_s)")
            q, dq, t = self._q + self._offset, self._dq.copy(), self._t_ns
            if self._noise:
                q = q + self._rng.normal(0.0, self._noise, 2)
        return RobotState(stamp_ns=t, q=q, dq=dq, b_T_e=kin.forward(q, self.geometry),
                          v_b=kin.base_twist(q, dq, self.geometry), mode="running")

    def write_command(self, cmd: RobotCommand) -> None:
        if not self._open:
            raise HardwareError("sim-ptu: write_command before open()")
        if cmd.kind != "joint_velocity":
            raise ValueError(f"sim-ptu takes joint velocities, got a {cmd.kind!r} command")
        v = np.asarray(cmd.values, dtype=float)
        if v.shape != (2,) or not np.all(np.isfinite(v)):
            raise ValueError(f"sim-ptu: joint velocity must be 2 finite values [pan, tilt] (rad/s), got {cmd.values!r}")
        v = np.clip(v, -self.info.max_velocity, self.info.max_velocity)
        self._set_target(v)

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """(6,2) e_J_q of the tilt link in its own frame (see vsd.geometry.ptu)."""
        return kin.jacobian(np.asarray(q, float), self.geometry)

    # -- model --------------------------------------------------------------------------
    def _step(self, target: np.ndarray, dt: float) -> None:
        """One substep: each joint ramps towards ``target`` at its acceleration limit and stops
        hard at its position limits (moving away from a limit is allowed)."""
        a = self.info.max_acceleration * dt
        lim = self.info.joint_position_limits_rad
        self._dq = self._dq + np.clip(target - self._dq, -a, a)
        q = self._q + self._dq * dt
        low, high = q < lim[:, 0], q > lim[:, 1]
        if np.any(low | high):
            q = np.clip(q, lim[:, 0], lim[:, 1])
            self._dq = np.where((low & (self._dq < 0)) | (high & (self._dq > 0)), 0.0, self._dq)
        self._q = q
