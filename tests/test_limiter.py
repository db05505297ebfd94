"""The ruckig limiter: velocity clamp preserving direction, acceleration and jerk limits."""

import math

import numpy as np
import pytest

from vsd.control.limiter import VelocityLimiter, clamp_preserving_direction, clamp_values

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


def test_clamp_on_floats_is_the_array_clamp_bit_for_bit():
    """clamp_values (the per-cycle list path) returns what clamp_preserving_direction returns,
    including NaN and inf targets and a zero limit (zeros, clamped)."""
    rng = np.random.default_rng(11)
    cases = [rng.uniform(-2, 2, 6) for _ in range(300)] + [rng.uniform(-0.2, 0.2, 6) for _ in range(50)]
    cases += [np.array([np.nan, 0, 0, 0, 0, 0.1]), np.array([0, np.inf, 0, 0, 0, 0]),
              np.array([-np.inf, 0.1, 0, 0, 0, 0]), np.zeros(6), np.array([0.25, -0.25, 0, 0, 0, 1.0])]
    for v in cases:
        ref, ref_hit = clamp_preserving_direction(v, VMAX)
        got, hit = clamp_values(v.tolist(), VMAX.tolist())
        assert hit == ref_hit and np.array_equal(np.array(got), ref)
    vmax0 = VMAX.copy()
    vmax0[2] = 0.0
    for v in (np.full(6, 0.1), np.zeros(6)):
        with np.errstate(divide="ignore", invalid="ignore"):
            ref, ref_hit = clamp_preserving_direction(v, vmax0)
        got, hit = clamp_values(v.tolist(), vmax0.tolist())
        assert hit and ref_hit and np.array_equal(np.array(got), ref)


def test_update_refuses_a_target_of_the_wrong_size():
    lim = VelocityLimiter(6, DT, VMAX, AMAX, JMAX)
    with pytest.raises(ValueError, match="5 axes"):
        lim.update(np.zeros(5))
    with pytest.raises(ValueError, match="7 axes"):
        lim.update([0.0] * 7)
    assert lim.at_rest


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


# -- real time: late cycles, the short interval after them, stalls (issue 10 item 10) ----------

def real_time_rates(ts, vs):
    """Acceleration over each real interval between commands, and the jerk between
    consecutive intervals (difference of their mean accelerations over the distance of their
    midpoints).  ``ts`` (m,), ``vs`` (m, n); the first command is taken from rest."""
    dt = np.diff(ts)
    acc = np.diff(vs, axis=0) / dt[:, None]
    jerk = np.diff(acc, axis=0) / (0.5 * (dt[1:] + dt[:-1]))[:, None]
    return dt, acc, jerk


def late_schedule(rng, cycles, late_every=(5, 30)):
    """Command times on a 2 ms grid kept absolute, like the scheduler: a small wake-up jitter
    everywhere, and every few cycles a cycle 650-960 us late (so the next interval is short)."""
    late = np.zeros(cycles)
    k = int(rng.integers(*late_every))
    while k < cycles:
        late[k] = rng.uniform(650e-6, 960e-6)
        k += int(rng.integers(*late_every))
    return DT * np.arange(1, cycles + 1) + rng.uniform(0, 40e-6, cycles) + late


def random_targets(rng, cycles):
    targets, held = [], 0
    while len(targets) < cycles:
        held = int(rng.integers(1, 120))
        targets += [rng.uniform(-2, 2, 6)] * held
    return targets[:cycles]


@pytest.mark.parametrize("seed", range(4))
def test_late_cycles_respect_limits_over_real_time(seed):
    rng = np.random.default_rng(seed)
    ts = late_schedule(rng, 3000)
    targets = random_targets(rng, ts.size)
    lim = VelocityLimiter(6, DT, VMAX, AMAX, JMAX)
    vs = np.array([lim.update(t, t_s).copy() for t, t_s in zip(targets, ts)])
    assert lim.stalls == 0
    dt, acc, jerk = real_time_rates(ts, vs)
    assert dt.min() < 0.7 * DT and dt.max() > 1.3 * DT  # the schedule has both kinds of interval
    assert np.all(np.abs(vs) <= VMAX * (1 + 1e-9))
    acc_ratio = float(np.max(np.abs(acc) / AMAX))  # before the fix: 1.93-1.97
    jerk_ratio = float(np.max(np.abs(jerk) / JMAX))
    assert acc_ratio <= 1 + 1e-9
    assert jerk_ratio <= 1 + 1e-6
    assert acc_ratio > 0.99  # the limit was actually reached


def test_without_times_each_update_is_one_period():
    lim = VelocityLimiter(6, DT, VMAX, AMAX, JMAX)
    vs = run(lim, [np.full(6, 1.0)] * 50)
    check_limits(vs)
    assert lim.last_dt_s == DT


def test_stall_is_stepped_as_one_period_from_the_held_command():
    lim = VelocityLimiter(6, DT, VMAX, AMAX, JMAX)
    target = np.array([1.0, -1.0, 1.0, 3.0, -3.0, 3.0])
    t = 0.0
    for _ in range(40):  # accelerating at the limit on the translation axes
        t += DT
        lim.update(target, t)
    v_before = lim.velocity.copy()
    assert np.max(np.abs(lim.acceleration[:3])) == pytest.approx(1.0)
    t += 0.1  # a 100 ms stall: a step worth 100 ms would be 0.1 m/s at once
    v_after = lim.update(target, t).copy()
    assert lim.stalls == 1 and lim.last_dt_s == DT
    # One period from the held command at zero acceleration: jerk-limited from a = 0.
    assert np.all(np.abs(v_after - v_before) <= JMAX * DT * DT / 2 * (1 + 1e-9))
    ts, vs = [t], [v_after]
    for _ in range(200):
        t += DT
        ts.append(t)
        vs.append(lim.update(target, t).copy())
    _dt, acc, jerk = real_time_rates(np.array(ts), np.array(vs))
    assert np.all(np.abs(acc) <= AMAX * (1 + 1e-9))
    assert np.all(np.abs(jerk) <= JMAX * (1 + 1e-6))


def test_interval_of_two_periods_is_a_missed_tick_and_zero_interval_repeats():
    """A robot that applies commands on its own tick: effect times are whole ticks apart.
    Two ticks apart means the robot held the previous command on the tick between."""
    lim = VelocityLimiter(6, DT, VMAX, AMAX, JMAX)
    t = 5.0
    for _ in range(30):
        t += DT
        lim.update(np.full(6, 1.0), t)
    v0 = lim.velocity.copy()
    v1 = lim.update(np.full(6, 1.0), t + 2 * DT).copy()
    assert lim.stalls == 1
    assert np.all(np.abs(v1 - v0) <= JMAX * DT * DT / 2 * (1 + 1e-9))
    v2 = lim.update(np.full(6, 1.0), t + 2 * DT).copy()  # replaces it before the same tick
    np.testing.assert_array_equal(v2, v1)
    lim.update(np.full(6, 1.0), t + 3 * DT)
    assert lim.last_dt_s == pytest.approx(DT)


def test_bad_times_never_move_the_command_by_more_than_a_period():
    lim = VelocityLimiter(6, DT, VMAX, AMAX, JMAX)
    lim.update(np.full(6, 1.0), 1.0)
    for t_s in (float("nan"), float("inf"), 0.5, 1.0):
        v_prev = lim.velocity.copy()
        v = lim.update(np.full(6, 1.0), t_s)
        assert np.all(np.abs(v - v_prev) <= AMAX * DT * (1 + 1e-9))
    assert np.all(np.isfinite(lim.velocity))


# -- a robot that applies commands on its own tick ------------------------------------------

def tick_after(t_s, phase_s):
    """The first robot tick strictly after ``t_s`` (ticks at phase + k DT)."""
    return phase_s + DT * (np.floor((t_s - phase_s) / DT) + 1)


def run_tick_robot(lim, targets, update_s, write_s, phase_s, report=True):
    """Drive ``lim`` like the daemon does for a tick robot; return the velocity the robot
    applies on each of its ticks (the last command written before the tick)."""
    lim.ticks = True
    writes = []
    for target, u, w in zip(targets, update_s, write_s):
        v = lim.update(target, tick_after(u, phase_s)).copy()
        writes.append((w, v))
        if report:
            lim.took_effect(tick_after(w, phase_s))
    w_s = np.array([w for w, _ in writes])
    ticks = phase_s + DT * np.arange(np.ceil((w_s[0] - phase_s) / DT), np.floor((w_s[-1] - phase_s) / DT) + 1)
    idx = np.searchsorted(w_s, ticks, side="left") - 1  # last write strictly before the tick
    return np.array([writes[i][1] for i in idx])


def tick_schedule(rng, cycles, latency_s):
    """Update times on the 2 ms grid with late cycles (650-960 us), and write times after them."""
    update_s = late_schedule(rng, cycles)
    return update_s, update_s + latency_s


@pytest.mark.parametrize("seed", range(4))
def test_tick_robot_never_sees_more_than_one_period_of_change(seed):
    """Writes land 5-40 us after the update, and now and then 0.3-1.2 ms after it (the GIL or
    a preemption between the limiter and the write): wherever the robot's tick falls, no tick
    changes the velocity by more than max_acceleration * period."""
    rng = np.random.default_rng(10 + seed)
    n = 3000
    latency = rng.uniform(5e-6, 40e-6, n)
    slow = rng.random(n) < 0.05
    latency[slow] = rng.uniform(0.3e-3, 1.2e-3, slow.sum())
    update_s, write_s = tick_schedule(rng, n, latency)
    lim = VelocityLimiter(6, DT, VMAX, AMAX, JMAX)
    u = run_tick_robot(lim, random_targets(rng, n), update_s, write_s, phase_s=rng.uniform(0, DT))
    ratio = np.max(np.abs(np.diff(u, axis=0)) / (AMAX * DT))
    assert ratio <= 1 + 1e-9, ratio  # before: 2x (a late write that missed the tick)
    assert ratio > 0.99
    assert lim.repeats > 0  # some writes did miss the tick they were computed for


def test_tick_robot_keeps_moving_when_every_write_lands_just_after_the_tick():
    """The robot's tick always between the limiter's update and the write: the limiter cannot
    see it coming, must not hold the velocity for good, and still stays within the limit."""
    n = 1500
    update_s = DT * np.arange(1, n + 1) + 0.3e-3
    write_s = update_s + 0.2e-3
    lim = VelocityLimiter(6, DT, VMAX, AMAX, JMAX)
    u = run_tick_robot(lim, [np.full(6, 10.0)] * (n // 2) + [np.zeros(6)] * (n - n // 2),
                       update_s, write_s, phase_s=0.4e-3)
    assert np.max(np.abs(np.diff(u, axis=0)) / (AMAX * DT)) <= 1 + 1e-9
    assert np.allclose(u[n // 2 - 50], 0.25)  # reached the clamped target (at half the acceleration)
    assert np.allclose(u[-1], 0.0)  # and braked to rest


def test_tick_robot_without_reports_is_what_failed():
    """Without took_effect (predicted ticks only) a write landing after the predicted tick
    puts two periods' change into one tick: the reason for the report after the write."""
    rng = np.random.default_rng(20)
    n = 3000
    latency = np.where(rng.random(n) < 0.05, 0.8e-3, 20e-6)
    update_s, write_s = tick_schedule(rng, n, latency)
    lim = VelocityLimiter(6, DT, VMAX, AMAX, JMAX)
    u = run_tick_robot(lim, [np.full(6, 10.0)] * 300 + [np.zeros(6)] * (n - 300), update_s, write_s,
                       phase_s=1.0e-3, report=False)
    assert np.max(np.abs(np.diff(u, axis=0)) / (AMAX * DT)) > 1.5


# -- a robot that applies a command when it receives it, with a latency before the write ------

def run_receipt_robot(lim, targets, update_s, latency_s, report=True):
    """Receptions ``update + latency`` (never before the previous write returned); returns the
    reception times and the commands.  ``took_effect`` gets the time the write returned."""
    received_s, vs, t_free = [], [], -np.inf
    for target, u, lat in zip(targets, update_s, latency_s):
        u = max(u, t_free)  # a write that overran delays the next cycle
        v = lim.update(target, u).copy()
        r = u + lat
        t_free = r + 3e-6  # the write returns a little after the reception
        if report:
            lim.took_effect(t_free)
        received_s.append(r)
        vs.append(v)
    return np.array(received_s), np.array(vs)


@pytest.mark.parametrize("report", [True, False])
def test_receipt_robot_limits_hold_whatever_the_write_latency(report):
    """Late cycles (650-960 us) and a latency from the limiter's update to the write of 5-40 us,
    now and then 0.3-1.2 ms (GIL, preemption): over the real intervals between receptions the
    acceleration limit holds when the write is reported (without it: what the daemon did
    before, here up to ~2x)."""
    rng = np.random.default_rng(30)
    n = 3000
    latency = rng.uniform(5e-6, 40e-6, n)
    slow = rng.random(n) < 0.05
    latency[slow] = rng.uniform(0.3e-3, 1.2e-3, slow.sum())
    lim = VelocityLimiter(6, DT, VMAX, AMAX, JMAX)
    r, vs = run_receipt_robot(lim, random_targets(rng, n), late_schedule(rng, n), latency, report)
    ratio = np.max(np.abs(np.diff(vs, axis=0)) / np.diff(r)[:, None] / AMAX)
    if report:
        assert 0.99 < ratio <= 1 + 1e-9
    else:
        assert ratio > 1.2


def _bits(v):
    return [math.copysign(1.0, x) for x in v], list(v)


@pytest.mark.parametrize("ticks", [False, True])
def test_skipping_ruckig_at_rest_changes_nothing(ticks):
    """At rest with a zero target the update is skipped; velocity, acceleration (signs of zero
    included), counters and every later command are those of a limiter that always calls
    ruckig, through rest phases, NaN targets, stalls, repeats, resets and new limits."""
    rng = np.random.default_rng(21)
    a = VelocityLimiter(6, DT, VMAX, AMAX, JMAX)
    b = VelocityLimiter(6, DT, VMAX, AMAX, JMAX)
    b.skip_at_rest = False
    a.ticks = b.ticks = ticks
    t = 0.0
    for k in range(6000):
        phase = (k // 300) % 4
        if phase == 0:
            target = rng.uniform(-0.3, 0.3, 6)
        elif phase == 1:
            target = np.zeros(6) if k % 7 else -np.zeros(6)
        elif phase == 2:
            target = np.full(6, np.nan) if k % 50 == 0 else np.zeros(6)
        else:
            target = rng.uniform(-1e-3, 1e-3, 6) if k % 100 < 30 else np.zeros(6)
        if k % 997 == 0:
            a.reset(np.full(6, -0.0), None)
            b.reset(np.full(6, -0.0), None)
        if k % 1499 == 0:
            a.set_limits(VMAX, AMAX * 0.5, JMAX)
            b.set_limits(VMAX, AMAX * 0.5, JMAX)
        t += DT * (3.0 if k % 211 == 0 else (0.0 if k % 173 == 0 else 1.0))  # stalls, repeats
        va, vb = a.update(target, t), b.update(target, t)
        assert _bits(va) == _bits(vb), k
        assert _bits(a.acceleration) == _bits(b.acceleration), k
        a.took_effect(t + DT * 0.5 if k % 13 == 0 else t)
        b.took_effect(t + DT * 0.5 if k % 13 == 0 else t)
    assert (a.stalls, a.repeats, a.errors, a.limits_hit) == (b.stalls, b.repeats, b.errors, b.limits_hit)
    assert a.skipped > 500 and b.skipped == 0
