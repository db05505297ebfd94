"""The UR driver against the emulated controller, through the real ur-rtde client.

One emulator and one opened URArm per module (each ur-rtde connect/disconnect pair costs about
1.5 s); each test gets them in fresh state (conftest.fresh_state: emulator reset, arm re-enabled,
both checked), so no test depends on another one's ending.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from vsd.errors import HardwareError, SafetyStop, Timeout
from vsd.geometry.se3 import thetau_from_rot
from vsd.interfaces import RobotCommand, RobotState

from .conftest import on_control_thread

EMULATOR = (None, [])  # a free loopback address
pytestmark = pytest.mark.timeout(30)


def twist(*v) -> RobotCommand:
    return RobotCommand("twist", np.array(v, dtype=float))


def drive(arm, cmd: RobotCommand, seconds: float) -> list[RobotState]:
    """Command every 2 ms (absolute deadlines) for ``seconds`` from a SCHED_FIFO thread, as
    the daemon does; the states read on the way."""
    return on_control_thread(_drive, arm, cmd, seconds)


def _drive(arm, cmd: RobotCommand, seconds: float) -> list[RobotState]:
    period = 1.0 / arm.info.control_rate_hz
    states = []
    t0 = time.monotonic()
    k = 0
    while time.monotonic() - t0 < seconds:
        arm.write_command(cmd)
        states.append(arm.read_state(0.1))
        k += 1
        delay = t0 + k * period - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    return states


def wait_for(pred, timeout_s: float, what: str):
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        v = pred()
        if v:
            return v
        time.sleep(0.01)
    raise AssertionError(f"timed out waiting for {what}")


def test_connects_and_streams_the_emulated_pose(arm, emulator):
    s1 = arm.read_state(0.1)
    time.sleep(0.05)
    s2 = arm.read_state(0.1)
    assert s1.mode == s2.mode == "running" and s1.faults == ()
    assert s2.stamp_ns > s1.stamp_ns
    # the emulator started the arm (by IK) at the embedded default's sim.b_T_e0
    from vsd.config import load_config

    assert np.allclose(s2.b_T_e, load_config(None).sim.b_T_e0, atol=1e-6)
    assert s2.q.shape == (6,) and np.allclose(s2.q, emulator.status()["q"], atol=1e-3)
    assert arm.info.control_rate_hz == 500.0 and arm.info.command_space == "twist"


def cruise(states: list[RobotState], after_s: float) -> tuple[RobotState, RobotState, float]:
    """The first state ``after_s`` into the run (past the ramp), the last one, and the time
    between them (s, from the driver's stamps): robust to a loaded machine slowing the ramp."""
    t0 = states[0].stamp_ns
    first = next(s for s in states if s.stamp_ns - t0 >= after_s * 1e9)
    return first, states[-1], (states[-1].stamp_ns - first.stamp_ns) * 1e-9


def test_speedl_moves_the_tcp_by_about_v_t_along_the_axis(arm):
    s0 = arm.read_state(0.1)
    v = 0.03
    states = drive(arm, twist(0.0, v, 0.0, 0.0, 0.0, 0.0), 0.6)
    a, b, dt = cruise(states, 0.2)  # the ramp at the 1 m/s^2 limit takes 30 ms
    d = b.b_T_e[:3, 3] - a.b_T_e[:3, 3]
    assert d[1] == pytest.approx(v * dt, rel=0.05)
    arm.halt()
    s1 = arm.read_state(0.1)
    total = s1.b_T_e[:3, 3] - s0.b_T_e[:3, 3]
    assert total[1] == pytest.approx(v * 0.6, rel=0.25)
    assert abs(total[0]) < 1e-3 and abs(total[2]) < 1e-3
    assert np.allclose(s1.b_T_e[:3, :3], s0.b_T_e[:3, :3], atol=1e-4)


def test_angular_twist_turns_about_the_base_z_axis(arm):
    s0 = arm.read_state(0.1)
    states = drive(arm, twist(0.0, 0.0, 0.0, 0.0, 0.0, 0.2), 0.5)
    a, b, dt = cruise(states, 0.2)  # the ramp at 3 rad/s^2 takes 70 ms
    w = thetau_from_rot(b.b_T_e[:3, :3] @ a.b_T_e[:3, :3].T)
    assert w[2] == pytest.approx(0.2 * dt, rel=0.05) and abs(w[0]) < 2e-3 and abs(w[1]) < 2e-3
    arm.halt()
    s1 = arm.read_state(0.1)
    assert np.linalg.norm(s1.b_T_e[:3, 3] - s0.b_T_e[:3, 3]) < 1e-3  # about the TCP point


def test_hard_limits_velocity_and_acceleration_are_honoured(arm):
    vmax = arm.info.max_velocity
    amax = arm.info.max_acceleration
    t_start = time.monotonic_ns()
    states = drive(arm, twist(0.0, 0.0, -5.0, 0.0, 0.0, 0.0), 0.6)  # 20x the limit
    speeds = np.abs(np.array([s.v_b[2] for s in states]))
    elapsed = (np.array([s.stamp_ns for s in states]) - t_start) * 1e-9
    assert np.max(speeds) <= vmax[2] * 1.01
    assert np.max(speeds) > 0.9 * vmax[2]  # it did get there
    # the ramp: never ahead of the acceleration limit.  Slack of two 2 ms cycles: a state's
    # stamp is when the driver first saw its timestamp, and the speed getter may already
    # return the next package's value
    assert np.all(speeds <= amax[2] * (elapsed + 0.004) + 1e-6)
    assert arm.counters["clipped_velocity"] > 0
    arm.halt()
    # a non-finite command is refused, halts, and never moves the arm
    before = arm.read_state(0.1)
    with pytest.raises(ValueError):
        arm.write_command(twist(np.nan, 0, 0, 0, 0, 0))
    time.sleep(0.05)
    assert np.allclose(arm.read_state(0.1).b_T_e, before.b_T_e, atol=1e-6)
    # back up, so later tests have room
    drive(arm, twist(0.0, 0.0, 0.25, 0.0, 0.0, 0.0), 0.65)
    arm.halt()


def test_speedstop_brings_the_arm_to_rest_before_halt_returns(arm, emulator):
    drive(arm, twist(0.05, 0.0, 0.0, 0.0, 0.0, 0.0), 0.3)
    assert emulator.status()["tcp_speed"][0] == pytest.approx(0.05, rel=0.05)
    arm.halt()
    st = emulator.status()
    assert np.abs(st["tcp_speed"]).max() < 1e-9 and st["motion"] is None
    assert np.abs(wait_for(lambda: arm.read_state(0.1), 1, "state").v_b).max() < 1e-6


def test_watchdog_stops_the_arm_when_commands_stop(arm, emulator):
    drive(arm, twist(0.0, -0.02, 0.0, 0.0, 0.0, 0.0), 0.1)
    t_last = time.monotonic()  # a hung daemon: no command, no halt; speedL is latched
    st = wait_for(lambda: (s := emulator.status())["runtime_state"] == "STOPPED" and s, 1.0, "program stop")
    assert time.monotonic() - t_last < 0.1 + 0.1  # 1/f = 100 ms at 10 Hz, plus polling
    assert "watchdog" in st["events"][-1]["event"]
    wait_for(lambda: np.abs(emulator.status()["tcp_speed"]).max() == 0.0, 1.0, "arm at rest")
    s = arm.read_state(0.1)
    assert s.mode == "program_stopped" and not s.can_move
    with pytest.raises(HardwareError):
        arm.write_command(twist(0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    arm.reenable()
    assert arm.read_state(0.1).mode == "running"


def test_a_halted_arm_keeps_its_program_while_the_daemon_pauses(arm, emulator):
    drive(arm, twist(0.0, 0.02, 0.0, 0.0, 0.0, 0.0), 0.1)
    arm.halt()
    time.sleep(0.4)  # 4x the watchdog period without commands, at rest
    assert emulator.status()["runtime_state"] == "PLAYING"
    assert arm.read_state(0.1).mode == "running"


def test_protective_stop_halts_and_needs_an_explicit_reenable(arm, emulator):
    drive(arm, twist(0.03, 0.0, 0.0, 0.0, 0.0, 0.0), 0.2)
    emulator.faults.call("protective_stop", reason="test")
    s = wait_for(lambda: (s := arm.read_state(0.1)).mode == "protective_stop" and s, 1.0, "protective stop")
    assert any("protective" in f for f in s.faults)
    with pytest.raises(SafetyStop):
        arm.write_command(twist(0.03, 0.0, 0.0, 0.0, 0.0, 0.0))
    wait_for(lambda: np.abs(emulator.status()["tcp_speed"]).max() == 0.0, 1.0, "arm at rest")
    ev = [e["event"] for e in arm.pop_events()]
    assert "protective_stop" in ev
    arm.reenable()  # waits out the controller's unlock delay (0.4 s here, 5 s on a real one)
    assert arm.read_state(0.1).mode == "running"
    s0 = arm.read_state(0.1)
    drive(arm, twist(-0.03, 0.0, 0.0, 0.0, 0.0, 0.0), 0.3)
    arm.halt()
    assert arm.read_state(0.1).b_T_e[0, 3] < s0.b_T_e[0, 3] - 0.005


def test_emergency_stop_needs_release_then_reenable_powers_up(arm, emulator):
    emulator.faults.call("emergency_stop")
    wait_for(lambda: arm.read_state(0.1).mode == "emergency_stop", 1.0, "e-stop")
    with pytest.raises(SafetyStop):
        arm.reenable()
    emulator.faults.call("release_emergency_stop")
    wait_for(lambda: arm.read_state(0.1).mode == "idle", 1.0, "powered off")
    arm.reenable()
    st = emulator.status()
    assert st["robot_mode"] == "RUNNING" and st["runtime_state"] == "PLAYING"
    drive(arm, twist(0.0, 0.0, 0.01, 0.0, 0.0, 0.0), 0.1)
    arm.halt()


def test_stalled_data_raises_timeout_and_recovers(arm, emulator):
    arm.read_state(0.1)
    emulator.faults.call("stall", seconds=0.4)
    with pytest.raises(Timeout):
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:
            arm.read_state(0.01)
            time.sleep(0.005)
    time.sleep(0.4)
    s = arm.read_state(0.1)  # the stream is back: no Timeout
    # ur-rtde's watchdog kicks may block while its receive thread waits for data, so a stall
    # longer than 1/f can stop the program (safe: the arm stops); then an explicit re-enable
    assert s.mode in ("running", "program_stopped"), emulator.status()["events"][-5:]
    if s.mode != "running":
        arm.reenable()
    assert arm.read_state(0.1).mode == "running"


def test_disconnect_halts_reconnects_with_backoff_and_needs_reenable(arm, emulator):
    drive(arm, twist(0.0, 0.0, 0.0, 0.0, 0.0, 0.0), 0.05)
    emulator.faults.call("drop_connections", refuse_s=0.5)
    s = wait_for(lambda: (s := arm.read_state(0.1)).mode == "disconnected" and s, 1.0, "disconnected")
    assert s.b_T_e.shape == (4, 4) and np.all(s.v_b == 0)
    with pytest.raises(HardwareError):
        arm.write_command(twist(0.01, 0.0, 0.0, 0.0, 0.0, 0.0))
    s = wait_for(lambda: (s := arm.read_state(0.1)).mode != "disconnected" and s, 8.0, "reconnected")
    assert s.mode == "idle" and "re-enable" in s.faults[0]
    events = [e["event"] for e in arm.pop_events()]
    assert "disconnected" in events and "reconnected" in events
    assert arm.counters["reconnects"] >= 1
    arm.reenable()
    s0 = arm.read_state(0.1)
    drive(arm, twist(0.02, 0.0, 0.0, 0.0, 0.0, 0.0), 0.2)
    arm.halt()
    assert arm.read_state(0.1).b_T_e[0, 3] > s0.b_T_e[0, 3] + 0.002


def _writes_in_pairs(arm, cmd: RobotCommand, seconds: float, every: int) -> None:
    """``_drive`` with, every ``every``-th cycle, a second write 0.3 ms after the first: a late
    cycle followed at once by an on-time one, i.e. two writes between two of the robot's ticks
    (on a loaded machine the daemon does this, and a late tick of the controller too)."""
    period = 1.0 / arm.info.control_rate_hz
    t0 = time.monotonic()
    k = 0
    while time.monotonic() - t0 < seconds:
        arm.read_state(0.1)
        arm.write_command(cmd)
        if k % every == every - 1:
            t_pair = time.perf_counter() + 0.0003
            while time.perf_counter() < t_pair:
                pass
            arm.write_command(cmd)
        k += 1
        delay = t0 + k * period - time.monotonic()
        if delay > 0:
            time.sleep(delay)


def test_two_writes_between_ticks_never_give_the_arm_two_steps_on_its_clock(arm, emulator):
    """Issue 10, the soak's emulator_killed failures (1.12-1.14x over 10 ms of the robot's
    clock): every write is clipped to one period's change, but speedL ramped at a fixed
    speedl_acceleration above the limits, so a tick that found two new writes took both steps
    at once (measured: 1.7-1.85x for that tick).  The arm's own record (the emulator's motion log,
    its clock) must show at most one period's change per tick and the limit over 10 ms."""
    from vsd.soak.checks import MotionSample, limit_ratios

    a_max = arm.info.max_acceleration
    dv_tick = a_max * (1.0 / arm.info.control_rate_hz)  # one period's change per axis
    t_from = time.monotonic_ns()
    # accelerating at the limit all the way (every write clipped), for 0.2 s: 0.2 m/s < v_max
    on_control_thread(_writes_in_pairs, arm, twist(0.0, 0.0, 5.0, 0.0, 0.0, 0.0), 0.2, 5)
    assert arm.counters["clipped_acceleration"] > 50
    arm.halt()
    rows = [r for r in emulator.faults.call("motion_log", since_ns=t_from)["rows"] if r[2] == "speedl"]
    assert len(rows) > 80
    v = np.array([r[4] for r in rows])
    assert v[-1][2] > 0.15  # it did accelerate
    per_tick = np.max(np.abs(np.diff(v, axis=0)) / dv_tick, axis=1)
    samples = [MotionSample(t * 1e-9, ts, np.asarray(x, float), "daemon") for t, ts, _m, _q, x in rows]
    over_10ms = limit_ratios(samples, arm.info.max_velocity, a_max, None, 0.010)["acceleration_daemon"]
    # 2 %: the TCP twist is J(q) dq of the arm's joints (the Jacobian moves within a tick)
    assert np.max(per_tick) <= 1.02, np.round(np.sort(per_tick)[-5:], 3)
    assert over_10ms <= 1.02
    # back down, so later tests have room
    drive(arm, twist(0.0, 0.0, -0.2, 0.0, 0.0, 0.0), 0.2)
    arm.halt()
