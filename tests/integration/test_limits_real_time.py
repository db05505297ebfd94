"""The daemon on the simulated arm with injected late cycles (650-960 us at 500 Hz): the
acceleration the robot sees stays within the limit over real time (issue 10 item 10).

The arm's speedL ramp is made non-binding (it would otherwise hide what the daemon commands).
Two ways a robot applies commands, both measured on the robot's side:

* on its own tick (the sim arm as shipped: the first 2 ms substep after the write).  A late
  write that misses the arm's tick makes the arm hold the previous command for one tick;
  before the fix the next command then carried two periods' change into one tick (2-3x).
* on receipt (the same arm declaring no tick, like a Dynamixel on the bus write): the
  acceleration over the real interval between two receptions; before the fix the short
  interval after a late cycle got a whole period's change (1.4-2.7x measured).
"""

import threading
import time

import numpy as np
import pytest

from vsd import registry
from vsd.config import load_config
from vsd.runtime.daemon import Daemon
from vsd.sim_drivers.sim_arm import SimArm

ACC = np.array([0.1, 0.1, 0.1, 0.3, 0.3, 0.3])  # low: the approach is acceleration-limited for seconds


class OnReceiptArm(SimArm):
    """The sim arm declaring no tick (the daemon then takes commands as applied on the write),
    keeping each command with the time it was received (in write_command)."""

    command_effect_ns = None

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.received = []

    def write_command(self, cmd) -> None:
        t_ns = self._clock_ns()
        super().write_command(cmd)
        self.received.append((t_ns, np.array(cmd.values, float)))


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


def inject_late_cycles(daemon, rng, count=120, max_s=15.0):
    """Make the control thread late by 650-960 us, one cycle at a time, every 6-30 ms, ``count``
    times (or for ``max_s``: the loop runs slower when the machine is loaded)."""
    injected, t_end = [], time.monotonic() + max_s
    while len(injected) < count and time.monotonic() < t_end:
        s = float(rng.uniform(650e-6, 960e-6))
        daemon.stall_s = s
        t_wait = time.monotonic() + 0.5
        while daemon.stall_s > 0 and time.monotonic() < t_wait:
            time.sleep(0.0005)
        injected.append(s)
        time.sleep(float(rng.uniform(0.006, 0.030)))
    return injected


def run_daemon(driver: str, seed: int):
    """Start the daemon on ``driver``, wait until it commands motion, inject late cycles;
    returns (daemon, cfg, number injected, arm tick records)."""
    cfg = load_config(None, {
        "robot": {"driver": driver, "limits": {"acceleration": ACC.tolist()},
                  # the arm's command watchdog would stop it at once (100 m/s^2) when this
                  # loaded machine starves the control thread for 0.1 s: the arm's doing, not the limiter's
                  "options": {"speedl_acceleration": 100.0, "speedl_acceleration_rot": 1000.0,
                              "watchdog_s": 5.0}},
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
        received = getattr(d.robot, "received", [])
        received.clear()
        ticks.clear()
        injected = inject_late_cycles(d, np.random.default_rng(seed))
        recording.clear()  # the halt at shutdown is the arm's own business, not the limiter's
        d.robot.received = list(received)
    finally:
        d.shutdown()
    return d, cfg, len(injected), ticks


@pytest.mark.timeout(60)
def test_arm_applied_acceleration_within_limit_with_late_cycles():
    d, cfg, injected, ticks = run_daemon("sim-arm", seed=7)
    t_ns = np.array([t for t, _ in ticks])
    v = np.array([u for _, u in ticks])
    dt_s = np.diff(t_ns) * 1e-9
    assert np.allclose(dt_s, 1.0 / cfg.robot.rate_hz)  # the arm's own clock, every tick
    ratio = np.abs(np.diff(v, axis=0) / dt_s[:, None]) / ACC
    assert injected > 100, injected
    assert ratio.max() > 0.99, ratio.max()  # the limit was reached while late cycles were injected
    assert ratio.max() <= 1 + 1e-6, f"arm acceleration {ratio.max():.3f}x the limit"  # before: 2-3x
    # Whether a late write also misses the arm's tick (limiter.stalls) depends on the machine's
    # load (none did on an idle machine); the held-tick path is covered by tests/test_limiter.py.


@pytest.mark.timeout(60)
def test_acceleration_over_receptions_within_limit_with_late_cycles(monkeypatch):
    monkeypatch.setitem(registry.ROBOT_DRIVERS, "sim-arm-on-receipt", f"{__name__}:OnReceiptArm")
    d, cfg, injected, _ticks = run_daemon("sim-arm-on-receipt", seed=8)
    assert not d.controller.limiter.ticks
    t_s = np.array([t for t, _ in d.robot.received]) * 1e-9
    v = np.array([u for _, u in d.robot.received])
    dt_s = np.diff(t_s)
    ratio = np.abs(np.diff(v, axis=0) / dt_s[:, None]) / ACC
    assert injected > 100, injected
    assert dt_s.min() < 0.7 / cfg.robot.rate_hz, dt_s.min()  # short intervals after late cycles happened
    assert ratio.max() > 0.95, ratio.max()  # the limit was (nearly: a step ends where the write starts) reached
    assert ratio.max() <= 1 + 1e-6, f"acceleration over receptions {ratio.max():.3f}x the limit"  # before: 1.4-2.7x
