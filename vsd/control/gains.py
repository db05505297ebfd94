"""Gain scheduling for the control laws: adaptive gain, delay-aware gain bound, start-up blend.

All are small and cheap enough to run every control cycle.

Adaptive gain (ViSP's vpAdaptiveGain)::

    lambda(x) = (lambda_0 - lambda_inf) exp(-slope_0 x / (lambda_0 - lambda_inf)) + lambda_inf

``x = ||e||_inf``, the largest absolute component of the law's task error e (normalized image
units for the image-based laws, metres and radians for the pose-based ones).  lambda(0) =
lambda_0 (high gain near the goal, fast final convergence), lambda(inf) = lambda_inf (low
gain far from it, no large initial velocity), and slope_0 = -dlambda/dx at x = 0.

Delay-aware bound.  The law makes ``e_dot = -lambda e``; the loop runs with period T and the
command applied at step k is computed from a measurement d periods old.  With a zero-order
hold the error evolves as ``e[k+1] = e[k] - k_T e[k-d]`` with ``k_T = lambda T``, whose
characteristic polynomial is ``p(z) = z^(d+1) - z^d + k_T``.

* Stability: a root crosses the unit circle at ``z = exp(i w)`` when
  ``exp(i w d) (exp(i w) - 1) = -k_T``.  The modulus gives ``k_T = 2 sin(w/2)``, the phase
  ``w d + (pi + w)/2 = pi``, i.e. ``w = pi / (2d + 1)``.  So the loop is stable iff
  ``lambda T < 2 sin(pi / (2 (2d + 1)))``: 2 for d = 0, 1 for d = 1, 0.618 for d = 2, and
  ``~ pi / (2 d)`` for large d (the continuous ``lambda tau < pi/2`` with tau = d T).
* No oscillation: the slowest root stays real and positive while p has a real root in
  (0, 1); the two real roots merge at ``z = d/(d+1)`` (where p and p' vanish), at
  ``lambda T = d^d / (d+1)^(d+1)``: 1 for d = 0, 1/4 for d = 1, 4/27 for d = 2, and
  ``~ 1/(e d)`` for large d (the continuous ``lambda tau <= 1/e``).  Above it the error rings.

The daemon clamps to the oscillation-free bound by default (a stable-but-ringing visual servo
is not what anyone wants) and says so in telemetry (``GainDecision.clamped``).  A
fractional delay is rounded up to whole periods (conservative).  The delay to pass is the
age of the measurement when its command takes effect: frame capture -> command applied,
including the hold between frames when vision is slower than control.

Start-up continuity (Mansard & Chaumette, "Task sequencing for high-level sensor-based
control", 2007)::

    v(t) = v_law(t) - exp(-(t - t0)/tau) (v_law(t0) - v_prev(t0))

so the command starts from the previous one (zero when the servo starts) instead of jumping
to ``v_law(t0)``, and joins the law with time constant tau.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def adaptive_gain(x: float, lambda_0: float, lambda_inf: float, slope_0: float) -> float:
    """lambda(x) above; x = ||e||_inf >= 0.  lambda_0 >= lambda_inf > 0, slope_0 >= 0."""
    span = lambda_0 - lambda_inf
    if span <= 0.0:
        return lambda_0
    return span * math.exp(-slope_0 * x / span) + lambda_inf


def error_measure(e: np.ndarray) -> float:
    """The x of :func:`adaptive_gain`: ``||e||_inf`` (0 for an empty error)."""
    return float(np.abs(e).max()) if e.size else 0.0


def delay_periods(period_s: float, delay_s: float) -> int:
    """The delay in whole control periods, rounded up (>= 0)."""
    if delay_s <= 0.0:
        return 0
    return int(math.ceil(delay_s / period_s - 1e-9))


def stable_gain_bound(period_s: float, delay_s: float = 0.0) -> float:
    """Largest gain (1/s) for which the delayed discrete loop is stable:
    ``2 sin(pi / (2 (2d + 1))) / T`` (see the module docstring).  Strict: at it, the loop
    oscillates forever."""
    d = delay_periods(period_s, delay_s)
    return 2.0 * math.sin(math.pi / (2.0 * (2 * d + 1))) / period_s


def oscillation_free_gain_bound(period_s: float, delay_s: float = 0.0) -> float:
    """Largest gain (1/s) for which the delayed loop's error decays without oscillating:
    ``d^d / (d+1)^(d+1) / T`` (1/T without delay)."""
    d = delay_periods(period_s, delay_s)
    return (d ** d) / ((d + 1) ** (d + 1)) / period_s


@dataclass(frozen=True)
class GainDecision:
    """The gain a control step used: ``gain`` (1/s) after clamping, the ``requested`` one,
    the ``bound`` it was compared with and whether it was ``clamped`` (for telemetry)."""

    gain: float
    requested: float
    bound: float
    clamped: bool


def clamp_gain(gain: float, period_s: float, delay_s: float = 0.0,
               oscillation_free: bool = True) -> GainDecision:
    """Clamp ``gain`` to the delay-aware bound for this loop's period and delay."""
    if oscillation_free:
        bound = oscillation_free_gain_bound(period_s, delay_s)
    else:
        bound = stable_gain_bound(period_s, delay_s) * (1.0 - 1e-6)
    if gain > bound:
        return GainDecision(gain=bound, requested=gain, bound=bound, clamped=True)
    return GainDecision(gain=gain, requested=gain, bound=bound, clamped=False)


class StartupBlend:
    """Start-up continuity: ``v(t) = v_law(t) - exp(-(t - t0)/tau) (v_law(t0) - v_prev)``.

    Call :meth:`start` when the servo (or a new law) starts, with the command that was
    being sent (None = standing still), then :meth:`apply` every cycle.  State: only t0 and
    the offset (v_law(t0) - v_prev), captured at the first :meth:`apply` after start.
    tau = 0 disables the blend.  ``apply`` writes into a preallocated buffer (the returned
    array is reused: copy it to keep it).
    """

    def __init__(self, time_constant_s: float, size: int = 6):
        if not time_constant_s >= 0.0:
            raise ValueError(f"startup time constant must be >= 0 s, got {time_constant_s}")
        self.time_constant_s = float(time_constant_s)
        self._offset = np.zeros(size)
        self._offset_values = [0.0] * size  # _offset as floats (apply_values)
        self._prev = np.zeros(size)
        self._out = np.zeros(size)
        self._t0: float | None = None
        self._armed = False

    def start(self, v_prev: np.ndarray | None = None) -> None:
        """Arm the blend; the next :meth:`apply` fixes t0 and the offset."""
        if v_prev is None:
            self._prev.fill(0.0)
        else:
            self._prev[:] = v_prev
        self._armed = True
        self._t0 = None

    def apply(self, v_law: np.ndarray, t_s: float) -> np.ndarray:
        """The blended command at time t_s (s, any monotonic clock)."""
        if self.time_constant_s <= 0.0:
            self._out[:] = v_law
            return self._out
        self._join(v_law, t_s)
        decay = math.exp(-(t_s - self._t0) / self.time_constant_s)
        np.multiply(self._offset, -decay, out=self._out)
        self._out += v_law
        return self._out

    def _join(self, v_law, t_s: float) -> None:
        """Fix t0 and the offset at the first command after arming (``v_law - v_prev``), or from
        rest when never started; ``v_law``: (n,) array or list of floats."""
        if self._armed:
            self._t0 = t_s
            np.subtract(v_law, self._prev, out=self._offset)
            self._offset_values = self._offset.tolist()
            self._armed = False
        if self._t0 is None:  # never started: behave as started now from rest
            self._t0 = t_s
            self._offset[:] = v_law
            self._offset_values = self._offset.tolist()

    @property
    def offset(self) -> np.ndarray:
        """(n,) the offset ``v_law(t0) - v_prev`` (valid once :meth:`factor` is not None)."""
        return self._offset

    def factor(self, t_s: float) -> float | None:
        """``-exp(-(t_s - t0)/tau)`` of a blend already joined (the command at ``t_s`` is then
        ``offset * factor + v_law``), or None while the next apply still fixes t0 and the
        offset (armed, never started) or without a blend (tau = 0): the controller's compiled
        step applies the blend itself when it is not None."""
        if self.time_constant_s <= 0.0 or self._armed or self._t0 is None:
            return None
        return -math.exp(-(t_s - self._t0) / self.time_constant_s)

    def apply_values(self, v_law: list, t_s: float) -> list:
        """:meth:`apply` on a list of floats, returning a new list (the control step's
        per-cycle path: no numpy call on 6 numbers).  The same arithmetic bit for bit."""
        if self.time_constant_s <= 0.0:
            return list(v_law)
        self._join(v_law, t_s)
        nd = -math.exp(-(t_s - self._t0) / self.time_constant_s)
        return [o * nd + v for o, v in zip(self._offset_values, v_law)]
