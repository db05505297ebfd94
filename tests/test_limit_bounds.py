"""The limit ranges of vsd/control/limit_bounds.py: the limiter works at every corner of them,
and fails (zeroes every command) below the floor, which is why the floor exists."""

import itertools
import warnings

import numpy as np
import pytest

from vsd.control.limit_bounds import LIMIT_RANGES, limit_problem
from vsd.control.limiter import VelocityLimiter

CORNERS = list(itertools.product(*[LIMIT_RANGES[q] for q in ("velocity", "acceleration", "jerk")]))


def drive(v_max, a_max, j_max, dt_s, target, v0=0.0, steps=40):
    lim = VelocityLimiter(1, dt_s, np.array([v_max]), np.array([a_max]), np.array([j_max]))
    lim.reset(np.array([v0]))
    vs, accs = [], []
    for _ in range(steps):
        vs.append(float(lim.update(np.array([target]))[0]))
        accs.append(float(lim.acceleration[0]))
    errors = lim.errors
    lim.release()
    return np.array(vs), np.array(accs), errors


@pytest.mark.parametrize("v_max, a_max, j_max", CORNERS)
@pytest.mark.parametrize("dt_s", [0.0005, 0.002, 1.0])  # 2 kHz, 500 Hz, 1 Hz: the config's rate range
def test_limiter_is_sound_at_every_corner_of_the_ranges(v_max, a_max, j_max, dt_s):
    for target, v0 in [(1e3, 0.0), (-1e3, 0.0), (1e-9, 0.0), (0.0, 100.0), (-1e3, 100.0)]:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # an overflow in the clamp would raise here
            vs, accs, errors = drive(v_max, a_max, j_max, dt_s, target, v0)
        assert errors == 0
        assert np.all(np.isfinite(vs)) and np.all(np.isfinite(accs))
        assert np.all(np.abs(vs) <= max(v_max, abs(v0)) * (1 + 1e-9))
        assert np.all(np.abs(accs) <= a_max * (1 + 1e-6))
        if v0 == 0.0 and abs(target) >= 1e-3:
            assert vs[-1] * np.sign(target) > 0.0  # it does move toward the target
        if v0 > 0.0:
            assert vs[-1] < v0  # and brakes from the ceiling speed


def test_below_the_floor_the_limiter_zeroes_every_command():
    # why the floor: a subnormal velocity limit overflows the clamp's ratio -> zero command
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        vs, _, _ = drive(1e-320, 1.0, 20.0, 0.002, 0.05)
    assert np.all(vs == 0.0)


@pytest.mark.parametrize("quantity", sorted(LIMIT_RANGES))
def test_limit_problem_names_the_index_and_the_bound(quantity):
    lo, hi = LIMIT_RANGES[quantity]
    assert limit_problem(quantity, np.array([lo, hi])) is None
    assert limit_problem(quantity, np.array([lo, 1e-320])).startswith("[1] = 1e-320 is below the floor")
    assert limit_problem(quantity, np.array([hi * 2])).startswith("[0] = ")
    assert "ceiling" in limit_problem(quantity, np.array([hi * 2]))
    assert "finite" in limit_problem(quantity, np.array([np.nan]))
