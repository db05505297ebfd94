"""Recorded versus replayed values: the first divergence beyond a tolerance.  Pure."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Divergence:
    """The first recorded value the replay did not reproduce: the ``cycle`` number, its time
    ``t_s`` (s since t0), the ``field`` (e.g. ``command[3]``, ``measurement.points_px[2][0]``)
    and both values."""

    cycle: int
    t_s: float
    field: str
    recorded: float
    replayed: float

    def to_json(self) -> dict:
        return {"cycle": self.cycle, "t_s": self.t_s, "field": self.field,
                "recorded": _num(self.recorded), "replayed": _num(self.replayed),
                "difference": _num(abs(self.replayed - self.recorded))}

    def line(self) -> str:
        return (f"cycle {self.cycle} (t = {self.t_s:.6f} s): {self.field} recorded {self.recorded!r}, "
                f"replayed {self.replayed!r} (difference {abs(self.replayed - self.recorded):.3g})")


def _num(x: float):
    x = float(x)
    return x if np.isfinite(x) else None


def first_difference(recorded, replayed, tol: float) -> tuple[int, ...] | None:
    """Index of the first element (row-major) where |replayed - recorded| > ``tol`` or where
    exactly one of them is not finite (both NaN counts as equal); None when all agree."""
    a = np.asarray(recorded, float)
    b = np.asarray(replayed, float)
    if a.shape != b.shape:
        return (-1,)
    both_nan = np.isnan(a) & np.isnan(b)
    with np.errstate(invalid="ignore"):
        bad = ~both_nan & ~(np.abs(b - a) <= tol)
    if not bad.any():
        return None
    return tuple(int(i) for i in np.unravel_index(int(np.argmax(bad.reshape(-1))), a.shape))


def field_name(name: str, index: tuple[int, ...]) -> str:
    return name + "".join(f"[{i}]" for i in index)


def max_abs_difference(recorded: np.ndarray, replayed: np.ndarray) -> float:
    """max |replayed - recorded| over the finite pairs (0.0 for none)."""
    a = np.asarray(recorded, float)
    b = np.asarray(replayed, float)
    d = np.abs(b - a)
    d = d[np.isfinite(d)]
    return float(d.max()) if d.size else 0.0
