"""The robot-driver contract, run against every implementation (simulated, emulated, real).

What any RobotDriver must do (vsd/interfaces.py): info valid before open; stamped states with
increasing monotonic stamps; a small velocity command moves the robot by about v*t along the
commanded axis and nowhere else much; halt() brings it to rest and never raises; close() is
idempotent and leaves the robot at rest; commands beyond the hard limits are never executed
beyond them; non-finite commands are refused without moving the robot.
"""

from __future__ import annotations

import numpy as np
import pytest

from vsd.errors import VsdError
from vsd.interfaces import RobotCommand, RobotDriver, RobotInfo, RobotState
from tests.contract._discover import implementations

IMPLS = implementations("ROBOT_IMPLEMENTATIONS")


@pytest.fixture(params=IMPLS, ids=[i.name for i in IMPLS])
def impl(request):
    if request.param.skip_reason:
        pytest.skip(request.param.skip_reason)
    return request.param


@pytest.fixture
def robot(impl):
    with impl.make() as (driver, advance):
        driver.open()
        try:
            yield driver, advance, impl
        finally:
            driver.close()


def axis_position(driver, state: RobotState, axis: int) -> float:
    if driver.info.command_space == "twist":
        return float(state.b_T_e[axis, 3]) if axis < 3 else 0.0
    return float(state.q[axis])


def command(driver, axis: int, speed: float) -> RobotCommand:
    n = driver.info.max_velocity.size
    v = np.zeros(n)
    v[axis] = speed
    return RobotCommand(driver.info.command_space, v)


def drive(driver, advance, cmd, seconds: float) -> None:
    dt = 1.0 / driver.info.control_rate_hz
    steps = int(round(seconds / dt))
    for _ in range(steps):
        driver.write_command(cmd)
        advance(dt)


def test_info_is_valid_before_open(impl):
    with impl.make() as (driver, _):
        info = driver.info
        assert isinstance(info, RobotInfo)
        assert info.command_space in ("twist", "joint_velocity")
        n = info.max_velocity.size
        assert n == (6 if info.command_space == "twist" else len(info.joint_names))
        for lim in (info.max_velocity, info.max_acceleration, info.max_jerk):
            assert lim.shape == (n,) and np.all(lim > 0) and np.all(np.isfinite(lim))
        assert info.control_rate_hz > 0
        assert isinstance(driver, RobotDriver)


def test_state_is_stamped_and_monotonic(robot):
    driver, advance, _ = robot
    stamps = []
    for _ in range(5):
        s = driver.read_state(timeout_s=1.0)
        assert s.b_T_e.shape == (4, 4) and np.all(np.isfinite(s.b_T_e))
        assert s.v_b.shape == (6,)
        stamps.append(s.stamp_ns)
        advance(0.02)
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    assert driver.read_state(1.0).mode == "running"


def test_velocity_command_moves_by_about_v_t_and_halt_rests(robot):
    driver, advance, impl = robot
    axis = 0
    v = impl.test_speed
    s0 = driver.read_state(1.0)
    p0 = axis_position(driver, s0, axis)
    drive(driver, advance, command(driver, axis, v), 1.0)
    p1 = axis_position(driver, driver.read_state(1.0), axis)
    moved = p1 - p0
    # speedL-like ramps and network jitter: about v * t, within the implementation's tolerance.
    assert moved == pytest.approx(v * 1.0, rel=impl.motion_tolerance), (moved, v)
    driver.halt()
    advance(0.5)
    a = axis_position(driver, driver.read_state(1.0), axis)
    advance(0.3)
    s = driver.read_state(1.0)
    b = axis_position(driver, s, axis)
    assert abs(b - a) < 0.02 * v
    speed = np.max(np.abs(s.v_b if driver.info.command_space == "twist" else s.dq))
    assert speed < 0.05 * v + 1e-6


def test_commands_beyond_hard_limits_are_not_executed_beyond_them(robot):
    driver, advance, _ = robot
    vmax = driver.info.max_velocity[0]
    try:
        drive(driver, advance, command(driver, 0, 50.0 * vmax), 0.6)
    except (ValueError, VsdError) as exc:  # refusing is fine too, with a reason
        assert "limit" in str(exc).lower() or "velocity" in str(exc).lower()
        return
    s = driver.read_state(1.0)
    speed = s.v_b[0] if driver.info.command_space == "twist" else s.dq[0]
    assert abs(speed) <= vmax * 1.05 + 1e-6
    driver.halt()
    advance(0.5)


def test_non_finite_command_is_refused_without_motion(robot):
    driver, advance, _ = robot
    n = driver.info.max_velocity.size
    before = driver.read_state(1.0)
    with pytest.raises(ValueError):
        driver.write_command(RobotCommand(driver.info.command_space, np.full(n, np.nan)))
    advance(0.2)
    after = driver.read_state(1.0)
    assert np.allclose(before.b_T_e, after.b_T_e, atol=1e-6)


def test_close_is_idempotent_and_halts(impl):
    with impl.make() as (driver, advance):
        driver.open()
        drive(driver, advance, command(driver, 0, impl.test_speed), 0.3)
        driver.close()
        driver.close()
        driver.halt()  # never raises, even closed
