"""The soak's pure checks: each must be able to fail."""

from __future__ import annotations

import numpy as np

from vsd.soak import checks
from vsd.soak.checks import MotionSample
from vsd.soak.scenario import catalogue, schedule
from vsd.config import load_config


def test_reaction_in_time_late_and_missing():
    ev = [(10.00, {"event": "mode", "mode": "servoing"}),
          (10.05, {"event": "fault", "source": "robot", "reason": "x"}),
          (10.06, {"event": "mode", "mode": "fault"})]
    st = [(10.07, {"mode": "fault"})]
    ok = checks.reaction(ev, st, 10.01, "fault", "fault", 0.1)
    assert ok["ok"] and ok["event_ms"] == 40.0 and ok["mode_ms"] == 50.0
    late = checks.reaction(ev, st, 10.01, "fault", "fault", 0.03)
    assert not late["ok"]
    # a fault event without the matching mode fails (the mode never came)
    no_mode = checks.reaction(ev[:2], [], 10.01, "fault", "fault", 0.1)
    assert not no_mode["ok"] and no_mode["mode_ms"] is None
    # already in that mode when the fault took effect: not a reaction
    pre = checks.reaction(ev, [(10.0, {"mode": "fault"})] + st, 10.01, "fault", "fault", 0.1)
    assert not pre["ok"] and pre["already_in_mode"]
    # messages before the injection do not count
    assert not checks.reaction(ev, st, 10.08, "fault", "fault", 1.0)["ok"]


def _samples(v, dt=0.002, driver="daemon"):
    return [MotionSample(100.0 + i * dt, i * dt, np.array([x]), driver) for i, x in enumerate(v)]


def test_at_rest():
    moving_then_still = _samples([0.1] * 50 + [0.0] * 100)
    r = checks.at_rest(moving_then_still, 100.0 + 60 * 0.002, 100.3, 1e-3)
    assert r["ok"] and r["rest_ms"] < 0
    still_moving = _samples([0.1] * 150)
    assert not checks.at_rest(still_moving, 100.1, 100.3, 1e-3)["ok"]
    assert not checks.at_rest([], 100.1, 100.3, 1e-3)["ok"]


def test_limit_ratios_per_driver_class():
    a = 2.0  # m/s^2 ramp, limit 1.0 -> ratio 2
    v = [min(0.5, a * i * 0.002) for i in range(200)]
    r = checks.limit_ratios(_samples(v), np.array([1.0]), np.array([1.0]), None, 0.01)
    assert abs(r["acceleration_daemon"] - 2.0) < 0.05 and r["velocity"] == 0.5
    # the same ramp by the robot's own safety stop is reported, not held against the limit
    r = checks.limit_ratios(_samples(v, driver="robot"), np.array([1.0]), np.array([1.0]), None, 0.01)
    assert r["acceleration_daemon"] == 0.0 and r["robot_own_stop_peak_acceleration"] > 1.9
    r = checks.limit_ratios(_samples(v, driver="halt"), np.array([1.0]), np.array([1.0]), np.array([4.0]), 0.01)
    assert abs(r["acceleration_halt"] - 0.5) < 0.02


def test_rss_growth_and_tracebacks():
    flat = [(float(t), 100.0) for t in range(60)]
    assert checks.rss_growth(flat, 10.0)["growth_mb"] == 0.0
    leak = [(float(t), 100.0 + 0.5 * t) for t in range(60)]
    assert checks.rss_growth(leak, 10.0)["growth_mb"] > 20
    assert checks.rss_growth(flat[:15], 10.0)["growth_mb"] is None  # too short to say
    text = ("INFO fine\nTraceback (most recent call last):\n  File \"x.py\", line 1, in f\n    g()\n"
            "termios.error: (5, 'Input/output error')\nINFO after\n")
    assert checks.tracebacks(text) == ["termios.error: (5, 'Input/output error')"]
    assert checks.tracebacks("INFO all good\n") == []


def test_schedule_is_seeded_and_covers_every_fault_per_round():
    cfg = load_config(None)
    faults = catalogue("sim", cfg)
    a = schedule(faults, 3)
    b = schedule(faults, 3)
    first = [next(a) for _ in range(len(faults))]
    assert [f.name for f, _ in first] == [f.name for f, _ in (next(b) for _ in range(len(faults)))]
    assert sorted(f.name for f, _ in first) == sorted(f.name for f in faults)
    assert all(1.0 <= gap <= 2.5 for _, gap in first)
