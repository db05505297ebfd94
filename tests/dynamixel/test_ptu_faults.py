"""Failure paths of the pan-tilt driver (issue 10, items 1-4), through the real dynamixel-sdk into
the emulated servo chain: the bus lost and back, a silent Bus Watchdog trip, motion after
close, and a stale reply taken for the answer to another request."""

import time

import numpy as np
import pytest

from vsd.errors import HardwareError
from vsd.sim_drivers.dynamixel_emulator.launcher import EmulatorProcess

from .conftest import drive, jv, make_ptu

pytestmark = pytest.mark.timeout(60)


def wait_for(pred, timeout_s, period_s=0.02):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(period_s)
    return pred()


def kill(emu: EmulatorProcess) -> None:
    """SIGKILL, as in the issue: no clean shutdown, the pty master just disappears."""
    emu.proc.kill()
    emu.proc.wait(timeout=5)
    emu.stop()


def lost_bus_errors(ptu, cycles=20, states=None):
    """Run the daemon's cycle against a dead bus; return the exceptions, whatever their type
    (and the states read into ``states``)."""
    errors = []
    for _ in range(cycles):
        for call in (lambda: ptu.read_state(0.05), lambda: ptu.write_command(jv(0.3, 0.0))):
            try:
                s = call()
                if s is not None and states is not None:
                    states.append(s)
            except Exception as exc:  # noqa: BLE001 -- the point is to see what escapes
                errors.append(exc)
        ptu.halt()  # never raises
        time.sleep(0.005)
    return errors


def test_bus_lost_is_a_hardware_fault_and_reconnects_only_to_rest(link):
    ptu = make_ptu(link, reconnect_backoff_s=[0.05, 0.2])
    emu = EmulatorProcess(link, (1, 2), ["--rt-priority", "50"])
    try:
        ptu.open()
        drive(ptu, (0.4, 0.0), 0.2)
        kill(emu)
        states = []
        errors = lost_bus_errors(ptu, states=states)
        assert errors and all(isinstance(e, HardwareError) for e in errors), [type(e) for e in errors]
        msg = str(errors[0])
        assert msg.startswith("dynamixel bus lost: ") and "\n" not in msg, msg
        # while reconnecting: "disconnected" states at rest, the reason in faults
        assert states and all(s.mode == "disconnected" and not s.can_move and s.faults == (msg,) for s in states)
        assert all(np.all(s.dq == 0) for s in states)
        assert not ptu.fault_is_terminal and not errors[0].terminal
        events = ptu.pop_events()
        lost = [e for e in events if e["event"] == "bus_lost"]
        assert len(lost) == 1 and lost[0]["reason"].startswith("dynamixel bus lost: "), events
        # the bus comes back (emulator restarted: servos at factory settings, 57600 bps)
        emu = EmulatorProcess(link, (1, 2), ["--rt-priority", "50"])
        assert wait_for(lambda: any(e["event"] == "reconnected" for e in ptu.pop_events()), 10.0)
        s = ptu.read_state(0.05)
        assert s.mode == "fault" and not s.can_move and any("reenable" in f for f in s.faults)
        with pytest.raises(HardwareError, match="reenable"):
            ptu.write_command(jv(0.3, 0.0))
        assert all(x["goal_velocity"] == 0 for x in emu.control().status()["servos"])
        ptu.reenable()  # torque, watchdog and limits established again
        s = drive(ptu, (0.3, 0.0), 0.4)
        assert s.mode == "running" and s.dq[0] == pytest.approx(0.3, abs=0.06)
        assert [x["bus_watchdog"] for x in emu.control().status()["servos"]] == [5, 5]
    finally:
        try:
            ptu.close()
        finally:
            emu.stop()


def test_bus_lost_without_reconnect_is_terminal(link):
    ptu = make_ptu(link, reconnect=False)
    emu = EmulatorProcess(link, (1, 2), ["--rt-priority", "50"])
    try:
        ptu.open()
        drive(ptu, (0.2, 0.0), 0.1)
        kill(emu)
        errors = lost_bus_errors(ptu, cycles=5)
        assert errors and all(isinstance(e, HardwareError) and e.terminal for e in errors)
        assert ptu.fault_is_terminal
        assert [e["event"] for e in ptu.pop_events()].count("bus_lost") == 1
        emu = EmulatorProcess(link, (1, 2), ["--rt-priority", "50"])
        time.sleep(0.5)
        with pytest.raises(HardwareError, match="bus lost"):
            ptu.read_state(0.05)  # no reconnect
        with pytest.raises(HardwareError):
            ptu.reenable()
    finally:
        try:
            ptu.close()  # never raises, whatever the bus did
        finally:
            emu.stop()


def test_close_after_bus_lost_never_raises(link):
    ptu = make_ptu(link)
    emu = EmulatorProcess(link, (1, 2), ["--rt-priority", "50"])
    try:
        ptu.open()
        drive(ptu, (0.2, 0.0), 0.1)
        kill(emu)
        ptu.halt()
    finally:
        try:
            ptu.close()
            ptu.close()
        finally:
            emu.stop()


def test_silent_watchdog_trip_between_read_and_write_is_detected(emulator):
    """150 ms between read_state and write_command: the servos' watchdog (100 ms) trips, and the
    sync write that follows gets no reply (so no error).  The next cycle must notice, and it is a
    fault: motion again only after reenable()."""
    ptu = make_ptu(emulator.link, bus_watchdog_ms=100)
    ptu.open()
    try:
        drive(ptu, (0.6, 0.0), 0.3)
        ptu.read_state(0.05)
        time.sleep(0.15)  # the stall
        ptu.write_command(jv(0.6, 0.0))  # refused by the tripped servos, silently
        s = ptu.read_state(0.05)
        events = ptu.pop_events()
        assert any(e["event"] == "watchdog" for e in events), events
        assert ptu.counters["watchdog_trips"] == 1
        # a fault (like the UR's RTDE watchdog trip): no motion until reenable()
        assert s.mode == "fault" and not s.can_move and any("Bus Watchdog tripped" in f for f in s.faults), s
        with pytest.raises(HardwareError, match="reenable"):
            ptu.write_command(jv(0.6, 0.0))
        time.sleep(0.2)
        ctl = emulator.control()
        assert all(abs(x["velocity_units"]) < 0.5 for x in ctl.status()["servos"])  # at rest
        assert ptu.read_state(0.05).mode == "fault"  # still, however many cycles
        ptu.reenable()
        assert ctl.servo(1)["bus_watchdog"] == 0 and ctl.servo(1)["goal_velocity"] == 0  # old goal not resumed
        s = drive(ptu, (0.6, 0.0), 0.5)
        assert ctl.servo(1)["bus_watchdog"] == 5  # re-armed by the first command
        assert s.mode == "running" and s.dq[0] == pytest.approx(0.6, abs=0.06)  # and moving again
        assert ptu.counters["watchdog_trips"] == 1
    finally:
        ptu.close()


@pytest.mark.parametrize("torque_off_on_close", [False, True])
def test_close_after_a_watchdog_trip_leaves_the_unit_at_rest(emulator, torque_off_on_close):
    ptu = make_ptu(emulator.link, bus_watchdog_ms=100, torque_off_on_close=torque_off_on_close)
    ptu.open()
    ctl = emulator.control()
    try:
        drive(ptu, (0.6, -0.3), 0.3)
        time.sleep(0.2)  # the host stalls: the watchdog trips with a stale non-zero goal
        assert ctl.servo(1)["bus_watchdog"] == -1 and ctl.servo(1)["goal_velocity"] != 0
    finally:
        ptu.close()
    p0 = [s["position_units"] for s in ctl.status()["servos"]]
    time.sleep(2.0)
    servos = ctl.status()["servos"]
    for s, p in zip(servos, p0):
        assert s["goal_velocity"] == 0 and s["bus_watchdog"] == 0
        assert abs(s["velocity_units"]) < 0.5 and abs(s["position_units"] - p) < 2.0, s
        assert s["torque"] == (not torque_off_on_close)


def test_close_while_moving_without_torque_off_stops(emulator):
    ptu = make_ptu(emulator.link, bus_watchdog_ms=0, torque_off_on_close=False)
    ptu.open()
    ctl = emulator.control()
    try:
        drive(ptu, (0.5, 0.5), 0.3)
    finally:
        ptu.close()
    time.sleep(0.3)
    p0 = [s["position_units"] for s in ctl.status()["servos"]]
    time.sleep(2.0)
    for s, p in zip(ctl.status()["servos"], p0):
        assert s["goal_velocity"] == 0 and abs(s["position_units"] - p) < 2.0, s


def test_stale_reply_is_never_taken_for_another_request(emulator):
    """Issue 10 item 4 ("pan (ID 1) at 255 C" while the servo was at 35 C): every status packet of
    the pan servo is preceded by a copy of its previous one, so the reply to one request (the
    motion read, whose velocity bytes are FF while turning backwards) sits in front of the reply
    to the next (the health read)."""
    ptu = make_ptu(emulator.link)
    ptu.open()
    ctl = emulator.control()
    try:
        drive(ptu, (-0.3, 0.0), 0.2)
        ctl.call(op="faults", id=1, stale_count=100000)
        temps, volts = [], []
        end = time.monotonic() + 2.5  # two health periods
        while time.monotonic() < end:
            try:
                ptu.read_state(0.05)
                ptu.write_command(jv(-0.3, 0.0))
            except HardwareError:
                pass
            temps.append(ptu.health["temperature_c"][0])
            volts.append(ptu.health["input_voltage_v"][0])
            time.sleep(0.01)
        warnings = [e for e in ptu.pop_events() if e["event"] == "warning"]
        assert not warnings, warnings
        assert set(temps) == {35.0} and set(volts) == {12.0}
        assert ctl.status()["counters"]["stale_replies"] > 50
        # register reads too: a stale copy of another reply is never the value
        assert ptu.bus.read(1, 31, 1, "Temperature Limit") == 80
        ctl.call(op="clear_faults")
        assert ptu.read_state(0.05).mode == "running"
    finally:
        ptu.close()


def test_bus_hang_up_with_the_servos_powered_reconnects_them_at_rest(emulator):
    """The adapter hangs up (the emulator's close_bus: EIO on the host side) while the servos keep
    power: their watchdog trips with a stale non-zero goal.  Back on a new pty behind the same
    link, the reconnect brings them to rest (clearing the trip must not resume that goal)."""
    ptu = make_ptu(emulator.link, bus_watchdog_ms=100, reconnect_backoff_s=[0.05, 0.2])
    ptu.open()
    ctl = emulator.control()
    try:
        drive(ptu, (0.5, -0.3), 0.3)
        ctl.call(op="close_bus")
        errors = lost_bus_errors(ptu, cycles=5)
        assert errors and all(isinstance(e, HardwareError) and not e.terminal for e in errors)
        time.sleep(0.2)
        assert ctl.servo(1)["bus_watchdog"] == -1 and ctl.servo(1)["goal_velocity"] != 0
        ctl.call(op="reopen_bus")
        assert wait_for(lambda: any(e["event"] == "reconnected" for e in ptu.pop_events()), 10.0)
        time.sleep(0.3)
        for s in ctl.status()["servos"]:
            assert s["goal_velocity"] == 0 and s["bus_watchdog"] == 0 and s["torque"], s
            assert abs(s["velocity_units"]) < 0.5, s
        assert ptu.read_state(0.05).mode == "fault"
        ptu.reenable()
        s = drive(ptu, (0.3, 0.0), 0.4)
        assert s.mode == "running" and s.dq[0] == pytest.approx(0.3, abs=0.06)
    finally:
        ptu.close()


def test_reenable_while_reconnecting_tries_now_and_waits_boundedly(link):
    """An operator's enable during the backoff: the driver reopens the bus at once (not at the
    next backoff step, here 2 s away) and re-enables; with no bus it fails within a few seconds."""
    ptu = make_ptu(link, reconnect_backoff_s=[2.0, 5.0])
    emu = EmulatorProcess(link, (1, 2), ["--rt-priority", "50"])
    try:
        ptu.open()
        drive(ptu, (0.2, 0.0), 0.1)
        kill(emu)
        lost_bus_errors(ptu, cycles=2)
        t = time.monotonic()
        with pytest.raises(HardwareError, match="not reconnected yet"):
            ptu.reenable()  # no bus at all
        assert time.monotonic() - t < 5.0
        emu = EmulatorProcess(link, (1, 2), ["--rt-priority", "50"])
        t = time.monotonic()
        ptu.reenable()
        assert time.monotonic() - t < 3.0
        s = drive(ptu, (0.3, 0.0), 0.4)
        assert s.mode == "running" and s.dq[0] == pytest.approx(0.3, abs=0.06)
    finally:
        try:
            ptu.close()
        finally:
            emu.stop()
