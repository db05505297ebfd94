"""Velocity-command limiting with ruckig (velocity control interface), in real time.

Per axis of the robot's command space: |v| <= max_velocity, |a| <= max_acceleration,
|j| <= max_jerk.  ruckig's velocity interface does not enforce max_velocity, so the target is
clamped here first, scaling the whole vector so its direction is preserved (a straight-line
camera path stays straight).  One :meth:`update` per control cycle, like ruckig itself.

Time.  A command is a step along one continuous, limited ruckig trajectory; what must obey
the limits is the change between two commands over the real time between the moments they
take effect on the robot, not over a nominal period.  ``update(target, t_s)`` takes that
moment ``t_s`` (s, on the control thread's clock) and advances ruckig by the elapsed time
since the previous command (ruckig's ``delta_time`` is set per update).  Without ``t_s``
every update is one period ``dt_s`` (the behaviour before, for callers without a clock).

A robot that applies a command when it arrives (a Dynamixel's Goal Velocity, on the bus
write): ``t_s`` is the earliest the write can happen (the limiter's update, just before it),
and after the write the caller reports the latest it can have happened (the time the write
returned) with :meth:`took_effect`; ``t_prev`` is that.  The step is then never longer than
the real interval between the two receptions, whatever the latency from update to write
(under load, the GIL or a preemption there was measured at up to ~1 ms): the limit holds
over the real interval, at the cost of the write's own duration per step (a step is the
interval from the end of one write to the start of the next).  With ``elapsed = t_s - t_prev``:

* ``elapsed <= 0`` (two commands for the same instant): the command is repeated unchanged.
* ``0 < elapsed < 2 dt_s``: one ruckig step of ``elapsed``.  The scheduler re-grids as soon as
  a cycle is a whole period late, so this is every interval without a missed tick: a late
  cycle (a longer step) and the short interval after it (a shorter one).  The commands are
  then samples of one trajectory whose |a| <= max_acceleration and |j| <= max_jerk, so
  |dv| / elapsed <= max_acceleration and the jerk between consecutive intervals (difference of
  their mean accelerations over the distance of their midpoints) <= max_jerk, exactly.
* ``elapsed >= 2 dt_s`` (a stall, or missed ticks): the robot has held the last command for
  at least one slot, so its acceleration was zero meanwhile.  The step is one period ``dt_s``
  (never ``elapsed``: after a 100 ms stall a step worth 100 ms would reach the robot at once)
  starting from what the robot actually had: the last commanded velocity at zero
  acceleration.  The resumed motion is then jerk-limited from zero acceleration, and the
  acceleration limit holds over the stall interval too.  What no command can undo is the
  drop of the acceleration to zero when the stall began: the jerk bound is not guaranteed
  across the stall itself.

A robot that applies commands on its own tick (every change then happens within one tick,
so each change must be at most one period's worth): ``t_s`` is the earliest tick the command
can take effect on (the first after the update), and after the write the caller reports the
latest tick it can have taken effect on with :meth:`took_effect`; ``ticks`` is set True.  A write may land before or after a tick close to it, so a command written
while the previous one is still pending for that tick (``elapsed <= 0``) either replaces it
or follows it one tick later; it must be within one period's change of both what the robot
holds now and the pending command, so it repeats the pending command -- unless that one
changed nothing, then it steps one period.  (Always repeating could hold the robot's velocity
for good when writes keep landing just after the tick; this way it at worst halves the
acceleration.)  Elapsed times of one tick step one period, two or more are a stall as above.
So no tick sees more than one period's change; a tick on which the robot held its command
(a write that missed it) is a jump of the acceleration to zero and back: the jerk bound does
not hold across it, on any limiter, since the robot's own clock decided.

Which robot is which is the driver's to say (``command_effect_ns``, optional; the daemon).
The simulated arm and pan-tilt unit say it (their substeps).  The Dynamixel PTU applies on
the bus write (the default).  The UR applies speedL on its own 2 ms clock but its driver
does not know the robot's tick phase, so it gets write times: its driver clips each command
to one period's change, and a write that misses the robot's tick is left to the robot's
speedL ramp (``speedl_acceleration``, the norm of the linear part; not measured here).
"""

from __future__ import annotations

import math

import numpy as np
from ruckig import ControlInterface, InputParameter, OutputParameter, Result, Ruckig, Synchronization

try:  # the Python binding raises RuckigError for calculation failures
    from ruckig import RuckigError
except ImportError:  # pragma: no cover - older bindings
    RuckigError = RuntimeError

# Clock resolution (s): a quantized interval of exactly two periods still counts as a stall.
_TIME_EPS_S = 1e-9


def clamp_preserving_direction(v: np.ndarray, v_max: np.ndarray) -> tuple[np.ndarray, bool]:
    """Scale ``v`` (n,) by the largest s <= 1 with |s v_i| <= v_max_i.  Returns (v', clamped)."""
    ratio = float(np.max(np.abs(v) / v_max))
    if not np.isfinite(ratio):
        return np.zeros_like(v), True
    if ratio > 1.0:
        return v / ratio, True
    return v, False


def clamp_values(v: list, v_max: list) -> tuple[list, bool]:
    """:func:`clamp_preserving_direction` on lists of floats (the per-cycle path: a handful of
    numpy calls on 6 numbers cost ~10 us, this ~1 us).  The same divisions, comparisons and
    results bit for bit: a non-finite ratio (NaN or inf in ``v``, a zero limit) gives zeros."""
    ratio = 0.0
    try:
        for x, m in zip(v, v_max):
            r = abs(x) / m
            if r > ratio:
                ratio = r
            elif r != r:  # NaN
                return [0.0] * len(v), True
    except ZeroDivisionError:  # numpy: x/0 is inf, 0/0 NaN, both non-finite
        return [0.0] * len(v), True
    if ratio == math.inf:
        return [0.0] * len(v), True
    if ratio > 1.0:
        return [x / ratio for x in v], True
    return v, False


def _all_zero(a: list) -> bool:
    for x in a:
        if x != 0.0:
            return False
    return True


def _same(a: list, b: list) -> bool:
    """Element-wise equality as ``np.array_equal`` (NaN never equal, even to itself)."""
    for x, y in zip(a, b):
        if not x == y:
            return False
    return True


class VelocityLimiter:
    """ruckig-limited velocity tracking for ``n`` axes, nominally ``dt_s`` per update.

    ``update(target, t_s)`` returns the velocity (n,) to send for the moment ``t_s`` (see the
    module docstring for the time rules); after it, ``acceleration`` holds the corresponding
    acceleration (n,) and ``last_dt_s`` the step actually taken (s).  ``limits_hit`` says
    whether the target was clamped in velocity this cycle; ``stalls`` counts updates that
    followed a stall, ``repeats`` those that repeated the previous command.  A ruckig error
    never propagates: the limiter then brakes with the maximum allowed deceleration
    (status "error").

    The state is kept as lists of floats (what ruckig's binding takes and gives: no numpy
    round trip per cycle); ``velocity`` is its numpy mirror, updated in place.
    """

    def __init__(self, n: int, dt_s: float, max_velocity: np.ndarray, max_acceleration: np.ndarray,
                 max_jerk: np.ndarray):
        self.n = n
        self.dt_s = dt_s
        self.stall_s = 2.0 * dt_s - _TIME_EPS_S  # an interval this long: a slot without command
        self._otg = Ruckig(n, dt_s)
        self._inp = InputParameter(n)
        self._out = OutputParameter(n)
        self._inp.control_interface = ControlInterface.Velocity
        self._inp.synchronization = Synchronization.No
        self._inp.current_position = [0.0] * n
        self._inp.current_velocity = [0.0] * n
        self._inp.current_acceleration = [0.0] * n
        self._inp.target_acceleration = [0.0] * n
        self._delta_time_s = dt_s  # what ruckig's delta_time is set to
        self.velocity = np.zeros(n)
        self._v = [0.0] * n  # the velocity (list; never mutated in place: replaced)
        self._a = [0.0] * n  # the acceleration
        self.limits_hit = False
        self.errors = 0
        self.stalls = 0
        self.repeats = 0
        self.last_dt_s = dt_s
        self._t_prev_s: float | None = None  # when the last command takes effect
        self.ticks = False  # the robot applies commands on its own tick (set by the owner)
        self._v_held = [0.0] * n  # tick mode: what the robot holds until the last command applies
        self._v_prev_cmd = [0.0] * n  # tick mode: the command before the last one
        self._zeros = [0.0] * n
        # At rest with a zero target ruckig returns the same rest state (+0.0 velocity and
        # acceleration, position unchanged, Finished; checked for every sign of zero in the
        # inputs): once one such update ran, the next ones are skipped (``skip_at_rest``).
        self.skip_at_rest = True
        self._at_rest_exact = False
        self.skipped = 0
        self.set_limits(max_velocity, max_acceleration, max_jerk)

    @property
    def acceleration(self) -> np.ndarray:
        """The acceleration (n,) that goes with ``velocity`` (a new array)."""
        return np.array(self._a, dtype=float)

    def set_limits(self, max_velocity, max_acceleration, max_jerk) -> None:
        self.max_velocity = np.asarray(max_velocity, dtype=float).copy()
        self.max_acceleration = np.asarray(max_acceleration, dtype=float).copy()
        self.max_jerk = np.asarray(max_jerk, dtype=float).copy()
        self._v_max = self.max_velocity.tolist()
        self._inp.max_velocity = self._v_max
        self._inp.max_acceleration = self.max_acceleration.tolist()
        self._inp.max_jerk = self.max_jerk.tolist()
        self._at_rest_exact = False  # ruckig judges the new limits at the next update

    def reset(self, velocity: np.ndarray | None = None, acceleration: np.ndarray | None = None) -> None:
        """Restart from a measured state (e.g. after a reconnect or re-enable)."""
        v = np.zeros(self.n) if velocity is None else np.asarray(velocity, float)
        a = np.zeros(self.n) if acceleration is None else np.asarray(acceleration, float)
        self._inp.current_velocity = v.tolist()
        self._inp.current_acceleration = a.tolist()
        self.velocity[:] = v
        self._v = self.velocity.tolist()
        self._a = np.broadcast_to(a, (self.n,)).tolist()
        self._v_held = self._v  # what the robot has now
        self._v_prev_cmd = self._v
        self._at_rest_exact = False

    def took_effect(self, t_s: float) -> None:
        """The last command took effect at ``t_s`` (s, control clock) at the latest: the time
        the write returned, or for a tick robot the tick a write at that time lands on.  An
        estimate later than the truth is on the safe side (a shorter next step; for a tick
        robot, the next command taken as possibly replacing this one)."""
        if self._t_prev_s is not None and math.isfinite(t_s) and t_s > self._t_prev_s:
            # It missed the tick assumed: the robot holds the command before it until t_s.
            self._t_prev_s = t_s
            if self.ticks:
                self._v_held = self._v_prev_cmd

    def _step_s(self, t_s: float | None) -> float:
        """The ruckig step (s) for a command taking effect at ``t_s``; 0 means repeat."""
        if t_s is None:
            self._t_prev_s = None
            return self.dt_s
        prev = self._t_prev_s
        if prev is None or not math.isfinite(t_s):
            self._t_prev_s = t_s if math.isfinite(t_s) else None
            self._v_held = self._v
            return self.dt_s
        elapsed = t_s - prev
        if not elapsed > 0.0:
            if self.ticks and _same(self._v, self._v_held):
                return self.dt_s  # the pending command changed nothing: one step from both
            return 0.0
        self._t_prev_s = t_s
        if self.ticks:
            self._v_held = self._v  # the last command is in effect before t_s
        if elapsed >= self.stall_s:
            # The robot held the last command: continue from it at zero acceleration.
            self.stalls += 1
            self._inp.current_acceleration = self._zeros
            self._a = self._zeros
            return self.dt_s
        return self.dt_s if self.ticks else elapsed

    def update(self, target_velocity, t_s: float | None = None) -> np.ndarray:
        """The velocity (n,) to command for the moment ``t_s`` (s, control clock).
        ``target_velocity``: (n,) array-like, or a list of n floats (taken as is)."""
        target = target_velocity if type(target_velocity) is list else \
            np.asarray(target_velocity, float).tolist()
        if len(target) != self.n:
            raise ValueError(f"target velocity has {len(target)} axes, the limiter {self.n}")
        target, self.limits_hit = clamp_values(target, self._v_max)
        dt = self._step_s(t_s)
        if self.ticks:
            self._v_prev_cmd = self._v
        if dt == 0.0:
            self.repeats += 1
            return self.velocity
        self.last_dt_s = dt
        zero_target = _all_zero(target)
        if self._at_rest_exact and zero_target:
            self.skipped += 1  # what ruckig would return: the state it returned last time
            return self.velocity
        rest_in = zero_target and _all_zero(self._v) and _all_zero(self._a)
        inp, out = self._inp, self._out
        inp.target_velocity = target
        try:
            if dt != self._delta_time_s:
                self._otg.delta_time = self._delta_time_s = dt
            result = self._otg.update(inp, out)
        except RuckigError:
            result = Result.Error
        if result == _WORKING or result == _FINISHED:
            out.pass_to_input(inp)
            self._v = v = out.new_velocity
            self._a = a = out.new_acceleration
            self.velocity[:] = v
            self._at_rest_exact = (self.skip_at_rest and rest_in and result == _FINISHED
                                   and _all_zero(v) and _all_zero(a))
        else:
            self.errors += 1
            self._at_rest_exact = False
            self._brake(dt)
        return self.velocity

    def _brake(self, dt: float) -> None:
        # Fallback that respects the acceleration limit (jerk not guaranteed; ruckig failed).
        dv = np.clip(-self.velocity, -self.max_acceleration * dt, self.max_acceleration * dt)
        self.velocity += dv
        self._v = self.velocity.tolist()
        self._inp.current_velocity = self._v
        self._inp.current_acceleration = self._zeros
        self._a = self._zeros

    def release(self) -> None:
        """Drop the ruckig objects (after the last update).  nanobind reports ruckig objects
        still alive at interpreter exit as leaks; a long-lived owner calls this when done."""
        self._otg = self._inp = self._out = None

    @property
    def at_rest(self) -> bool:
        for x in self._v:
            if not abs(x) < 1e-9:
                return False
        for x in self._a:
            if not abs(x) < 1e-9:
                return False
        return True


_WORKING, _FINISHED = Result.Working, Result.Finished
