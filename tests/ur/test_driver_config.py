"""URArm construction and the pure parts of the driver: config validation (one line naming the
key, before any connection), RobotInfo before open, mode mapping, and refusing a dead host fast."""

from __future__ import annotations

import time

import numpy as np
import pytest

from vsd.config import load_config
from vsd.drivers.ur_arm import mode_from_status
from vsd.errors import ConfigError, HardwareError
from vsd.registry import DriverContext, robot_driver_class

pytestmark = pytest.mark.timeout(20)


def build(options: dict, overrides: dict | None = None):
    cfg = load_config(None, overrides)
    ctx = DriverContext(section="robot.options", clock_ns=time.monotonic_ns, config=cfg)
    return robot_driver_class("ur").from_config(options, ctx)


def test_info_before_open_follows_the_series_and_the_config_limits():
    arm = build({"host": "192.0.2.1"})
    assert arm.info.control_rate_hz == 500.0 and arm.info.command_space == "twist"
    assert arm.info.twist_frame == "base" and len(arm.info.joint_names) == 6
    assert np.array_equal(arm.info.max_velocity, load_config(None).robot.limits.velocity)
    cb3 = build({"host": "192.0.2.1", "series": "cb3"}, {"robot": {"rate_hz": 125.0}})
    assert cb3.info.control_rate_hz == 125.0


@pytest.mark.parametrize("options, overrides, key", [
    ({}, None, "robot.options.host"),
    ({"host": "192.0.2.1", "series": "cb4"}, None, "robot.options.series"),
    ({"host": "192.0.2.1", "watchdog_hz": 0.0}, None, "robot.options.watchdog_hz"),
    ({"host": "192.0.2.1", "bogus": 1}, None, "robot.options.bogus"),
    ({"host": "192.0.2.1", "start_emulator": True}, None, "robot.options.start_emulator"),
    ({"host": "192.0.2.1", "series": "cb3"}, None, "robot.rate_hz"),  # 500 Hz on a 125 Hz CB3
    ({"host": "192.0.2.1"}, {"robot": {"limits": {"velocity": [2.0, 0.1, 0.1, 1.0, 1.0, 1.0]}}},
     "robot.limits.velocity"),
    ({"host": "192.0.2.1", "rtde_thread_priority": 85}, None, "robot.options.rtde_thread_priority"),
])
def test_bad_options_are_one_line_naming_the_key(options, overrides, key):
    with pytest.raises(ConfigError) as err:
        build(options, overrides)
    assert err.value.key == key and "\n" not in str(err.value)


def test_mode_mapping_follows_safety_robot_and_program_state():
    assert mode_from_status(True, 7, 1, 2, None) == ("running", ())
    assert mode_from_status(True, 7, 2, 2, None)[0] == "running"  # reduced mode still moves
    assert mode_from_status(True, 7, 3, 4, None)[0] == "protective_stop"
    assert mode_from_status(True, 7, 5, 2, None)[0] == "protective_stop"  # safeguard stop
    assert mode_from_status(True, 3, 7, 1, None)[0] == "emergency_stop"
    assert mode_from_status(True, 3, 6, 1, None)[0] == "emergency_stop"
    assert mode_from_status(True, 7, 9, 1, None)[0] == "fault"
    assert mode_from_status(True, 3, 1, 1, None)[0] == "idle"  # powered off
    assert mode_from_status(True, 7, 1, 1, None)[0] == "program_stopped"
    assert mode_from_status(True, 7, 1, 2, "connection lost") == ("idle", ("re-enable required: connection lost",))
    assert mode_from_status(False, 7, 1, 2, None)[0] == "disconnected"


@pytest.mark.timeout(20)
def test_open_against_nothing_fails_fast_with_a_hardware_error():
    arm = build({"host": "127.0.0.250", "connect_timeout_s": 2.0})  # outside the emulators' ranges
    t = time.monotonic()
    with pytest.raises(HardwareError, match="127.0.0.250"):
        arm.open()
    assert time.monotonic() - t < 2.5
    arm.close()  # idempotent, nothing to stop
    arm.halt()
    with pytest.raises(HardwareError):
        arm.read_state(0.1)


@pytest.mark.timeout(20)
def test_open_refuses_a_controller_that_never_streams_instead_of_freezing():
    # ur-rtde's constructor would wait forever for the first data package holding the GIL;
    # the driver's probe sees the silent stream first
    from .conftest import EmulatedUR

    emu = EmulatedUR(None, ["--fault", "stall:60@0"])
    try:
        time.sleep(0.2)
        arm = build({"host": emu.address, "connect_timeout_s": 1.0})
        t = time.monotonic()
        with pytest.raises(HardwareError, match="does not stream: no data"):
            arm.open()
        assert time.monotonic() - t < 2.0
        assert emu.status()["runtime_state"] == "STOPPED"  # ur-rtde was never started
    finally:
        emu.close()


def test_speedl_ramp_is_the_commands_own_step_within_the_safe_rate_and_the_cap():
    from vsd.drivers.ur_arm.safety import speedl_ramp

    T = 0.002
    last = [0.0] * 6
    # a linear step of 2 mm/s in one period: 1 m/s^2 (the arm reaches it in one tick, no sooner)
    assert speedl_ramp([0.0, 0.0, 0.002, 0, 0, 0], last, T, 0.5, 3.0, 10.0) == pytest.approx(1.0)
    # both parts move: the smaller step sets the rate (the other part ramps more slowly, never faster)
    assert speedl_ramp([0.004, 0, 0, 0, 0, 0.012], last, T, 0.5, 3.0, 10.0) == pytest.approx(2.0)
    # a part that does not change counts at its own safe rate; never below the smaller safe rate
    assert speedl_ramp([0, 0, 0, 0, 0, 0.012], last, T, 1.0, 3.0, 10.0) == pytest.approx(1.0)
    assert speedl_ramp(last, last, T, 1.0, 3.0, 10.0) == pytest.approx(1.0)
    assert speedl_ramp([0.0, 0.0, 0.0001, 0, 0, 0], last, T, 1.0, 3.0, 10.0) == pytest.approx(1.0)
    # never above the configured speedl_acceleration
    assert speedl_ramp([0.0, 0.0, 0.1, 0, 0, 0.1], last, T, 1.0, 3.0, 4.0) == pytest.approx(4.0)
    # a part standing still may still be catching up: the rate stays within its safe rate
    assert speedl_ramp([0.0, 0.0, 0.1, 0, 0, 0], last, T, 1.0, 3.0, 40.0) == pytest.approx(3.0)
