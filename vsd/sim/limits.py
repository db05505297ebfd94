"""``vsd sim --limits``: the daemon's limiter and safety envelope applied to an offline run.

The camera is the tool and the world the robot's base (``e_T_c`` = I): each iteration's camera
twist becomes the base-frame TCP twist the daemon would hand to its limiter (linear velocity of
the camera centre, angular velocity, both in w), and the iteration's ``dt`` is run as the
daemon runs it: ``round(dt * robot.rate_hz)`` limiter updates (ruckig, the config's velocity,
acceleration and jerk limits), each through :class:`vsd.control.safety.SafetyGuard` when the
config has a ``[safety]`` envelope (compiled when the daemon's kernel cache is warm), the pose
integrated per update.  Joint margins and the
singularity guard need an arm and are not simulated here.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from vsd.control.envelope import REASONS
from vsd.control.limiter import VelocityLimiter
from vsd.control.safety import SafetyGuard
from vsd.errors import ConfigError
from vsd.geometry.se3 import rot_from_thetau
from vsd.interfaces import RobotInfo


class DaemonLimits:
    """Moves a camera pose ``w_T_c`` (4,4) through the daemon's limiter (and envelope)."""

    def __init__(self, cfg):
        lim = cfg.robot.limits
        if lim.velocity.size != 6:
            raise ConfigError("robot.limits", f"vsd sim --limits needs a twist robot (6 axes), got {lim.velocity.size}")
        if cfg.safety.joints.enabled or cfg.safety.singularity.enabled:
            raise ConfigError("safety.joints", "vsd sim --limits simulates no arm: only [safety.envelope] applies")
        self.rate_hz = cfg.robot.rate_hz
        self.cfg = cfg
        self.limits = (lim.velocity, lim.acceleration, lim.jerk)
        self.limiter: VelocityLimiter | None = None
        self.guard: SafetyGuard | None = None
        self.h_s = None
        self.updates = 0
        self.max_speed = [0.0, 0.0]  # largest |v| (m/s) and |w| (rad/s) commanded
        self.max_step = [0.0, 0.0]  # largest motion per iteration (m, rad)

    def _start(self, dt: float) -> None:
        n = max(1, int(round(dt * self.rate_hz)))
        self.n_sub, self.h_s = n, dt / n
        self.limiter = VelocityLimiter(6, self.h_s, *self.limits)
        info = RobotInfo("sim", "arm", "twist", tuple(f"j{i}" for i in range(6)), self.rate_hz, *self.limits)
        self.guard = SafetyGuard(self.cfg, info, self.h_s) if self.cfg.safety.active else None
        if self.guard is not None:
            from vsd.control.kernels import prepare  # noqa: PLC0415

            # the daemon's "auto": its compiled arithmetic when the kernel cache is warm (the same
            # results to rounding, tests/safety/test_guard_compiled.py), else numpy
            if prepare.compiled_ready():
                self.guard.use_compiled()

    def move(self, w_T_c: np.ndarray, v_c: np.ndarray, dt: float) -> np.ndarray:
        """The pose after holding the camera twist ``v_c`` (6,) as the daemon would for ``dt`` s."""
        if self.limiter is None:
            self._start(dt)
        lim, guard, h = self.limiter, self.guard, self.h_s
        T = w_T_c.copy()
        R = T[:3, :3]
        target = np.concatenate([R @ v_c[:3], R @ v_c[3:]]).tolist()
        p0, moved_rad = T[:3, 3].copy(), 0.0
        zeros = np.zeros(6)
        for _ in range(self.n_sub):
            t = target
            if guard is not None:
                t = guard.constrain(target, SimpleNamespace(b_T_e=T, q=zeros, dq=zeros), lim)
            out = lim.update(t)
            if guard is not None:
                out = guard.check_output(out, lim)
            T[:3, 3] += out[:3] * h
            T[:3, :3] = rot_from_thetau(out[3:] * h) @ T[:3, :3]
            self.max_speed[0] = max(self.max_speed[0], float(np.linalg.norm(out[:3])))
            self.max_speed[1] = max(self.max_speed[1], float(np.linalg.norm(out[3:])))
            moved_rad += float(np.linalg.norm(out[3:])) * h
            self.updates += 1
        self.max_step[0] = max(self.max_step[0], float(np.linalg.norm(T[:3, 3] - p0)))
        self.max_step[1] = max(self.max_step[1], moved_rad)
        return T

    def summary(self) -> dict:
        s = {"config": self.cfg.source, "rate_hz": self.rate_hz, "limiter_updates": self.updates,
             "max_linear_speed_m_s": self.max_speed[0], "max_angular_speed_rad_s": self.max_speed[1],
             "max_step_m": self.max_step[0], "max_step_rad": self.max_step[1],
             "safety": None}
        if self.guard is not None:
            s["safety"] = self.guard.summary()
        return s

    def release(self) -> None:
        if self.limiter is not None:
            self.limiter.release()


__all__ = ["DaemonLimits", "REASONS"]
