"""The deceleration check the daemon tests of tests/safety share."""

from __future__ import annotations

import numpy as np


def assert_decelerates_within_limits(r: dict, window: int = 25, factor: float = 1.0, overrides_ok: bool = False) -> None:
    """Over windows of ``window`` cycles the command changes by at most a * (window + 4 ms of
    timing jitter): the limiter's acceleration limit, from the logged commands.  A window with a
    stall of the control thread in it (a gap of more than 2.5 periods between commands: the
    robot held the last command meanwhile and went farther than planned, so the output check may
    have had to clip) is left out; every "override" (the output check needed more than one
    period's acceleration to hold the boundary) must have such a stall to explain it.  On a quiet machine there are none.  ``factor`` > 1 and
    ``overrides_ok``: a known shortfall, the caller says which (the UR joint limit)."""
    log, a = r["log"], r["cfg"].robot.limits.acceleration
    period = 1.0 / r["cfg"].robot.rate_hz
    w = window
    gap = np.diff(log[:, 0]) > 2.5 * period
    stalls = int(gap.sum())
    has_stall = np.convolve(gap.astype(int), np.ones(w, dtype=int), mode="valid") > 0  # windows [i, i+w]
    dv = np.abs(log[w:, 1:] - log[:-w, 1:])[~has_stall]
    dt = (log[w:, 0] - log[:-w, 0])[:, None][~has_stall]
    assert dv.shape[0] > 0.5 * (log.shape[0] - w), f"{stalls} stalls: too few clean windows"
    assert np.all(dv <= factor * a * (dt + 0.004) + 1e-9), float(np.max(dv / (dt + 0.004) / a))
    if not overrides_ok:
        assert r["safety"]["overrides"] <= stalls, (r["safety"]["overrides"], stalls)
