"""Issue 10 follow-ups from the fault-injection soak: a servo that stops answering is a fault
within 100 ms (not after missed_reads x a full reply timeout), and a start-up whose first reads
miss replies under load is retried, not failed.  Through the real dynamixel-sdk into the
emulated chain."""

import time

import numpy as np
import pytest

from vsd.errors import HardwareError, Timeout

from .conftest import jv, make_ptu

pytestmark = pytest.mark.timeout(60)

INST_SYNC_READ = 0x82
#: the issue's bound: fault -> event and mode
REACTION_S = 0.100


def cycle_until_raised(ptu, v, limit_s=3.0, period_s=0.005):
    """The daemon's cycle (read, write) until read_state raises -> (the error, the states read)."""
    states = []
    end = time.monotonic() + limit_s
    while time.monotonic() < end:
        try:
            states.append(ptu.read_state(0.05))
        except HardwareError as exc:
            return exc, states
        ptu.write_command(jv(*v))
        time.sleep(period_s)
    return None, states


def test_servo_that_stops_answering_is_a_fault_within_100_ms(emulator):
    # the soak's config bridges up to 25 lost replies by count: the time bound must win
    ptu = make_ptu(emulator.link, missed_reads=25, bus_watchdog_ms=100, silent_after_ms=50)
    ctl = emulator.control()
    ptu.open()
    try:
        err, _ = cycle_until_raised(ptu, (0.4, 0.3), limit_s=0.3)  # moving, watchdog armed
        assert err is None
        ptu.pop_events()
        t_inj_ns = time.monotonic_ns()  # before the emulator applies it: generous to the driver
        ctl.call(op="faults", id=2, no_reply_rate=1.0)
        err, states = cycle_until_raised(ptu, (0.4, 0.3))
        assert isinstance(err, Timeout), err
        msg = str(err)
        assert "tilt (ID 2) silent" in msg and "reenable" in msg and "\n" not in msg, msg
        ev = [e for e in ptu.pop_events() if e["event"] == "servo_silent"]
        assert len(ev) == 1 and ev[0]["id"] == 2, ev
        # the driver's own stamps: its time since the first miss, and its detection stamp vs the
        # injection (the latter load-tolerant: the bridge of 50 ms plus one read under load)
        assert ev[0]["silent_ms"] <= 1e3 * REACTION_S, ev
        detect_s = (ev[0]["stamp_ns"] - t_inj_ns) / 1e9
        assert detect_s <= 1.5 * REACTION_S, f"detected {detect_s * 1e3:.0f} ms after the injection"
        # raised once (one fault event); while it stays silent: mode fault, at rest, no commands
        s = ptu.read_state(0.05)
        assert s.mode == "fault" and not s.can_move and np.all(s.dq == 0), s
        assert any("tilt (ID 2) silent" in f for f in s.faults), s.faults
        with pytest.raises(HardwareError, match="silent"):
            ptu.write_command(jv(0.4, 0.3))
        # at rest: goal 0 reached both (the silent one hears); its watchdog stays armed (the
        # host sends nothing during this sleep, so it trips: the dead-man in force)
        time.sleep(0.3)
        for s in ctl.status()["servos"]:
            assert s["goal_velocity"] == 0 and abs(s["velocity_units"]) < 0.5, s
        assert ctl.servo(2)["bus_watchdog"] in (5, -1)
        # it answers again (the daemon holds its fault until enable -> reenable())
        ctl.call(op="clear_faults")
        ptu.reenable()
        assert ptu.read_state(0.05).mode == "running"
        err, states = cycle_until_raised(ptu, (0.0, 0.4), limit_s=0.4)
        assert err is None and states[-1].dq[1] == pytest.approx(0.4, abs=0.06)
    finally:
        ptu.close()


def test_silent_servo_reenable_fails_clearly_while_it_stays_silent(emulator):
    ptu = make_ptu(emulator.link)
    ctl = emulator.control()
    ptu.open()
    try:
        assert cycle_until_raised(ptu, (0.0, 0.0), limit_s=0.05)[0] is None  # armed
        ctl.call(op="faults", id=1, no_reply_rate=1.0)
        err, _ = cycle_until_raised(ptu, (0.0, 0.0))
        assert isinstance(err, Timeout) and "pan (ID 1) silent" in str(err)
        with pytest.raises(HardwareError, match="pan"):
            ptu.reenable()
        s = ptu.read_state(0.05)
        assert s.mode == "fault" and any("pan (ID 1) silent" in f for f in s.faults), s.faults
    finally:
        ptu.close()


def test_a_lost_read_is_still_bridged(emulator):
    """The time bound must not turn an isolated loss into a fault: a read whose two attempts
    both lose their reply answers with the last state, the next one is fresh."""
    ptu = make_ptu(emulator.link, missed_reads=4)
    ctl = emulator.control()
    ptu.open()
    try:
        good = ptu.read_state(0.05)
        ctl.call(op="faults", id=2, no_reply_count=2, instruction=INST_SYNC_READ)
        s = ptu.read_state(0.05)
        assert s.stamp_ns == good.stamp_ns and ptu.counters["missed_reads"] == 1
        s = ptu.read_state(0.05)
        assert s.stamp_ns > good.stamp_ns and s.mode == "running"
        assert not [e for e in ptu.pop_events() if e["event"] == "servo_silent"]
    finally:
        ptu.close()


def test_start_up_retries_the_first_reads_that_miss_replies(emulator):
    """Issue: 'a Dynamixel daemon once failed to start (pan (ID 1): sync read: no reply)' under
    load.  Six lost sync-read replies in a row (the first cyclic reads of open()) are retried
    within a bounded window; the start succeeds."""
    emulator.control().call(op="faults", id=1, no_reply_count=6, instruction=INST_SYNC_READ)
    ptu = make_ptu(emulator.link, retries=1)
    try:
        t = time.monotonic()
        ptu.open()
        assert time.monotonic() - t < 5.0
        s = ptu.read_state(0.05)
        assert s.mode == "running" and ptu.counters["rx_timeouts"] >= 6
    finally:
        ptu.close()


def test_start_up_still_fails_clearly_when_a_servo_never_answers_the_reads(emulator):
    emulator.control().call(op="faults", id=1, no_reply_rate=1.0, instruction=INST_SYNC_READ)
    ptu = make_ptu(emulator.link)
    t = time.monotonic()
    with pytest.raises(Timeout, match="pan .ID 1.: sync read: no reply"):
        ptu.open()
    assert time.monotonic() - t < 5.0  # bounded


def test_a_motion_request_does_not_keep_the_bus_unserved(emulator):
    """The soak polls the emulator's motion record (seconds of rows at 2 ms); encoding it in one
    go left the bus unanswered for tens of ms (the soak saw 'pan (ID 1) silent' with nothing
    injected).  Every cyclic read must be answered while such requests are served."""
    import threading

    ptu = make_ptu(emulator.link)
    ptu.open()
    ctl = emulator.control()
    try:
        time.sleep(4.0)  # 2,000 motion rows
        t0 = time.monotonic() - 10.0
        rows, done = [], threading.Event()

        def poll():
            try:
                for _ in range(8):
                    rows.append(len(ctl.call(op="motion", since_s=t0)["rows"]))
            finally:
                done.set()

        th = threading.Thread(target=poll)
        before = ptu.counters["rx_timeouts"]
        th.start()
        while not done.is_set():
            ptu.read_state(0.05)
            time.sleep(0.002)
        th.join()
        assert min(rows) >= 1500, rows
        assert ptu.counters["rx_timeouts"] == before, ptu.counters
    finally:
        ptu.close()
