"""The ruckig limiter: velocity clamp preserving direction, acceleration and jerk limits."""

import numpy as np
import pytest

from vsd.control.limiter import VelocityLimiter, clamp_preserving_direction

DT = 0.002
VMAX = np.array([0.25, 0.25, 0.25, 1.0, 1.0, 1.0])
AMAX = np.array([1.0, 1.0, 1.0, 3.0, 3.0, 3.0])
JMAX = np.array([20.0, 20.0, 20.0, 60.0, 60.0, 60.0])


def run(lim, targets):
    vs = []
    for t in targets:
        vs.append(lim.update(t).copy())
    return np.array(vs)


def check_limits(vs, tol=1e-6):
    assert np.all(np.abs(vs) <= VMAX * (1 + tol) + 1e-12)
    acc = np.diff(np.vstack([np.zeros(6), vs]), axis=0) / DT
    assert np.all(np.abs(acc) <= AMAX * (1 + 1e-3) + 1e-9)
    jerk = np.diff(np.vstack([np.zeros(6), acc]), axis=0) / DT
    assert np.all(np.abs(jerk) <= JMAX * (1 + 1e-2) + 1e-6)


def test_clamp_preserves_direction():
    v, clamped = clamp_preserving_direction(np.array([1.0, 0.5, 0, 0, 0, 2.0]), VMAX)
    assert clamped
    assert np.all(np.abs(v) <= VMAX + 1e-12)
    np.testing.assert_allclose(v / np.linalg.norm(v), np.array([1.0, 0.5, 0, 0, 0, 2.0]) / np.linalg.norm([1, 0.5, 2]))


def test_reaches_clamped_target_within_all_limits_and_stops_to_rest():
    lim = VelocityLimiter(6, DT, VMAX, AMAX, JMAX)
    target = np.array([1.0, -0.5, 0.1, 0.0, 0.3, -3.0])
    vs = run(lim, [target] * 1000)
    check_limits(vs)
    expected, _ = clamp_preserving_direction(target, VMAX)
    np.testing.assert_allclose(vs[-1], expected, atol=1e-9)
    stop = run(lim, [np.zeros(6)] * 1000)
    check_limits(np.vstack([vs, stop]))  # limits hold across the switch too
    assert lim.at_rest


def test_random_targets_never_exceed_limits():
    rng = np.random.default_rng(3)
    lim = VelocityLimiter(6, DT, VMAX, AMAX, JMAX)
    targets = []
    for _ in range(40):
        targets += [rng.uniform(-2, 2, 6)] * int(rng.integers(1, 60))
    check_limits(run(lim, targets))


def test_nan_target_is_refused_and_brakes():
    lim = VelocityLimiter(6, DT, VMAX, AMAX, JMAX)
    run(lim, [np.full(6, 0.1)] * 300)
    vs = run(lim, [np.full(6, np.nan)] * 400)
    assert np.all(np.isfinite(vs))
    assert lim.at_rest


@pytest.mark.parametrize("axis", range(6))
def test_tightened_limits_apply(axis):
    lim = VelocityLimiter(6, DT, VMAX, AMAX, JMAX)
    lim.set_limits(VMAX / 2, AMAX, JMAX)
    t = np.zeros(6)
    t[axis] = 10.0
    vs = run(lim, [t] * 800)
    assert abs(vs[-1, axis]) == pytest.approx(VMAX[axis] / 2)
