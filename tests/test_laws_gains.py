"""Adaptive gain, the delay-aware gain bound (against the roots of the loop's polynomial and
in closed loop with a simulated delay), and start-up continuity."""

import math

import numpy as np
import pytest

from vsd.control.gains import (StartupBlend, adaptive_gain, clamp_gain, delay_periods,
                               error_measure, oscillation_free_gain_bound, stable_gain_bound)
from vsd.sim.cases import builtin_case
from vsd.sim.closed_loop import GainSchedule, simulate


def test_adaptive_gain_shape():
    l0, linf, slope = 4.0, 0.4, 30.0
    assert math.isclose(adaptive_gain(0.0, l0, linf, slope), l0)
    assert math.isclose(adaptive_gain(1e6, l0, linf, slope), linf)
    h = 1e-7
    d = (adaptive_gain(h, l0, linf, slope) - adaptive_gain(0.0, l0, linf, slope)) / h
    assert math.isclose(d, -slope, rel_tol=1e-4)
    xs = np.linspace(0, 1, 50)
    lam = [adaptive_gain(x, l0, linf, slope) for x in xs]
    assert all(a > b for a, b in zip(lam, lam[1:]))
    assert adaptive_gain(0.3, 1.0, 1.0, 5.0) == 1.0  # constant when lambda_0 == lambda_inf
    assert error_measure(np.array([0.1, -0.5, 0.2])) == 0.5


def _roots(k_T, d):
    # z^(d+1) - z^d + k_T
    coeffs = np.zeros(d + 2)
    coeffs[0], coeffs[1], coeffs[-1] = 1.0, -1.0, k_T
    if d == 0:
        coeffs = np.array([1.0, -1.0 + k_T])
    return np.roots(coeffs)


@pytest.mark.parametrize("d", [0, 1, 2, 3, 5, 8])
def test_bounds_match_the_roots_of_the_delayed_loop(d):
    T = 0.002
    k_stable = stable_gain_bound(T, d * T) * T
    k_free = oscillation_free_gain_bound(T, d * T) * T
    assert np.abs(_roots(0.999 * k_stable, d)).max() < 1.0
    assert np.abs(_roots(1.001 * k_stable, d)).max() > 1.0
    # oscillation-free: the dominant (largest-modulus) root is real and positive
    r = _roots(0.999 * k_free, d)
    dom = r[np.argmax(np.abs(r))]
    assert abs(dom.imag) < 1e-6 and dom.real > 0
    r = _roots(1.01 * k_free, d)
    dom = r[np.argmax(np.abs(r))]
    assert abs(dom.imag) > 1e-6 or dom.real < 0  # complex pair or (d = 0) sign alternation
    # the continuous limits for long delays
    if d >= 5:
        assert math.isclose(k_stable * d, math.pi / 2, rel_tol=0.1)
        assert math.isclose(k_free * d, 1 / math.e, rel_tol=0.1)


def test_clamp_and_fractional_delay():
    assert delay_periods(0.002, 0.0) == 0
    assert delay_periods(0.002, 0.0041) == 3  # rounded up
    assert delay_periods(0.002, 0.004) == 2
    dec = clamp_gain(20.0, 0.01, 0.02)
    assert dec.clamped and dec.gain == dec.bound == pytest.approx(4 / 27 / 0.01)
    dec = clamp_gain(1.0, 0.01, 0.02)
    assert not dec.clamped and dec.gain == 1.0
    dec = clamp_gain(100.0, 0.01, 0.02, oscillation_free=False)
    assert dec.clamped and dec.gain < stable_gain_bound(0.01, 0.02)


def _progress(r):
    """Signed fraction of the way left to the goal along the initial direction (PBVS moves on
    that line, so this is the scalar the delayed recurrence acts on)."""
    P = np.array(r.camera_positions)
    goal = np.array(r.w_T_cd)[:3, 3]
    d0 = P[0] - goal
    return (P - goal) @ d0 / (d0 @ d0)


@pytest.mark.parametrize("law", ["pbvs", "ibvs"])
def test_delay_aware_clamp_removes_the_oscillation(law):
    case = builtin_case("general")
    dt, delay = 0.05, 3                      # 150 ms of latency at a 50 ms period
    gain = 6.0                               # lambda T = 0.3: stable (< 0.445) but ringing (> 0.105)
    plain = simulate(case, law, gain=GainSchedule(gain=gain), dt=dt, delay_iterations=delay,
                     max_iterations=600)
    clamped = simulate(case, law, gain=GainSchedule(gain=gain, delay_aware=True), dt=dt,
                       delay_iterations=delay, max_iterations=600)
    assert clamped.gain_clamped and clamped.gain_bound == pytest.approx(27 / 256 / dt)
    assert clamped.converged
    err_c = np.array(clamped.feature_error_px)
    if law == "pbvs":
        p_plain, p_clamped = _progress(plain), _progress(clamped)
        crossings = lambda p: int(np.count_nonzero(np.diff(np.sign(p)) != 0))
        assert p_plain.min() < -0.05 and crossings(p_plain) >= 3  # rings about the goal
        # with the clamp: at most one tiny overshoot (the rotation, also delayed, bends the
        # path slightly off the line), no ringing
        assert p_clamped.min() > -0.01 and crossings(p_clamped) <= 1
    else:
        # IBVS is not linear far from the goal; judge the approach: once within 20 px the
        # clamped error only falls, the unclamped one rises again and again (rings)
        tail_c = err_c[np.argmax(err_c < 20.0):]
        err_p = np.array(plain.feature_error_px)
        tail_p = err_p[np.argmax(err_p < 20.0):]
        assert np.all(np.diff(tail_c) <= 1e-9)
        assert np.count_nonzero(np.diff(tail_p) > 1e-6) >= 3


def test_unclamped_gain_beyond_the_stability_bound_diverges_and_clamp_saves_it():
    case = builtin_case("general")
    dt, delay = 0.05, 3
    plain = simulate(case, "pbvs", gain=10.0, dt=dt, delay_iterations=delay, max_iterations=300)
    assert not plain.converged  # lambda T = 0.5 > 0.445: growing oscillation
    clamped = simulate(case, "pbvs", gain=GainSchedule(gain=10.0, delay_aware=True), dt=dt,
                       delay_iterations=delay, max_iterations=300)
    assert clamped.converged


def test_startup_blend_is_continuous_and_joins_the_law():
    b = StartupBlend(0.1)
    b.start(None)
    v_law = np.array([1.0, -2.0, 0.5, 0.1, 0.0, -0.3])
    out = [b.apply(v_law, t).copy() for t in np.arange(0, 1.0, 0.002)]
    assert np.allclose(out[0], 0.0)
    steps = np.abs(np.diff(np.array(out), axis=0)).max()
    assert steps < 0.05 * np.abs(v_law).max()
    assert np.allclose(out[-1], v_law, atol=1e-3 * np.abs(v_law).max())
    # switching laws: starts from the previous command
    prev = np.array([0.2, 0.2, 0.2, 0.0, 0.0, 0.0])
    b.start(prev)
    assert np.allclose(b.apply(v_law, 5.0), prev)
    # tau = 0: pass-through
    b0 = StartupBlend(0.0)
    b0.start()
    assert np.allclose(b0.apply(v_law, 0.0), v_law)
    with pytest.raises(ValueError):
        StartupBlend(-1.0)


@pytest.mark.parametrize("tau", [0.1, 0.0])
def test_startup_blend_on_floats_is_the_array_blend_bit_for_bit(tau):
    """apply_values (the control step's list path) gives exactly what apply gives, through
    start, restart from a previous command, and a never-started blend."""
    rng = np.random.default_rng(5)
    a, b = StartupBlend(tau), StartupBlend(tau)
    ts = np.cumsum(rng.uniform(0.0, 0.004, 400))
    for k, t in enumerate(ts):
        if k in (50, 200):
            prev = rng.normal(size=6)
            a.start(prev)
            b.start(prev)
        v = rng.normal(size=6) * 10.0 ** rng.integers(-12, 2)
        ref = a.apply(v, t)
        got = b.apply_values(v.tolist(), t)
        assert type(got) is list and np.array_equal(np.array(got), ref)
        assert [math.copysign(1.0, x) for x in got] == [math.copysign(1.0, x) for x in ref]


def test_startup_blend_factor_is_none_until_joined_then_the_decay():
    b = StartupBlend(0.1)
    assert b.factor(0.0) is None  # never started
    b.start(np.zeros(6))
    assert b.factor(0.0) is None  # armed: the next apply fixes t0 and the offset
    v = np.array([1.0, -2.0, 0.5, 0.1, 0.0, -0.3])
    b.apply_values(v.tolist(), 1.0)
    f = b.factor(1.05)
    assert f == -math.exp(-(1.05 - 1.0) / 0.1)
    assert np.array_equal(np.array(b.apply_values(v.tolist(), 1.05)), b.offset * f + v)
    assert StartupBlend(0.0).factor(1.0) is None


def test_startup_command_is_continuous_in_closed_loop():
    case = builtin_case("general")
    raw = simulate(case, "ibvs", gain=2.0, dt=0.01, max_iterations=400)
    smooth = simulate(case, "ibvs", gain=GainSchedule(gain=2.0, startup_time_constant_s=0.2),
                      dt=0.01, max_iterations=800)
    c_raw, c_smooth = np.array(raw.command), np.array(smooth.command)
    jump_raw = np.linalg.norm(c_raw[0])                   # from rest to the first command
    jump_smooth = max(np.linalg.norm(c_smooth[0]),
                      np.linalg.norm(np.diff(c_smooth, axis=0), axis=1).max())
    assert np.linalg.norm(c_smooth[0]) < 1e-12
    assert jump_smooth < 0.1 * jump_raw
    assert smooth.converged


def test_adaptive_gain_in_closed_loop_rises_towards_lambda_0_near_the_goal():
    case = builtin_case("general")
    sched = GainSchedule(gain=1.0, adaptive=(2.0, 0.5, 20.0))
    r = simulate(case, "ibvs", gain=sched, max_iterations=600)
    assert r.converged
    g = np.array(r.gain_used)
    assert g[0] < 0.7 and g[-1] > 1.9          # low far away, high near the goal
    assert np.all(np.diff(g[20:]) >= -1e-9)    # rising as the error falls
    fixed = simulate(case, "ibvs", gain=0.5, max_iterations=600)
    assert r.iterations < fixed.iterations     # faster than the far-away gain alone
