"""The range a velocity/acceleration/jerk limit may take, for the config's hard limits and for
the operating limits a setpoint sets (one place, so both agree).

Per axis, in SI units of the command space (m/s or rad/s, and their first and second
derivatives).  Why these numbers:

* floor ``1e-4``: slower than that is no motion for any robot vsd drives (a Dynamixel velocity
  unit is 0.024 rad/s; 0.1 mm/s is below what a UR speedL visibly does), and a limit that
  small is a typo or an attack, not a setting.  Near zero the limiter's arithmetic breaks down:
  with a subnormal limit (1e-320) the direction-preserving clamp's ratio |v| / v_max overflows
  and every command becomes zero.
* ceilings ``100`` (velocity), ``1e4`` (acceleration), ``1e6`` (jerk): far above any arm or
  pan-tilt unit, and small enough that ruckig's intermediate terms (v/a, a/j, a^2/j, j dt^3)
  stay well inside double precision at every floor/ceiling combination.

tests/test_limit_bounds.py runs the limiter at every corner of these ranges (and from a state
moving at the ceiling) and checks it commands finite values within the limits, with no error.
"""

from __future__ import annotations

import numpy as np

#: quantity -> (floor, ceiling), both inclusive, per axis (SI).
LIMIT_RANGES: dict[str, tuple[float, float]] = {
    "velocity": (1e-4, 1e2),
    "acceleration": (1e-4, 1e4),
    "jerk": (1e-4, 1e6),
}

UNITS = {"velocity": "m/s or rad/s", "acceleration": "m/s^2 or rad/s^2", "jerk": "m/s^3 or rad/s^3"}


def limit_problem(quantity: str, values: np.ndarray) -> str | None:
    """None when every value of ``values`` (n,) is inside ``LIMIT_RANGES[quantity]``; otherwise
    one line naming the first offending index, e.g. ``"[2] = 1e-320 is below the floor 0.0001
    m/s or rad/s (...)"``.  The caller prefixes the key."""
    lo, hi = LIMIT_RANGES[quantity]
    for i, x in enumerate(np.asarray(values, float).reshape(-1)):
        if not np.isfinite(x):
            return f"[{i}] = {x} must be finite"
        if x < lo:
            return (f"[{i}] = {float(x)!r} is below the floor {lo:g} {UNITS[quantity]} "
                    "(below it nothing moves, and the limiter's arithmetic breaks down near 0)")
        if x > hi:
            return f"[{i}] = {float(x)!r} is above the ceiling {hi:g} {UNITS[quantity]}"
    return None
