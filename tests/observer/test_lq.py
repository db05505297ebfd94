"""The LQ servo's gains (vsd/control/lq.py): the Riccati solution, held to the delay-aware bound."""

import itertools
import math

import numpy as np
import pytest

from vsd.control.gains import oscillation_free_gain_bound
from vsd.control.lq import closed_loop_matrix, delayed_integrator, design, feedback, lq_gain


@pytest.mark.parametrize("period_s,d", list(itertools.product([1 / 500, 1 / 125, 1 / 30], range(5))))
def test_lq_gain_never_exceeds_the_delay_aware_bound(period_s, d):
    bound = oscillation_free_gain_bound(period_s, d * period_s)
    raw_over = False
    for q, r in itertools.product([1e-3, 1e2, 1e4], [1e-9, 1e-2, 1e3]):
        dsn = design(period_s, d, q, r)
        assert dsn.bound == bound
        assert dsn.gain <= bound * (1 + 1e-9), (q, r, dsn)
        assert max(abs(np.linalg.eigvals(closed_loop_matrix(dsn)))) < 1.0  # stable
        raw = -lq_gain(period_s, d, q, r)[0]
        raw_over = raw_over or raw > bound * (1 + 1e-9)
        assert dsn.clamped == (raw > bound)
        if dsn.clamped:
            assert dsn.r_used > r and dsn.gain > 0.99 * bound  # held at the bound, not far below
        else:
            assert dsn.gain == pytest.approx(raw) and dsn.r_used == r
    if d >= 1:
        assert raw_over  # the unclamped Riccati gain does exceed the bound: the clamp matters


def test_no_delay_matches_the_scalar_riccati_solution():
    T, q, r = 0.002, 50.0, 0.5
    # P^2 T^2 = q (r + T^2 P)  (scalar DARE of e[k+1] = e[k] - T u), lambda = T P / (r + T^2 P)
    P = (q * T**2 + math.sqrt(q**2 * T**4 + 4 * T**2 * q * r)) / (2 * T**2)
    assert design(T, 0, q, r).gain == pytest.approx(T * P / (r + T**2 * P), rel=1e-9)
    # small gains approach the continuous LQ gain sqrt(q / r)
    assert design(T, 0, q, r).gain == pytest.approx(math.sqrt(q / r), rel=0.01)


def test_feedback_is_minus_K_x_and_the_loop_converges():
    dsn = design(1 / 125, 2, 100.0, 1.0)
    A, B = delayed_integrator(1 / 125, 2)
    x = np.array([1.0, 0.0, 0.0])
    hist = []
    for _ in range(400):
        u = float(feedback(dsn, np.array([x[0]]), hist)[0])
        assert u == pytest.approx(float(-dsn.K @ x))
        hist = [np.array([u])] + hist[:1]
        x = A @ x + B[:, 0] * u
    assert abs(x[0]) < 1e-3


def test_bad_weights_are_refused():
    with pytest.raises(ValueError):
        lq_gain(0.002, 1, 0.0, 1.0)
    with pytest.raises(ValueError):
        delayed_integrator(0.0, 1)
