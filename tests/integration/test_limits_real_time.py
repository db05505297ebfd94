"""The daemon on the simulated arm with injected late cycles (650-960 us at 500 Hz): the
acceleration the arm applies, on the arm's own clock, stays within the limit (issue 10 item 10).

The arm's speedL ramp is made non-binding (it would otherwise hide what the daemon commands),
so the arm applies each command on the first of its 2 ms ticks after the write.  A late write
that misses the arm's tick makes the arm hold the previous command for one tick; before the
fix the next command then carried two periods' change into one tick (2x the limit).
"""

import threading
import time

import numpy as np
import pytest

from vsd.config import load_config
from vsd.runtime.daemon import Daemon

ACC = np.array([0.1, 0.1, 0.1, 0.3, 0.3, 0.3])  # low: the approach is acceleration-limited for seconds


def record_arm_ticks(arm):
    """Wrap the arm's substep so every tick's applied velocity is kept: rows (t_ns, v_b)."""
    ticks, original, recording = [], arm._step, threading.Event()
    recording.set()

    def step(target, dt):
        original(target, dt)
        if recording.is_set():
            ticks.append((arm._t_ns, arm._v_b.copy()))

    arm._step = step
    return ticks, recording


def inject_late_cycles(daemon, rng, duration_s):
    """Make the control thread late by 650-960 us, one cycle at a time, every 6-30 ms."""
    injected, t_end = [], time.monotonic() + duration_s
    while time.monotonic() < t_end:
        s = float(rng.uniform(650e-6, 960e-6))
        daemon.stall_s = s
        t_wait = time.monotonic() + 0.5
        while daemon.stall_s > 0 and time.monotonic() < t_wait:
            time.sleep(0.0005)
        injected.append(s)
        time.sleep(float(rng.uniform(0.006, 0.030)))
    return injected


@pytest.mark.timeout(60)
def test_arm_applied_acceleration_within_limit_with_late_cycles():
    cfg = load_config(None, {
        "robot": {"limits": {"acceleration": ACC.tolist()},
                  "options": {"speedl_acceleration": 100.0, "speedl_acceleration_rot": 1000.0}},
        "vision": {"process": False},
        "telemetry": {"enabled": False},
    })
    d = Daemon(cfg)
    d.start()
    try:
        ticks, recording = record_arm_ticks(d.robot)
        t_wait = time.monotonic() + 15.0  # vision start-up: until the arm is commanded to move
        while time.monotonic() < t_wait and np.max(np.abs(d.controller.limiter.velocity)) < 1e-3:
            time.sleep(0.01)
        injected = inject_late_cycles(d, np.random.default_rng(7), 4.0)
        recording.clear()  # the halt at shutdown is the arm's own business, not the limiter's
    finally:
        d.shutdown()
    t_ns = np.array([t for t, _ in ticks])
    v = np.array([u for _, u in ticks])
    dt_s = np.diff(t_ns) * 1e-9
    assert np.allclose(dt_s, 1.0 / cfg.robot.rate_hz)  # the arm's own clock, every tick
    acc = np.diff(v, axis=0) / dt_s[:, None]
    ratio = np.abs(acc) / ACC
    assert len(injected) > 100
    assert ratio.max() > 0.99  # the limit was reached while late cycles were injected
    assert ratio.max() <= 1 + 1e-6, f"arm acceleration {ratio.max():.3f}x the limit"  # before: ~2x
    assert d.controller.limiter.stalls > 10  # late writes that missed the arm's tick happened
