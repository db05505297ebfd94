"""Velocity-command limiting with ruckig (velocity control interface).

Per axis of the robot's command space: |v| <= max_velocity, |a| <= max_acceleration,
|j| <= max_jerk.  ruckig's velocity interface does not enforce max_velocity, so the target is
clamped here first, scaling the whole vector so its direction is preserved (a straight-line
camera path stays straight).  One :meth:`update` per control cycle, like ruckig itself.
"""

from __future__ import annotations

import numpy as np
from ruckig import ControlInterface, InputParameter, OutputParameter, Result, Ruckig, Synchronization

try:  # the Python binding raises RuckigError for calculation failures
    from ruckig import RuckigError
except ImportError:  # pragma: no cover - older bindings
    RuckigError = RuntimeError


def clamp_preserving_direction(v: np.ndarray, v_max: np.ndarray) -> tuple[np.ndarray, bool]:
    """Scale ``v`` (n,) by the largest s <= 1 with |s v_i| <= v_max_i.  Returns (v', clamped)."""
    ratio = float(np.max(np.abs(v) / v_max))
    if not np.isfinite(ratio):
        return np.zeros_like(v), True
    if ratio > 1.0:
        return v / ratio, True
    return v, False


class VelocityLimiter:
    """ruckig-limited velocity tracking for ``n`` axes at ``dt_s`` per update.

    ``update(target)`` returns the velocity (n,) to send this cycle; after it,
    ``acceleration`` holds the corresponding acceleration (n,).  ``limits_hit`` says whether
    the target was clamped in velocity this cycle.  A ruckig error never propagates: the
    limiter then brakes with the maximum allowed deceleration (status "error").
    """

    def __init__(self, n: int, dt_s: float, max_velocity: np.ndarray, max_acceleration: np.ndarray,
                 max_jerk: np.ndarray):
        self.n = n
        self.dt_s = dt_s
        self._otg = Ruckig(n, dt_s)
        self._inp = InputParameter(n)
        self._out = OutputParameter(n)
        self._inp.control_interface = ControlInterface.Velocity
        self._inp.synchronization = Synchronization.No
        self._inp.current_position = [0.0] * n
        self._inp.current_velocity = [0.0] * n
        self._inp.current_acceleration = [0.0] * n
        self._inp.target_acceleration = [0.0] * n
        self.velocity = np.zeros(n)
        self.acceleration = np.zeros(n)
        self.limits_hit = False
        self.errors = 0
        self.set_limits(max_velocity, max_acceleration, max_jerk)

    def set_limits(self, max_velocity, max_acceleration, max_jerk) -> None:
        self.max_velocity = np.asarray(max_velocity, dtype=float).copy()
        self.max_acceleration = np.asarray(max_acceleration, dtype=float).copy()
        self.max_jerk = np.asarray(max_jerk, dtype=float).copy()
        self._inp.max_velocity = self.max_velocity.tolist()
        self._inp.max_acceleration = self.max_acceleration.tolist()
        self._inp.max_jerk = self.max_jerk.tolist()

    def reset(self, velocity: np.ndarray | None = None, acceleration: np.ndarray | None = None) -> None:
        """Restart from a measured state (e.g. after a reconnect or re-enable)."""
        v = np.zeros(self.n) if velocity is None else np.asarray(velocity, float)
        a = np.zeros(self.n) if acceleration is None else np.asarray(acceleration, float)
        self._inp.current_velocity = v.tolist()
        self._inp.current_acceleration = a.tolist()
        self.velocity[:] = v
        self.acceleration[:] = a

    def update(self, target_velocity: np.ndarray) -> np.ndarray:
        target, self.limits_hit = clamp_preserving_direction(np.asarray(target_velocity, float),
                                                            self.max_velocity)
        self._inp.target_velocity = target.tolist()
        try:
            result = self._otg.update(self._inp, self._out)
        except RuckigError:
            result = Result.Error
        if result in (Result.Working, Result.Finished):
            self._out.pass_to_input(self._inp)
            self.velocity[:] = self._out.new_velocity
            self.acceleration[:] = self._out.new_acceleration
        else:
            self.errors += 1
            self._brake()
        return self.velocity

    def _brake(self) -> None:
        # Fallback that respects the acceleration limit (jerk not guaranteed; ruckig failed).
        dv = np.clip(-self.velocity, -self.max_acceleration * self.dt_s, self.max_acceleration * self.dt_s)
        self.velocity += dv
        self.acceleration[:] = dv / self.dt_s
        self.reset(self.velocity, np.zeros(self.n))

    def release(self) -> None:
        """Drop the ruckig objects (after the last update).  nanobind reports ruckig objects
        still alive at interpreter exit as leaks; a long-lived owner calls this when done."""
        self._otg = self._inp = self._out = None

    @property
    def at_rest(self) -> bool:
        return bool(np.all(np.abs(self.velocity) < 1e-9) and np.all(np.abs(self.acceleration) < 1e-9))
