"""Interface-level simulated UR arm: integrates the commanded TCP twist the way speedL does.

Model (documented, deliberately simple): the TCP twist ``v_b`` (base frame, linear velocity
of the TCP point and angular velocity, m/s and rad/s) approaches the commanded target with the
speedL ramp -- linear part limited by ``speedl_acceleration`` (m/s^2, norm), angular part by
``speedl_acceleration_rot`` (rad/s^2, norm) -- at the arm's own control rate.  The pose
integrates ``p += v dt`` and ``R = exp([w] dt) R``.  Like the RTDE watchdog, the arm ramps
to rest if no command arrived for ``watchdog_s``.  Cartesian only: ``q`` is the TCP pose as
[x, y, z, theta-u] (the interface-level arm has no joint model; the UR emulator has one).

Time comes from an explicit clock (``context.clock_ns``); the state is advanced lazily to
"now" in fixed substeps of 1/rate, so the model is the same under the real and a fake clock.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from vsd.config_reader import Section
from vsd.errors import HardwareError
from vsd.interfaces import RobotCommand, RobotInfo, RobotState
from vsd.sim_drivers.clocked import ClockedVelocityModel


class SimArm(ClockedVelocityModel):
    def __init__(self, info: RobotInfo, b_T_e0: np.ndarray, clock_ns, acceleration: float,
                 acceleration_rot: float, watchdog_s: float, fault_after_s: float = 0.0,
                 fault_terminal: bool = True):
        """``fault_after_s`` (fault-injection hook, 0: never): every ``read_state`` from that
        long after ``open()`` raises a HardwareError whose ``terminal`` is ``fault_terminal``
        (a terminal fault cannot clear without a restart: it ends the daemon's run)."""
        super().__init__(clock_ns, info.control_rate_hz, 6, watchdog_s)
        self._fault_after_ns = int(fault_after_s * 1e9)
        self._fault_terminal = fault_terminal
        self._fault_at_ns = 0
        self.info = info
        self._b_T_e0 = b_T_e0.copy()
        self._acc = acceleration
        self._acc_rot = acceleration_rot
        self._b_T_e = self._b_T_e0.copy()
        self._v_b = np.zeros(6)

    @classmethod
    def from_config(cls, options: dict, context) -> "SimArm":
        cfg = context.config
        s = Section(options, context.section)
        acc = s.float("speedl_acceleration", 2.0, lo=0.0, lo_open=True, hi=100.0)
        acc_rot = s.float("speedl_acceleration_rot", 6.0, lo=0.0, lo_open=True, hi=1000.0)
        watchdog_s = s.float("watchdog_s", 0.1, lo=0.001, hi=10.0)
        fault_after_s = s.float("fault_after_s", 0.0, lo=0.0, hi=1e6)
        fault_terminal = s.bool("fault_terminal", True)
        s.finish()
        lim = cfg.robot.limits
        info = RobotInfo(name="sim-arm", kind="arm", command_space="twist",
                         joint_names=("x", "y", "z", "rx", "ry", "rz"),
                         control_rate_hz=cfg.robot.rate_hz, max_velocity=lim.velocity,
                         max_acceleration=lim.acceleration, max_jerk=lim.jerk)
        return cls(info, cfg.sim.b_T_e0, context.clock_ns, acc, acc_rot, watchdog_s, fault_after_s,
                   fault_terminal)

    # -- driver interface -------------------------------------------------------------
    def open(self) -> None:
        super().open()
        if self._fault_after_ns:
            self._fault_at_ns = self._clock_ns() + self._fault_after_ns

    def read_state(self, timeout_s: float = 0.1) -> RobotState:
        if not self._open:
            raise HardwareError("sim-arm: read_state before open()")
        if self._fault_at_ns and self._clock_ns() >= self._fault_at_ns:
            exc = HardwareError("sim-arm: injected hardware fault (robot.options.fault_after_s)")
            exc.terminal = self._fault_terminal
            raise exc
        with self._lock:
            self._advance()
            T = self._b_T_e.copy()
            v = self._v_b.copy()
            t = self._t_ns
        rvec, _ = cv2.Rodrigues(T[:3, :3])  # q: the TCP pose as [x, y, z, theta-u]
        q = np.concatenate([T[:3, 3], rvec.reshape(3)])
        return RobotState(stamp_ns=t, q=q, dq=v, b_T_e=T, v_b=v, mode="running")

    def write_command(self, cmd: RobotCommand) -> None:
        if not self._open:
            raise HardwareError("sim-arm: write_command before open()")
        if cmd.kind != "twist" or cmd.frame != "base":
            raise ValueError(f"sim-arm takes base-frame twists, got {cmd.kind} in {cmd.frame}")
        v = np.asarray(cmd.values, dtype=float)
        if v.shape != (6,) or not np.all(np.isfinite(v)):
            raise ValueError("sim-arm: twist must be 6 finite values")
        # Hard limits, like the controller's own safety limits: never exceed them.
        ratio = float(np.max(np.abs(v) / self.info.max_velocity))
        if ratio > 1.0:
            v = v / ratio
        self._set_target(v)

    # -- model --------------------------------------------------------------------------
    def _step(self, target: np.ndarray, dt: float) -> None:
        """One substep: the speedL ramp towards ``target``, then the pose integration."""
        dv = target - self._v_b
        for sl, a_max in ((slice(0, 3), self._acc), (slice(3, 6), self._acc_rot)):
            part = dv[sl]
            n = math.hypot(part[0], part[1], part[2])  # (np.dot would release the GIL: BLAS)
            if n > a_max * dt:
                part *= a_max * dt / n
        self._v_b = self._v_b + dv
        T = self._b_T_e
        T[:3, 3] += self._v_b[:3] * dt
        if self._v_b[3:].any():
            R, _ = cv2.Rodrigues(self._v_b[3:] * dt)  # exp([w] dt), base-frame angular velocity
            T[:3, :3] = np.matmul(R, T[:3, :3])

