"""The real daemon under a fake service manager: READY=1 after start-up (from the main pid),
STATUS= lines, WATCHDOG=1 every WATCHDOG_USEC/2 while the control loop runs, no ping while it
is stalled (the daemon's stall debug hook), pings again after, and STOPPING=1 then exit 0 on
SIGTERM well within the unit's TimeoutStopSec."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.ops.daemon_proc import TEST_OVERRIDES, free_port
from tests.ops.notify_socket import NotifySocket

REPO = Path(__file__).resolve().parents[2]
WATCHDOG_USEC = 400_000  # pings every 0.2 s
STALL_AT_S, STALL_S = 3.0, 3.0


def unit_timeout_stop_s() -> float:
    for line in (REPO / "configs" / "vsd.service").read_text().splitlines():
        if line.startswith("TimeoutStopSec="):
            return float(line.split("=", 1)[1].rstrip("s"))
    raise AssertionError("TimeoutStopSec missing from the unit")


def pings(sock: NotifySocket, after: float = 0.0) -> list[float]:
    return [t for t, text, _ in sock.messages if "WATCHDOG=1" in text.splitlines() and t > after]


@pytest.mark.timeout(90)
def test_ready_watchdog_stall_and_stopping(tmp_path):
    sock = NotifySocket(str(tmp_path))
    env = dict(os.environ, NOTIFY_SOCKET=sock.address, WATCHDOG_USEC=str(WATCHDOG_USEC),
               VSD_TEST_STALL_AT_S=str(STALL_AT_S), VSD_TEST_STALL_S=str(STALL_S))
    argv = [sys.executable, "-m", "tests.ops.stalling_vsd", "run", "--duration", "60",
            "--set", f"zenoh.listen=['tcp/127.0.0.1:{free_port()}']"]
    for o in TEST_OVERRIDES:
        argv += ["--set", o]
    err = open(tmp_path / "daemon.err", "wb")
    st = os.fstat(err.fileno())  # as under systemd: stderr is "the journal stream"
    env["JOURNAL_STREAM"] = f"{st.st_dev}:{st.st_ino}"
    proc = subprocess.Popen(argv, env=env, cwd=str(REPO), stdout=subprocess.DEVNULL, stderr=err,
                            stdin=subprocess.DEVNULL)
    try:
        ready = sock.wait_for("READY=1", 30.0)
        assert ready is not None, (tmp_path / "daemon.err").read_text()[-2000:]
        t_ready, _, pid = ready
        assert pid == proc.pid  # NotifyAccess=main: only the main process may notify
        # healthy: periodic pings at WATCHDOG_USEC/2 once the loop cycles (the stall is armed
        # STALL_AT_S after that: start-up may take seconds on a loaded machine)
        first = sock.wait_for("WATCHDOG=1", 30.0)
        assert first is not None, (tmp_path / "daemon.err").read_text()[-2000:]
        t_first = first[0]
        sock.receive(STALL_AT_S - 1.0)
        before = [t for t in pings(sock, t_ready) if t < t_first + STALL_AT_S - 0.5]
        assert len(before) >= 5, before
        gaps = [b - a for a, b in zip(before, before[1:])]
        assert max(gaps) < 1.0, gaps  # nominally 0.2 s; slack for a loaded test machine
        # the control loop stalls for STALL_S: pings are withheld, then resume
        sock.receive(STALL_S + 2.0)
        all_pings = pings(sock, t_ready)
        gaps = [(b - a, a) for a, b in zip(all_pings, all_pings[1:])]
        longest, started = max(gaps)
        assert longest > STALL_S - 1.0, gaps  # no ping while stalled (0.5 s grace in loop_healthy)
        assert started > t_first + STALL_AT_S - 1.0
        assert pings(sock, started + longest + 0.01), "pings did not resume after the stall"
        statuses = [line for line in sock.lines() if line.startswith("STATUS=")]
        assert len(statuses) >= 2 and any("stalled" in s for s in statuses)
        assert proc.poll() is None
        # SIGTERM: STOPPING=1, robot brought to rest, exit 0 within TimeoutStopSec
        t_term = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        assert sock.wait_for("STOPPING=1", 5.0) is not None
        rc = proc.wait(unit_timeout_stop_s())
        assert rc == 0, (tmp_path / "daemon.err").read_text()[-2000:]
        assert time.monotonic() - t_term < unit_timeout_stop_s()
        # journald-friendly logs: every stderr line carries its syslog priority
        logged = [x for x in (tmp_path / "daemon.err").read_text().splitlines() if x.strip()]
        assert logged and all(re.match(r"<[0-7]>\S+: ", x) for x in logged), logged[:5]
        assert any(x.startswith("<3>") or x.startswith("<4>") for x in logged)  # the stall was reported
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        err.close()
        sock.close()
