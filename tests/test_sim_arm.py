"""The interface-level arm integrates base-frame TCP twists with speedL's ramp and a watchdog."""

import numpy as np
import pytest

from vsd.config import load_config
from vsd.interfaces import RobotCommand
from vsd.registry import DriverContext, robot_driver_class
from vsd.runtime.clock import FakeClock


@pytest.fixture
def arm():
    cfg = load_config(None, {"robot": {"options": {"speedl_acceleration": 1.0, "watchdog_s": 0.1}}})
    clock = FakeClock()
    a = robot_driver_class("sim-arm").from_config(cfg.robot.options, DriverContext("robot.options", clock.now_ns, cfg))
    a.open()
    return a, clock


def test_speedl_ramp_then_constant_velocity(arm):
    a, clock = arm
    p0 = a.read_state().b_T_e[:3, 3].copy()
    v = np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.0])
    for _ in range(500):  # 1 s at 500 Hz
        a.write_command(RobotCommand("twist", v))
        clock.advance(0.002)
    s = a.read_state()
    # Ramp at 1 m/s^2 to 0.1 m/s takes 0.1 s (covering 5 mm), then 0.9 s at 0.1 m/s.
    assert s.b_T_e[0, 3] - p0[0] == pytest.approx(0.005 + 0.09, abs=5e-4)
    assert s.v_b[0] == pytest.approx(0.1)
    assert np.allclose(s.b_T_e[1:3, 3], p0[1:3])


def test_rotation_is_about_the_base_axes_at_the_tcp(arm):
    a, clock = arm
    T0 = a.read_state().b_T_e.copy()
    w = np.array([0, 0, 0, 0, 0, 0.5])
    for _ in range(1000):
        a.write_command(RobotCommand("twist", w))
        clock.advance(0.002)
    T1 = a.read_state().b_T_e
    assert np.allclose(T1[:3, 3], T0[:3, 3])  # the TCP point does not move
    R = T1[:3, :3] @ T0[:3, :3].T  # rotation in the base frame
    angle = np.arctan2(R[1, 0], R[0, 0])
    assert angle == pytest.approx(0.5 * 2.0 - 0.5 * (0.5 / 6.0) / 2, abs=1e-3)  # ramp at 6 rad/s^2


def test_watchdog_brings_the_arm_to_rest_when_commands_stop(arm):
    a, clock = arm
    for _ in range(200):
        a.write_command(RobotCommand("twist", np.array([0.1, 0, 0, 0, 0, 0])))
        clock.advance(0.002)
    clock.advance(0.5)  # no commands for 0.5 s
    s1 = a.read_state()
    clock.advance(0.2)
    s2 = a.read_state()
    assert np.allclose(s1.v_b, 0) and np.allclose(s1.b_T_e, s2.b_T_e)


def test_hard_velocity_limit_scales_the_whole_twist(arm):
    a, clock = arm
    for _ in range(1000):
        a.write_command(RobotCommand("twist", np.array([10.0, 5.0, 0, 0, 0, 0])))
        clock.advance(0.002)
    v = a.read_state().v_b
    assert v[0] == pytest.approx(a.info.max_velocity[0]) and v[1] == pytest.approx(a.info.max_velocity[0] / 2)


def test_refuses_bad_commands(arm):
    a, _ = arm
    with pytest.raises(ValueError):
        a.write_command(RobotCommand("twist", np.array([np.inf, 0, 0, 0, 0, 0])))
    with pytest.raises(ValueError):
        a.write_command(RobotCommand("joint_velocity", np.zeros(6)))
