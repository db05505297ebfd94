"""The pan-tilt driver through the real dynamixel-sdk into the emulated servo chain (pty)."""

import math
import time

import dynamixel_sdk as sdk
import numpy as np
import pytest

from vsd.drivers import dynamixel_control_table as ct
from vsd.errors import ConfigError, HardwareError, Timeout
from vsd.geometry import ptu as kin
from vsd.interfaces import RobotCommand

from .conftest import drive, jv, make_ptu

pytestmark = pytest.mark.timeout(30)


def test_open_configures_servos_from_factory_defaults(emulator):
    ctl = emulator.control()
    ctl.call(op="poke", id=1, name="Velocity Limit", value=30)  # 0.72 rad/s, below the 1.0 default
    ctl.call(op="poke", id=2, name="Min Position Limit", value=1024)
    ctl.call(op="poke", id=2, name="Max Position Limit", value=3072)
    ptu = make_ptu(emulator.link, max_velocity_rad_s=[1.0, 1.0], profile_acceleration_rad_s2=[6.0, 6.0])
    assert ptu.info.max_velocity.tolist() == [1.0, 1.0]  # the configured default before open
    try:
        ptu.open()
        servos = {s["id"]: s for s in ctl.status()["servos"]}
        for s in servos.values():
            assert s["baud"] == 1_000_000 and s["operating_mode"] == 1 and s["torque"]
            assert s["return_delay_time"] == 0 and s["bus_watchdog"] == 0  # armed by the first command
            assert s["profile_acceleration"] == round(6.0 / ct.ACCELERATION_UNIT_RAD_S2)
        ptu.write_command(jv(0.0, 0.0))
        assert all(s["bus_watchdog"] == 5 for s in ctl.status()["servos"])
        assert ptu.info.max_velocity[0] == pytest.approx(30 * ct.VELOCITY_UNIT_RAD_S)
        assert ptu.info.max_velocity[1] == 1.0
        assert ptu.info.joint_position_limits_rad[1] == pytest.approx([-math.pi / 2, math.pi / 2])
        assert ptu.info.command_space == "joint_velocity" and ptu.info.kind == "ptu"
        assert any("57600" in e["reason"] for e in ptu.pop_events())
    finally:
        ptu.close()
    s = ctl.servo(1)
    assert not s["torque"] and s["bus_watchdog"] == 0
    ptu.close()  # idempotent


def test_moves_and_reports_state(emulator):
    ptu = make_ptu(emulator.link, tilt_offset_m=[0.0, 0.0, 0.05], e_offset_m=[0.03, 0.0, 0.0])
    ptu.open()
    try:
        s0 = ptu.read_state(0.05)
        s = drive(ptu, (0.4, -0.2), 0.5)
        moved = s.q - s0.q
        assert moved[0] == pytest.approx(0.4 * 0.5, rel=0.25)
        assert moved[1] == pytest.approx(-0.2 * 0.5, rel=0.25)
        assert s.dq == pytest.approx([0.4, -0.2], abs=0.03)
        assert s.mode == "running" and s.stamp_ns > s0.stamp_ns
        assert np.allclose(s.b_T_e, kin.forward(s.q, ptu.settings.geometry))
        assert ptu.jacobian(s.q).shape == (6, 2)
        ptu.halt()
        s = drive(ptu, None, 0.3)
        assert np.all(np.abs(s.dq) < 0.03)
    finally:
        ptu.close()


def test_velocity_and_position_limits(emulator):
    # margin 2.5 deg: braking from 0.5 rad/s takes 1.1 deg, and a host stalled for 50 ms on this
    # shared machine coasts 1.4 deg more (in velocity mode only the host enforces position limits)
    ptu = make_ptu(emulator.link, max_velocity_rad_s=[0.5, 0.5], position_limits_deg=[[-8, 8], [-30, 30]],
                   limit_margin_deg=2.5)
    ptu.open()
    try:
        s = drive(ptu, (3.0, 0.0), 1.0)  # asks 3 rad/s: clamped to 0.5, stops before +8 deg
        assert abs(s.dq[0]) < 0.05
        assert math.radians(3.0) < s.q[0] <= math.radians(8.0)
        assert emulator.control().servo(1)["goal_velocity"] * ct.VELOCITY_UNIT_RAD_S <= 0.5 + 1e-9
        s = drive(ptu, (-0.5, 0.0), 0.3)  # moving away from the bound is allowed
        assert s.q[0] < math.radians(1.0)
        with pytest.raises(ValueError):
            ptu.write_command(jv(float("nan"), 0.0))
        with pytest.raises(ValueError):
            ptu.write_command(RobotCommand("twist", np.zeros(6)))
    finally:
        ptu.close()


def test_bus_watchdog_stops_motion_when_commands_stop(emulator):
    ptu = make_ptu(emulator.link, bus_watchdog_ms=100)
    ptu.open()
    try:
        drive(ptu, (0.6, 0.0), 0.3)
        assert emulator.control().servo(1)["present_velocity"] > 15
        time.sleep(0.35)  # the host goes silent (a stalled daemon)
        s = emulator.control().servo(1)
        assert s["bus_watchdog"] == -1 and abs(s["velocity_units"]) < 1.0
        state = ptu.read_state(0.05)
        events = ptu.pop_events()
        assert any(e["event"] == "watchdog" for e in events)
        assert state.mode == "fault" and ptu.counters["watchdog_trips"] == 1  # motion after reenable
        ptu.reenable()
        s = emulator.control().servo(1)
        assert s["bus_watchdog"] == 0 and s["goal_velocity"] == 0  # cleared, old goal not resumed
        s = drive(ptu, (0.3, 0.0), 0.3)
        assert emulator.control().servo(1)["bus_watchdog"] == 5  # re-armed by the first command
        assert s.dq[0] == pytest.approx(0.3, abs=0.05)
    finally:
        ptu.close()


@pytest.mark.parametrize("bit", sorted(ct.HW_ERROR_BITS))
def test_every_hardware_error_becomes_an_event_and_recovers(emulator, bit):
    ptu = make_ptu(emulator.link)
    ptu.open()
    try:
        drive(ptu, (0.3, 0.0), 0.1)
        emulator.control().call(op="hardware_error", id=2, bits=1 << bit)
        state = ptu.read_state(0.05)
        assert state.mode == "fault" and not state.can_move
        name = ct.HW_ERROR_BITS[bit]
        assert any(name in f and f.startswith("tilt") for f in state.faults)
        events = [e for e in ptu.pop_events() if e["event"] == "hardware_error"]
        assert len(events) == 1 and name in events[0]["reason"] and events[0]["joint"] == "tilt"
        with pytest.raises(HardwareError, match="reenable"):
            ptu.write_command(jv(0.1, 0.1))
        ptu.reenable()
        servos = {x["id"]: x for x in emulator.control().status()["servos"]}
        assert servos[2]["hardware_error"] == 0 and servos[2]["torque"]
        assert servos[1]["torque"]  # the healthy pan servo kept its torque (resumed, not rebooted)
        assert any(e["event"] == "recovered" for e in ptu.pop_events())
        s = drive(ptu, (0.0, 0.3), 0.3)
        assert s.mode == "running" and s.dq[1] == pytest.approx(0.3, abs=0.05)
    finally:
        ptu.close()


def test_persistent_hardware_error_fails_recovery_clearly(emulator):
    ptu = make_ptu(emulator.link)
    ptu.open()
    try:
        emulator.control().call(op="condition", id=1, temperature_c=95.0)  # above the 80 C limit
        state = ptu.read_state(0.05)
        assert state.mode == "fault" and any("overheating" in f for f in state.faults)
        with pytest.raises(HardwareError, match="overheating error persists"):
            ptu.reenable()
        emulator.control().call(op="condition", id=1, temperature_c=40.0)
        ptu.reenable()
        assert ptu.read_state(0.05).mode == "running"
    finally:
        ptu.close()


def test_hardware_error_at_start_is_rebooted(emulator):
    emulator.control().call(op="hardware_error", id=1, bits=1 << 5)
    ptu = make_ptu(emulator.link)
    ptu.open()
    try:
        assert ptu.read_state(0.05).mode == "running"
        assert ptu.counters["reboots"] == 1
    finally:
        ptu.close()


def test_no_reply_is_retried_then_raises_timeout(emulator):
    ptu = make_ptu(emulator.link, retries=2, missed_reads=0)
    ptu.open()
    try:
        ctl = emulator.control()
        ctl.call(op="faults", id=2, no_reply_count=1)
        assert ptu.read_state(0.05).mode == "running"  # one lost reply: retried
        assert ptu.counters["rx_timeouts"] == 1 and ptu.counters["retries"] >= 1
        ctl.call(op="faults", id=2, no_reply_rate=1.0)
        t = time.monotonic()
        with pytest.raises(Timeout, match="tilt"):
            ptu.read_state(0.05)
        assert time.monotonic() - t < 0.1  # bounded: 3 attempts of a few ms, no 36 ms busy-waits
        ctl.call(op="clear_faults")
        assert ptu.read_state(0.05).mode == "running"
    finally:
        ptu.close()


def test_missed_reads_answer_with_the_last_state_then_raise(emulator):
    # the count bound here (silent_after_ms, the time bound, is in test_ptu_silent.py): one
    # bridged read costs ~40 ms with the tests' 5 ms latency allowance
    ptu = make_ptu(emulator.link, missed_reads=1, silent_after_ms=80)
    ptu.open()
    try:
        ptu.write_command(jv(0.0, 0.0))  # arms the Bus Watchdog (a write with a reply)
        good = ptu.read_state(0.05)
        emulator.control().call(op="faults", id=1, no_reply_rate=1.0)
        for _ in range(1):
            s = ptu.read_state(0.05)
            assert s.stamp_ns == good.stamp_ns and np.array_equal(s.q, good.q)  # honest: old stamp
            ptu.write_command(jv(0.0, 0.0))  # commands keep flowing
        with pytest.raises(Timeout, match="pan"):
            ptu.read_state(0.05)
        emulator.control().call(op="clear_faults")
        assert ptu.read_state(0.05).stamp_ns > good.stamp_ns
        assert ptu.counters["missed_reads"] == 2
    finally:
        ptu.close()


def test_corrupted_replies_never_crash_or_leak_bad_data(emulator):
    ptu = make_ptu(emulator.link, retries=2, missed_reads=0)
    ptu.open()
    try:
        truth = ptu.read_state(0.05).q
        emulator.control().call(op="faults", id=None, corrupt_rate=0.3)
        ok = failed = 0
        for _ in range(60):
            try:
                s = ptu.read_state(0.05)
                assert np.allclose(s.q, truth, atol=0.01)  # a corrupted packet is never taken as data
                ok += 1
            except HardwareError:
                failed += 1
        assert ok > 20 and ptu.counters["rx_corrupt"] > 5
        emulator.control().call(op="clear_faults")
        assert ptu.read_state(0.05).mode == "running"
    finally:
        ptu.close()


def test_slow_reply_beyond_timeout_is_a_timeout(emulator):
    ptu = make_ptu(emulator.link, retries=0, missed_reads=0)
    # open() without retries: one reply late under load (a second copy of the suite: seen, "read
    # Max Position Limit: no reply") fails it; that is not what is tested here, so open 3 times at most
    for attempt in range(3):
        try:
            ptu.open()
            break
        except Timeout:
            if attempt == 2:
                raise
            time.sleep(0.2)
    try:
        emulator.control().call(op="faults", id=1, slow_reply_ms=30)
        with pytest.raises(Timeout):
            ptu.read_state(0.05)
        emulator.control().call(op="faults", id=1, slow_reply_ms=1)
        time.sleep(0.05)
        assert ptu.read_state(0.05).mode == "running"
    finally:
        ptu.close()


def test_stuffing_guard_sends_what_the_sdk_cannot(emulator):
    """Homing Offset -131073 is FF FF FD FF on the wire: the SDK sends it unstuffed (the emulator,
    a strict receiver, drops it); the driver detects the pattern and stuffs it."""
    port = sdk.PortHandler(emulator.link)
    ph = sdk.PacketHandler(2.0)
    assert port.openPort() and port.setBaudRate(57600)
    result, _ = ph.write4ByteTxRx(port, 1, 20, -131073 & 0xFFFFFFFF)
    port.closePort()
    assert result == sdk.COMM_RX_TIMEOUT
    assert emulator.control().status()["counters"]["stuffing_errors"] == 1
    ptu = make_ptu(emulator.link)
    ptu.open()
    try:
        ptu.bus.write(1, ct.ADDR_TORQUE_ENABLE, 1, 0, "Torque Enable")
        ptu.bus.write(1, 20, 4, -131073, "Homing Offset")
        assert ptu.counters["stuffed_tx"] == 1
        got = emulator.control().call(op="read", id=1, address=20, length=4)["data"]
        assert int.from_bytes(bytes(got), "little", signed=True) == -131073
        assert emulator.control().status()["counters"]["stuffing_errors"] == 1
    finally:
        ptu.close()


@pytest.mark.emulator_args("--model", "XL430-W250")
def test_wrong_model_is_one_clear_error(emulator):
    ptu = make_ptu(emulator.link)
    with pytest.raises(HardwareError, match=r"model 1060 \(XL430-W250\), expected XM430-W350 \(1020\)"):
        ptu.open()
    ptu.close()


def test_missing_adapter_and_second_owner(emulator, link):
    with pytest.raises(HardwareError, match="cannot open /nonexistent/ttyUSB9"):
        make_ptu("/nonexistent/ttyUSB9").open()
    a = make_ptu(emulator.link)
    a.open()
    try:
        with pytest.raises(HardwareError, match="in use"):
            make_ptu(emulator.link).open()
    finally:
        a.close()


def test_config_errors_name_the_key():
    with pytest.raises(ConfigError, match=r"robot.options.ids"):
        make_ptu("/dev/null", ids=[1, 1])
    with pytest.raises(ConfigError, match=r"robot.options.bus_watchdog_ms"):
        make_ptu("/dev/null", bus_watchdog_ms=30)
    with pytest.raises(ConfigError, match=r"robot.options.bogus"):
        make_ptu("/dev/null", bogus=1)
    with pytest.raises(ConfigError, match=r"robot.options.reconnect_backoff_s: must be \[min, max\]"):
        make_ptu("/dev/null", reconnect_backoff_s=[2.0, 1.0])
    with pytest.raises(ConfigError, match=r"robot.options.reconnect"):
        make_ptu("/dev/null", reconnect="yes")


@pytest.mark.emulator_args("--no-reply", "0.1", "--corrupt", "0.05", "--seed", "4")
def test_faults_from_the_command_line_are_ridden_through(emulator):
    """Lossy bus from the emulator's command line: 10 % lost and 5 % corrupted status packets."""
    ptu = make_ptu(emulator.link, retries=3)
    ptu.open()
    try:
        ok = 0
        for _ in range(100):
            try:
                ptu.read_state(0.05)
                ptu.write_command(jv(0.2, 0.0))
                ok += 1
            except HardwareError:
                pass
        assert ok >= 95
        c = emulator.control().status()["counters"]
        assert c["dropped_replies"] > 5 and c["corrupted_replies"] > 2
        assert ptu.counters["rx_timeouts"] + ptu.counters["rx_corrupt"] > 7
    finally:
        ptu.close()


def test_reenable_from_another_thread_does_not_stall_the_control_loop(emulator):
    """The daemon calls reenable() from a helper thread while its control loop keeps reading."""
    import threading

    ptu = make_ptu(emulator.link)
    ptu.open()
    try:
        emulator.control().call(op="hardware_error", id=1, bits=1 << 3)  # motor encoder
        assert ptu.read_state(0.05).mode == "fault"
        t = threading.Thread(target=ptu.reenable)
        modes, worst = [], 0.0
        t.start()
        end = time.monotonic() + 0.6
        while time.monotonic() < end:
            t0 = time.monotonic()
            s = ptu.read_state(0.01)  # the daemon's timeout at 200 Hz
            worst = max(worst, time.monotonic() - t0)
            modes.append((s.mode, any("recovering" in f for f in s.faults)))
            time.sleep(0.005)
        t.join(timeout=5)
        assert ("fault", True) in modes  # answered from the last state while the servo rebooted
        assert modes[-1] == ("running", False)
        assert worst < 0.04, worst
    finally:
        ptu.close()


def test_auto_reboot_policy_is_bounded(emulator):
    ptu = make_ptu(emulator.link, auto_reboot=True, max_reboots=1)
    ptu.open()
    try:
        ctl = emulator.control()
        ctl.call(op="hardware_error", id=1, bits=1 << 5)
        assert ptu.read_state(0.05).mode == "running"  # rebooted and reconfigured on the spot
        events = [e["event"] for e in ptu.pop_events()]
        assert events.index("hardware_error") < events.index("recovering") < events.index("recovered")
        ctl.call(op="hardware_error", id=1, bits=1 << 5)
        assert ptu.read_state(0.05).mode == "fault"  # the budget of 1 reboot is spent: the operator decides
    finally:
        ptu.close()


def test_status_return_level_health_and_temperature_warning(emulator):
    ctl = emulator.control()
    ctl.call(op="poke", id=2, name="Status Return Level", value=0)  # left silent by another tool
    ptu = make_ptu(emulator.link)
    ptu.open()
    try:
        assert ctl.servo(2)["status_return_level"] == 2
        ptu.read_state(0.05)
        assert ptu.health["input_voltage_v"] == [12.0, 12.0] and ptu.health["temperature_c"] == [35.0, 35.0]
        ctl.call(op="condition", id=1, temperature_c=77.0)  # 3 C below the 80 C limit
        time.sleep(1.05)
        s = ptu.read_state(0.05)
        warn = [e for e in ptu.pop_events() if e["event"] == "warning"]
        assert len(warn) == 1 and "77 C" in warn[0]["reason"] and warn[0]["joint"] == "pan"
        assert s.mode == "running"
    finally:
        ptu.close()


def test_velocity_dither_averages_to_the_command():
    from vsd.drivers.dynamixel_ptu import dither

    for x in (0.3, 1.5, -2.7, 10.04):
        r, units = 0.0, []
        for _ in range(200):
            u, r = dither(x, r)
            units.append(u)
        assert np.mean(units) == pytest.approx(x, abs=0.01)
        assert set(units) <= {math.floor(x), math.ceil(x)}
    assert dither(0.0, 0.4) == (0, 0.0)


@pytest.mark.emulator_args("--boot-ms", "300")
def test_recovery_longer_than_the_watchdog_does_not_trip_the_healthy_servo(emulator):
    ptu = make_ptu(emulator.link, bus_watchdog_ms=100)
    ptu.open()
    try:
        drive(ptu, (0.2, 0.2), 0.1)  # armed on both
        emulator.control().call(op="hardware_error", id=2, bits=1 << 5)
        assert ptu.read_state(0.05).mode == "fault"
        ptu.reenable()  # the tilt servo stays deaf for 300 ms: 3 watchdog periods
        assert emulator.control().servo(1)["bus_watchdog"] == 0  # pan disarmed, not tripped
        s = drive(ptu, (0.3, 0.0), 0.3)
        assert s.mode == "running" and s.dq[0] == pytest.approx(0.3, abs=0.05)
        assert [x["bus_watchdog"] for x in emulator.control().status()["servos"]] == [5, 5]
    finally:
        ptu.close()
