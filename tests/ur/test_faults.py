"""Every fault the emulator's fault interface injects gives the driver's state a clear reason
naming what happened, one event (pop_events), a refused command, and recovery only through an
explicit reenable(); a killed and restarted controller is reconnected by the supervisor.

Each test gets the module's arm in fresh state (conftest.fresh_state)."""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

from vsd.errors import HardwareError, SafetyStop, Timeout
from vsd.interfaces import RobotCommand

from .conftest import EmulatedUR, make_arm, on_control_thread

EMULATOR = (None, [])  # a free loopback address
pytestmark = pytest.mark.timeout(40)


def twist(*v) -> RobotCommand:
    return RobotCommand("twist", np.array(v, dtype=float))


def step(arm, cmd: RobotCommand, always_write: bool = False) -> tuple[str | None, str]:
    """One control cycle as the daemon does it (``always_write``: the command even when the state
    says the robot cannot move -- the race of a link dying between the read and the write):
    (error text or None, state mode after it)."""
    err = None
    try:
        state = arm.read_state(0.05)
        if state.can_move or always_write:
            arm.write_command(cmd)
        mode = state.mode
    except HardwareError as exc:
        err, mode = str(exc), "error"
    return err, mode


def run(arm, cmd: RobotCommand, seconds: float, always_write: bool = False) -> tuple[list[str], list]:
    """Control cycles at ~500 Hz for ``seconds`` on a SCHED_FIFO thread, as the daemon's:
    (distinct error texts, distinct (mode, faults))."""
    return on_control_thread(_run, arm, cmd, seconds, always_write)


def _run(arm, cmd: RobotCommand, seconds: float, always_write: bool) -> tuple[list[str], list]:
    errors: list[str] = []
    states: list = []
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        err, _ = step(arm, cmd, always_write)
        if err is not None and err not in errors:
            errors.append(err)
        try:
            s = arm.read_state(0.05)
            key = (s.mode, s.faults)
            if key not in states:
                states.append(key)
        except HardwareError:
            pass
        time.sleep(0.002)
    return errors, states


def reenable_and_check_it_moves(arm) -> None:
    """reenable(), then 0.3 s of 2 cm/s up: the TCP rose by more than 2 mm."""
    arm.reenable()
    z0 = arm.read_state(0.1).b_T_e[2, 3]
    run(arm, twist(0.0, 0.0, 0.02, 0.0, 0.0, 0.0), 0.3)
    arm.halt()
    assert arm.read_state(0.1).b_T_e[2, 3] > z0 + 0.002


def wait_mode(arm, pred, timeout_s: float, what: str):
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        try:
            s = arm.read_state(0.05)
            if pred(s.mode):
                return s
        except HardwareError:
            pass
        time.sleep(0.01)
    raise AssertionError(f"timed out waiting for {what}")


def events(arm) -> list[dict]:
    return arm.pop_events()


def names(evs: list[dict]) -> list[str]:
    return [e["event"] for e in evs]


@pytest.mark.parametrize("fault, args, mode, reason", [
    ("protective_stop", {"reason": "test"}, "protective_stop", "protective"),
    ("emergency_stop", {}, "emergency_stop", "emergency stop"),
    ("stop_program", {}, "program_stopped", "control script not running"),
])
def test_a_safety_or_program_stop_names_itself_once_and_needs_reenable(arm, emulator, fault, args, mode, reason):
    run(arm, twist(0.0, 0.0, 0.01, 0.0, 0.0, 0.0), 0.1)
    emulator.faults.call(fault, **args)
    s = wait_mode(arm, lambda m: m == mode, 2.0, mode)
    assert any(reason in f for f in s.faults), s.faults
    errors, _ = run(arm, twist(0.0, 0.0, 0.01, 0.0, 0.0, 0.0), 0.3)  # the daemon keeps cycling
    evs = [e for e in events(arm) if e["event"] == mode]
    assert len(evs) == 1 and reason in evs[0]["reason"] and "re-enable" in evs[0]["reason"], evs
    expected = SafetyStop if mode != "program_stopped" else HardwareError
    with pytest.raises(expected, match=reason):
        arm.write_command(twist(0.0, 0.0, 0.01, 0.0, 0.0, 0.0))
    t_end = time.monotonic() + 2.0
    while max(abs(x) for x in emulator.status()["tcp_speed"]) > 0.0:
        assert time.monotonic() < t_end, "the arm did not come to rest"
        time.sleep(0.01)
    if fault == "emergency_stop":
        emulator.faults.call("release_emergency_stop")
    if fault == "protective_stop":
        time.sleep(0.45)  # the controller's unlock delay (0.4 s here)
    # the cause is gone on the controller, yet only an explicit re-enable brings motion back
    time.sleep(0.1)
    assert not arm.read_state(0.1).can_move
    reenable_and_check_it_moves(arm)


def test_a_stalled_stream_is_one_event_and_one_fault_text_then_a_summary(arm, emulator):
    """The unreachable-stream log flood: the same Timeout text for the whole outage (a daemon that
    logs each new fault text logs it once), one stream_stalled event, one summary when data flow
    again -- not one per cycle."""
    arm.read_state(0.1)
    emulator.faults.call("stall", seconds=0.8)
    texts = []
    n = 0
    t_end = time.monotonic() + 0.7
    while time.monotonic() < t_end:
        try:
            arm.read_state(0.02)
        except Timeout as exc:
            texts.append(str(exc))
        n += 1
    assert len(texts) >= 5, f"{len(texts)} timeouts in {n} reads"
    assert len(set(texts)) == 1 and "stream stalled" in texts[0], set(texts)
    time.sleep(0.3)
    arm.read_state(0.2)  # data again
    evs = events(arm)
    stalled = [e for e in evs if e["event"] == "stream_stalled"]
    resumed = [e for e in evs if e["event"] == "stream_resumed"]
    assert len(stalled) == 1 and "no RTDE data for" in stalled[0]["reason"], evs
    assert len(resumed) == 1 and "repeats not reported" in resumed[0]["reason"], evs


def test_injected_latency_keeps_a_clear_state(arm, emulator):
    """Packages 150 ms late: a stale stream is a Timeout naming the stall, never a crash or a
    motion; the arm is usable again once the latency is gone (after a re-enable if the
    watchdog stopped the program meanwhile)."""
    emulator.faults.call("set_latency", seconds=0.15)
    errors, states = run(arm, twist(0.0, 0.0, 0.0, 0.0, 0.0, 0.0), 0.5)
    assert all("stream stalled" in e or "motion refused" in e for e in errors), errors
    emulator.faults.call("set_latency", seconds=0.0)
    time.sleep(0.3)
    s = arm.read_state(0.2)
    if s.mode != "running":
        arm.reenable()
    assert arm.read_state(0.1).mode == "running"


def test_dropped_connections_name_the_loss_and_recover_after_reconnect_and_reenable(arm, emulator):
    run(arm, twist(0.0, 0.0, 0.0, 0.0, 0.0, 0.0), 0.05)
    emulator.faults.call("drop_connections", refuse_s=0.5)
    s = wait_mode(arm, lambda m: m == "disconnected", 1.0, "disconnected")
    assert "RTDE stream lost" in s.faults[0], s.faults
    errors, _ = run(arm, twist(0.01, 0.0, 0.0, 0.0, 0.0, 0.0), 0.2)
    assert errors == [] or all("RTDE stream lost" in e for e in errors), errors
    with pytest.raises(HardwareError, match="RTDE stream lost"):
        arm.write_command(twist(0.01, 0.0, 0.0, 0.0, 0.0, 0.0))
    s = wait_mode(arm, lambda m: m != "disconnected", 8.0, "reconnected")
    assert s.mode == "idle" and "re-enable" in s.faults[0] and "connection lost" in s.faults[0], s.faults
    evs = events(arm)
    lost = [e for e in evs if e["event"] == "disconnected"]
    assert len(lost) == 1 and "RTDE stream lost" in lost[0]["reason"], evs
    assert "reconnected" in names(evs)
    arm.reenable()
    assert arm.read_state(0.1).mode == "running"


def drop_and_wait_for_reconnect(arm, emulator, timeout_s: float = 10.0, refuse_s: float = 0.2) -> None:
    """The emulator drops the RTDE connections (refusing new ones for ``refuse_s``); wait until
    the driver's supervisor has reconnected once more."""
    n = arm.counters["reconnects"]
    emulator.faults.call("drop_connections", refuse_s=refuse_s)
    t_end = time.monotonic() + timeout_s
    while arm.counters["reconnects"] == n:
        assert time.monotonic() < t_end, "no reconnect"
        time.sleep(0.01)


def test_reconnects_reuse_the_rtde_objects_so_no_descriptor_or_object_accumulates(arm, emulator):
    """Issue 10, the soak's RSS growth: every reconnect built a new ur-rtde pair and kept the old
    one until close() (its destructor holds the GIL for ~1 s): 24 file descriptors and ~70 kB
    each, measured (a long run with reconnects would exhaust the descriptor limit).  The
    supervisor now reconnects the lost pair's own objects: after several lost links, no more
    descriptors and nothing retired, and the arm moves again after reenable()."""
    def fds() -> int:
        return len(os.listdir("/proc/self/fd"))

    before = fds()
    for _ in range(4):
        drop_and_wait_for_reconnect(arm, emulator)
    assert fds() <= before + 2, (before, fds())  # was +24 per reconnect
    assert arm._retired == []
    reenable_and_check_it_moves(arm)


def test_a_lost_link_starts_no_python_thread(arm, emulator, monkeypatch):
    """Issue 10, the soak's one +8 MB RSS step: under the daemon's mlockall(MCL_FUTURE) a thread
    started while the others run takes a new 8 MiB stack that stays resident.  The driver used
    two threads to disconnect and one per connect attempt; losing and regaining the link now
    starts none (the connect worker lives from open() to close())."""
    import threading

    started: list[str] = []
    original = threading.Thread.start

    def counting_start(self):
        started.append(self.name)
        return original(self)

    monkeypatch.setattr(threading.Thread, "start", counting_start)
    for _ in range(2):
        drop_and_wait_for_reconnect(arm, emulator)
    assert started == []


def script_uploads(emulator) -> int:
    return sum("program 'rtde_control' received" in str(e) for e in emulator.status()["events"])


def test_ur_rtde_reconnecting_by_itself_neither_crashes_the_daemon_nor_storms_the_controller(arm, emulator):
    """Issue 10, the soak's SIGSEGV: when a controller accepts again at once after dropping the
    stream, ur-rtde 1.6.5's control interface reconnects by itself on its receive thread, never
    resets its "should reconnect" flag, re-uploads the control script again and again and then
    crashes (measured with ur-rtde alone: 6 uploads in under a second, then SIGSEGV; through the
    driver the test process died in 6 of 8 such drops).  ur-rtde now lives in a child process
    (drivers/ur_arm/rtde_process.py) that the supervisor kills at the loss: the driver survives
    every drop, the controller sees one upload per reconnect, and motion comes back after
    reenable()."""
    assert arm.settings.rtde_process
    for _ in range(4):
        drop_and_wait_for_reconnect(arm, emulator, refuse_s=0.0)
    before = script_uploads(emulator)
    time.sleep(1.0)  # a storm would go on uploading after the reconnect
    assert script_uploads(emulator) == before, emulator.status()["events"]
    evs = events(arm)
    assert names(evs).count("disconnected") == 4, evs
    reenable_and_check_it_moves(arm)


def test_a_crash_of_ur_rtde_is_a_lost_link_that_says_so(arm, emulator):
    """The ur-rtde process dying (here SIGSEGV sent to it; ur-rtde's own crash above) is a lost
    link named as a crash, never a dead daemon: refused motion, one event, a reconnect, motion
    again after reenable()."""
    run(arm, twist(0.0, 0.0, 0.0, 0.0, 0.0, 0.0), 0.05)
    os.kill(arm._link.pid, signal.SIGSEGV)
    s = wait_mode(arm, lambda m: m == "disconnected", 2.0, "disconnected")
    with pytest.raises(HardwareError, match="RTDE"):
        arm.write_command(twist(0.01, 0.0, 0.0, 0.0, 0.0, 0.0))
    s = wait_mode(arm, lambda m: m != "disconnected", 8.0, "reconnected")
    assert s.mode == "idle" and "ur-rtde crashed (SIGSEGV)" in s.faults[0], s.faults
    lost = [e for e in events(arm) if e["event"] == "disconnected"]
    assert len(lost) == 1 and "ur-rtde crashed (SIGSEGV)" in lost[0]["reason"], lost
    arm.reenable()
    assert arm.read_state(0.1).mode == "running"


def test_a_killed_controller_says_so_and_a_restarted_one_is_reconnected():
    """Issue 10 item 11: the emulator SIGKILLed while the driver streams.  Every fault text says
    the RTDE stream was lost (never ur-rtde's own reconnect failing at the dashboard), the state
    soon says the controller is gone (its port refuses), the refused reconnects are one event;
    after a restart on the same address the supervisor reconnects, and motion comes back only
    after reenable()."""
    emu = EmulatedUR(None, ["--unlock-delay", "0.4", "--rt-priority", "70"])
    address = emu.address
    arm = make_arm(address)
    arm.open()
    restarted = None
    try:
        run(arm, twist(0.0, 0.0, 0.01, 0.0, 0.0, 0.0), 0.3)
        os.kill(emu.proc.pid, signal.SIGKILL)
        emu.proc.proc.wait(5)
        errors, states = run(arm, twist(0.0, 0.0, 0.01, 0.0, 0.0, 0.0), 1.5, always_write=True)
        assert errors, "no fault after the controller died"
        for text in errors:
            assert "RTDE stream lost" in text and "dashboard" not in text.split("(then")[0], text
        for mode, faults in states:
            assert mode == "running" or (mode == "disconnected" and "RTDE stream lost" in faults[0]), (mode, faults)
        s = arm.read_state(0.1)
        # The loss probe races the dying process: its port either refuses, or still accepted
        # (the kernel's backlog) and then closed during the handshake.  Both say "gone".
        assert s.mode == "disconnected" and "controller gone" in s.faults[0], s.faults
        assert "refused" in s.faults[0] or "during the handshake" in s.faults[0], s.faults
        evs = events(arm)
        lost = [e for e in evs if e["event"] == "disconnected"]
        assert len(lost) == 1 and "controller gone" in lost[0]["reason"], evs
        assert names(evs).count("reconnect_failed") == 1, evs  # several attempts, one event
        assert arm.counters["disconnects"] == 1

        restarted = EmulatedUR(address, ["--unlock-delay", "0.4", "--rt-priority", "70"])
        s = wait_mode(arm, lambda m: m != "disconnected", 10.0, "reconnected")
        assert s.mode == "idle" and "re-enable" in s.faults[0], s.faults
        with pytest.raises(HardwareError):
            arm.write_command(twist(0.0, 0.0, 0.01, 0.0, 0.0, 0.0))
        evs = events(arm)
        back = [e for e in evs if e["event"] == "reconnected"]
        assert len(back) == 1 and "repeats not reported" in back[0]["reason"], evs
        arm.reenable()
        z0 = arm.read_state(0.1).b_T_e[2, 3]
        run(arm, twist(0.0, 0.0, 0.02, 0.0, 0.0, 0.0), 0.3)
        arm.halt()
        assert arm.read_state(0.1).b_T_e[2, 3] > z0 + 0.002
    finally:
        arm.close()
        if restarted is not None:
            restarted.close()
        emu.close()


def test_reenable_while_reconnecting_cuts_the_backoff_short():
    """Issue 10, the soak's emulator_killed under load: the controller came back while the
    supervisor waited out a backoff of seconds, the operator's enable failed at once ("not
    connected") and the daemon stayed in fault.  reenable() now asks the supervisor to try at
    once and waits for the link within its timeout."""
    emu = EmulatedUR(None, ["--unlock-delay", "0.4", "--rt-priority", "70"])
    address = emu.address
    arm = make_arm(address, reconnect_backoff_s=[3.0, 5.0])
    arm.open()
    restarted = None
    try:
        os.kill(emu.proc.pid, signal.SIGKILL)
        emu.proc.proc.wait(5)
        wait_mode(arm, lambda m: m == "disconnected", 2.0, "disconnected")
        t_end = time.monotonic() + 3.0
        while "reconnect_failed" not in names(events(arm)):  # now in its 3 s backoff
            assert time.monotonic() < t_end, "no failed reconnect"
            time.sleep(0.02)
        restarted = EmulatedUR(address, ["--unlock-delay", "0.4", "--rt-priority", "70"])
        t0 = time.monotonic()
        arm.reenable(8.0)
        assert time.monotonic() - t0 < 2.5  # well before the 3 s backoff ran out
        assert arm.read_state(0.1).mode == "running"
    finally:
        arm.close()
        if restarted is not None:
            restarted.close()
        emu.close()


def _command_until_the_link_fails_then_halt(arm, seconds: float) -> str | None:
    """The daemon's reaction, on a SCHED_FIFO thread: command at ~500 Hz (also when the state
    says it cannot move: a link dying between the read and the write), and at the first error
    halt() as the daemon does after a fault.  Returns that error."""
    def body():
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            err, _ = step(arm, twist(0.0, 0.0, 0.01, 0.0, 0.0, 0.0), always_write=True)
            if err is not None:
                arm.halt()
                return err
            time.sleep(0.002)
        return None
    return on_control_thread(body)


def test_a_connection_ending_under_a_command_is_a_lost_link_reconnected_at_once(arm, emulator):
    """The soak's finding: when the connection ended under a speedL (ur-rtde: "End of file", or
    its own reconnect inside the call failing), the halt that follows waited 10 s on speedStop
    before the child was killed, and an enable meanwhile failed.  Now the link is lost at once:
    reconnected and moving again after reenable() within a few seconds, every time (6 drops:
    before the fix about half of them hung; 1 of 2 runs of 4 drops passed by luck)."""
    for _ in range(6):
        n = arm.counters["reconnects"]
        t0 = time.monotonic()
        emulator.faults.call("drop_connections", refuse_s=0.3)
        assert _command_until_the_link_fails_then_halt(arm, 2.0) is not None, "no fault after the drop"
        while arm.counters["reconnects"] == n:
            assert time.monotonic() - t0 < 5.0, f"not reconnected 5 s after the drop: {names(events(arm))}"
            time.sleep(0.01)
        reenable_and_check_it_moves(arm)
        evs = events(arm)  # a call left hanging is ended within its own bound (1-3 s), never 10 s
        assert not any("within 10 s" in str(e.get("reason", "")) for e in evs), evs
