"""Each UR test gets fresh emulator and driver state (issue 10 item 12): a test that ends in a
tripped watchdog, an emergency stop and an injected stream fault does not leak any of it into
the next test of the module (before: one watchdog trip failed the next 6 tests)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from vsd.interfaces import RobotCommand

from .conftest import on_control_thread

EMULATOR = (None, [])
pytestmark = pytest.mark.timeout(30)


def _move(arm, seconds: float) -> None:
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        arm.read_state(0.1)
        arm.write_command(RobotCommand("twist", np.array([0.0, 0.0, 0.02, 0.0, 0.0, 0.0])))
        time.sleep(0.002)


def test_1_ends_in_every_bad_state_at_once(arm, emulator):
    on_control_thread(_move, arm, 0.3)  # moved away from the start pose
    t_stop = time.monotonic()  # then a hung daemon: the watchdog trips
    while emulator.status()["runtime_state"] == "PLAYING":
        assert time.monotonic() - t_stop < 2.0
        time.sleep(0.01)
    emulator.faults.call("emergency_stop")
    emulator.faults.call("set_latency", seconds=0.05)
    emulator.faults.call("set_drop_rate", rate=0.5)
    st = emulator.status()
    assert st["stats"]["watchdog_trips"] == 1 and st["safety_mode"] == "ROBOT_EMERGENCY_STOP"


def test_2_starts_fresh(arm, emulator):
    st = emulator.status()
    assert (st["robot_mode"], st["safety_mode"], st["runtime_state"]) == ("RUNNING", "NORMAL", "PLAYING")
    assert st["stats"]["watchdog_trips"] == 0
    assert st["faults"]["latency_s"] == 0.0 and st["faults"]["drop_rate"] == 0.0
    assert np.allclose(st["q"], emulator.q0, atol=1e-9)
    s = arm.read_state(0.1)
    assert s.mode == "running" and s.faults == ()
    z0 = s.b_T_e[2, 3]
    on_control_thread(_move, arm, 0.2)
    arm.halt()
    assert arm.read_state(0.1).b_T_e[2, 3] > z0 + 0.001
