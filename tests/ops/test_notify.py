"""sd_notify, the watchdog pinger and journald logging, against a real AF_UNIX datagram socket."""

from __future__ import annotations

import io
import logging
import os
import threading
import time

import pytest

from tests.ops.notify_socket import NotifySocket
from vsd.ops.journal import setup_logging, stream_is_journal
from vsd.ops.notify import SystemdNotifier
from vsd.ops.watchdog import WatchdogPinger


@pytest.fixture(params=[False, True], ids=["path", "abstract"])
def manager(request, tmp_path):
    sock = NotifySocket(str(tmp_path), abstract=request.param)
    yield sock
    sock.close()


@pytest.mark.timeout(10)
def test_ready_status_stopping_arrive_with_our_pid(manager):
    n = SystemdNotifier.from_env({"NOTIFY_SOCKET": manager.address})
    assert n.enabled and n.watchdog_interval_s is None
    assert n.ready("hardware initialised")
    assert n.status("servoing\nmulti line")
    assert n.stopping()
    assert n.extend_timeout(1.5)
    manager.receive(0.3)
    texts = [t for _, t, _ in manager.messages]
    assert texts == ["READY=1\nSTATUS=hardware initialised", "STATUS=servoing multi line", "STOPPING=1",
                     "EXTEND_TIMEOUT_USEC=1500000"]
    assert {pid for _, _, pid in manager.messages} == {os.getpid()}
    n.close()


def test_not_under_systemd_is_a_silent_noop():
    n = SystemdNotifier.from_env({})
    assert not n.enabled
    assert n.ready() is False and n.status("x") is False and n.watchdog() is False and n.stopping() is False


def test_watchdog_env_rules():
    pid = str(os.getpid())
    assert SystemdNotifier.from_env({"NOTIFY_SOCKET": "/x", "WATCHDOG_USEC": "2000000"}).watchdog_interval_s == 1.0
    assert SystemdNotifier.from_env({"NOTIFY_SOCKET": "/x", "WATCHDOG_USEC": "2000000",
                                     "WATCHDOG_PID": pid}).watchdog_usec == 2_000_000
    # the watchdog belongs to another process (e.g. we are a child): no pings from us
    assert SystemdNotifier.from_env({"NOTIFY_SOCKET": "/x", "WATCHDOG_USEC": "2000000",
                                     "WATCHDOG_PID": "1"}).watchdog_usec is None
    for bad in ("0", "-5", "abc", ""):
        assert SystemdNotifier.from_env({"NOTIFY_SOCKET": "/x", "WATCHDOG_USEC": bad}).watchdog_usec is None


def test_unset_environment(monkeypatch):
    monkeypatch.setenv("NOTIFY_SOCKET", "/run/x")
    monkeypatch.setenv("WATCHDOG_USEC", "1000")
    n = SystemdNotifier.from_env(unset_environment=True)
    assert n.address == "/run/x" and n.watchdog_usec == 1000
    assert "NOTIFY_SOCKET" not in os.environ and "WATCHDOG_USEC" not in os.environ


def test_send_failure_returns_false_and_recovers(tmp_path):
    sock = NotifySocket(str(tmp_path))
    n = SystemdNotifier(sock.address)
    assert n.status("one")
    sock.close()
    os.unlink(sock.address)
    assert n.status("gone") is False  # never raises
    sock2 = NotifySocket(str(tmp_path))  # the manager re-creates its socket at the same path
    try:
        assert n.status("back")
        assert sock2.wait_for("STATUS=back", 1.0)
    finally:
        sock2.close()
        n.close()


@pytest.mark.timeout(15)
def test_pinger_pings_periodically_only_while_healthy(tmp_path):
    manager = NotifySocket(str(tmp_path))
    n = SystemdNotifier.from_env({"NOTIFY_SOCKET": manager.address, "WATCHDOG_USEC": "100000"})
    assert n.watchdog_interval_s == pytest.approx(0.05)
    healthy = threading.Event()
    healthy.set()
    pinger = WatchdogPinger(n, healthy.is_set)
    try:
        assert pinger.start()
        manager.receive(0.5)
        pings = [t for t, m, _ in manager.messages if m == "WATCHDOG=1"]
        assert 4 <= len(pings) <= 12, len(pings)  # ~10 at 50 ms, never a burst
        gaps = [b - a for a, b in zip(pings, pings[1:])]
        assert max(gaps) < 0.3
        healthy.clear()  # the control loop stalls
        manager.receive(0.1)  # let the pinger notice
        stalled_from = time.monotonic()
        manager.receive(0.5)
        late = [t for t, m, _ in manager.messages if m == "WATCHDOG=1" and t > stalled_from]
        assert late == []
        assert "STATUS=control loop stalled: watchdog pings withheld" in manager.lines()
        assert pinger.withheld >= 5
        healthy.set()  # it recovers
        recovered_from = time.monotonic()
        manager.receive(0.3)
        assert [t for t, m, _ in manager.messages if m == "WATCHDOG=1" and t > recovered_from]
        assert "STATUS=control loop healthy again" in manager.lines()
    finally:
        pinger.stop()
    assert not pinger.running
    manager.receive(0.15)
    after = time.monotonic()
    assert not [t for t, m, _ in manager.receive(0.2) if m == "WATCHDOG=1" and t > after]
    manager.close()


@pytest.mark.timeout(10)
def test_health_check_that_raises_reads_as_unhealthy(manager):
    n = SystemdNotifier(manager.address, watchdog_usec=100000)

    def broken() -> bool:
        raise RuntimeError("loop stats unavailable")

    p = WatchdogPinger(n, broken)
    assert p.check_once() is False and p.check_once() is False
    assert p.withheld == 2 and p.pings == 0
    manager.receive(0.2)
    assert "WATCHDOG=1" not in manager.lines()


def test_pinger_without_watchdog_starts_no_thread():
    before = threading.active_count()
    p = WatchdogPinger(SystemdNotifier("/nonexistent"), lambda: True)
    assert p.start() is False and not p.running
    p = WatchdogPinger(SystemdNotifier(None, watchdog_usec=100000), lambda: True)
    assert p.start() is False
    assert threading.active_count() == before


# -- logging ---------------------------------------------------------------------------------

def test_journal_format_and_priorities(tmp_path):
    path = tmp_path / "stderr.txt"
    with open(path, "w") as f:
        st = os.fstat(f.fileno())
        env = {"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"}
        assert stream_is_journal(f, env)
        handle = setup_logging("debug", stream=f, env=env)
        try:
            assert handle.journal
            log = logging.getLogger("vsd.test")
            log.debug("dbg")
            log.info("started %d", 3)
            log.warning("late")
            try:
                raise ValueError("bad")
            except ValueError:
                log.exception("failed")
        finally:
            handle.close()
    lines = path.read_text().splitlines()
    assert lines[:4] == ["<7>vsd.test: dbg", "<6>vsd.test: started 3", "<4>vsd.test: late", "<3>vsd.test: failed"]
    assert len(lines) > 5 and all(line.startswith("<3>vsd.test: ") for line in lines[3:])
    assert "ValueError: bad" in lines[-1]


def test_console_format_when_not_journal():
    buf = io.StringIO()
    assert not stream_is_journal(buf, {"JOURNAL_STREAM": "1:2"})
    handle = setup_logging("info", stream=buf, env={}, queued=False)
    try:
        logging.getLogger("vsd.x").debug("hidden")
        logging.getLogger("vsd.x").warning("shown")
    finally:
        handle.close()
    out = buf.getvalue().splitlines()
    assert len(out) == 1 and out[0].endswith("WARNING vsd.x: shown") and out[0][:4].isdigit()


def test_full_queue_drops_instead_of_blocking():
    class Slow(io.StringIO):
        def write(self, s):
            time.sleep(0.01)
            return super().write(s)

    handle = setup_logging("info", stream=Slow(), env={}, queue_size=5, repeat_window_s=None)  # the queue itself
    try:
        t0 = time.perf_counter()
        for i in range(200):
            logging.getLogger("vsd.flood").info("line %d", i)
        assert time.perf_counter() - t0 < 0.5  # the caller never waited for the writer
        assert handle.dropped > 100
    finally:
        handle.close()
