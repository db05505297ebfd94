"""The bus process (issue 11) and the daemon-side fault items of issue 10, on the real daemon:
stop is never lost in a flood (item 5), wildcard queries answered on concrete keys (item 9), a
killed bus process brings the robot to rest, is reported and restarted, and a SIGKILLed daemon
takes its bus process with it."""

from __future__ import annotations

import json
import logging
import os
import signal
import time

import pytest
import zenoh

from tests.ops.daemon_proc import DaemonProcess, free_port, get_json
from vsd.config import load_config
from vsd.runtime.daemon import Daemon

pytestmark = pytest.mark.timeout(120)

LIGHT = {"runtime": {"fifo_priority": 0, "spin_us": 0.0, "progress": "never"}}


def _peer(connect: list[str] | None = None, listen: list[str] | None = None):
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps(connect or []))
    conf.insert_json5("listen/endpoints", json.dumps(listen or []))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def _daemon(extra: dict, port: int) -> Daemon:
    over = {**LIGHT, "zenoh": {"listen": [f"tcp/127.0.0.1:{port}"]}}
    for k, v in extra.items():
        over[k] = {**over.get(k, {}), **v}
    return Daemon(load_config(None, over))


def _wait_status(session, name="sim", timeout_s=30.0, pred=lambda st: True):
    deadline = time.monotonic() + timeout_s
    st = None
    while time.monotonic() < deadline:
        st = get_json(session, f"vsd/{name}/status", timeout_s=0.5)
        if st is not None and pred(st):
            return st
        time.sleep(0.05)
    return st


def test_stop_survives_a_flood_sent_while_the_control_thread_is_stuck():
    port = free_port()
    d = _daemon({}, port)
    d.start()
    s = None
    try:
        s = _peer(connect=[f"tcp/127.0.0.1:{port}"])
        assert _wait_status(s, pred=lambda st: st["mode"] in ("servoing", "converged")) is not None
        d.stall_s = 3.0  # the control thread sleeps through the flood: nothing is drained
        time.sleep(0.1)
        stop = get_json(s, "vsd/sim/setpoint/stop", "")
        assert stop is not None and stop["applied"], stop
        applied, busy = [], 0
        for i in range(1000):
            r = get_json(s, "vsd/sim/setpoint/gain", str(0.5 + 1e-3 * i))
            assert r is not None
            if r["applied"]:
                applied.append(r["value"])
            else:
                assert r["reason"] == "busy", r
                busy += 1
        st = _wait_status(s, pred=lambda st: st["mode"] == "stopped", timeout_s=10.0)
        assert st["mode"] == "stopped", st
        assert d.controller.stopped and not d.controller.enabled
        deadline = time.monotonic() + 2.0  # the ring drains a few records per cycle
        while d.controller.gain != applied[-1] and time.monotonic() < deadline:
            time.sleep(0.01)
        assert d.controller.gain == applied[-1]  # every applied setpoint reached the controller
        assert busy > 0  # the ring filled up: later setpoints were refused, not accepted and dropped
    finally:
        if s is not None:
            s.close()
        d.shutdown()


def test_wildcard_queries_are_answered_on_concrete_keys_and_never_taken_as_setpoints(tmp_path):
    port = free_port()
    dp = DaemonProcess(str(tmp_path), [f"zenoh.listen=['tcp/127.0.0.1:{port}']"],
                       duration_s=60).start()
    s = None
    try:
        s = dp.connect(f"tcp/127.0.0.1:{port}")
        dp.wait_ready(s)
        before = get_json(s, "vsd/sim/status")
        for key in ("vsd/sim/**", "vsd/*/status", "vsd/**"):
            replies = list(s.get(key, timeout=2.0))
            ok = [r.ok for r in replies if r.ok is not None]
            keys = sorted(str(o.key_expr) for o in ok)
            assert keys == ["vsd/sim/status"], (key, keys)
            assert json.loads(ok[0].payload.to_bytes())["name"] == "sim"
        # A wildcard over setpoint/** carrying a payload is refused, never applied.
        replies = list(s.get("vsd/sim/setpoint/**", payload="0.3", timeout=2.0))
        assert all(r.ok is None for r in replies), [str(r.ok.key_expr) for r in replies if r.ok is not None]
        errs = [json.loads(r.err.payload.to_bytes()) for r in replies if r.err is not None]
        assert errs and "concrete key" in errs[0]["reason"]
        replies = list(s.get("vsd/sim/setpoint/*", payload="0.3", timeout=2.0))
        assert all(r.ok is None for r in replies)
        after = get_json(s, "vsd/sim/status")
        assert after["gain"] == before["gain"]
        # A concrete setpoint still works, answered on its own key.
        rep = [r.ok for r in s.get("vsd/sim/setpoint/gain", payload="0.9", timeout=2.0) if r.ok is not None]
        assert [str(r.key_expr) for r in rep] == ["vsd/sim/setpoint/gain"]
        assert json.loads(rep[0].payload.to_bytes())["applied"]
    finally:
        if s is not None:
            s.close()
        assert dp.stop() == 0, dp.stderr()[-2000:]


def test_killed_bus_process_rests_the_robot_reports_and_restarts(caplog):
    port = free_port()
    listen = f"tcp/127.0.0.1:{port}"
    watcher = _peer(listen=[listen])  # the daemon connects to us: the restarted bus reconnects at once
    events = []
    sub = watcher.declare_subscriber("vsd/sim/events", lambda smp: events.append(json.loads(smp.payload.to_bytes())))
    over = {**LIGHT, "zenoh": {"listen": [], "connect": [listen]}}
    d = Daemon(load_config(None, over))
    d.start()
    try:
        st = _wait_status(watcher, pred=lambda st: st["mode"] in ("servoing", "converged"))
        assert st is not None
        tight = [0.5 * v for v in st["hard_limits"]["velocity"]]
        assert get_json(watcher, "vsd/sim/setpoint/limits", json.dumps({"velocity": tight}))["applied"]
        old_pid = d._bus_proc.pid
        with caplog.at_level(logging.WARNING, logger="vsd"):
            os.kill(old_pid, signal.SIGKILL)
            d.wait(duration_s=4.0)
        assert d._bus_proc is not None and d._bus_proc.is_alive() and d._bus_proc.pid != old_pid
        assert d.bus_restarts == 1 and d.terminal is None
        # robot brought to rest: disabled, zero command, not moving
        assert not d.controller.enabled and d.controller.status.mode == "disabled"
        assert d.controller.limiter.at_rest
        st = _wait_status(watcher, pred=lambda st: st.get("bus", {}).get("restarts") == 1, timeout_s=10.0)
        assert st["mode"] == "disabled" and "died" in st["bus"]["last_failure"], st
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not any(e.get("source") == "bus" for e in events):
            time.sleep(0.05)
        bus_events = [e for e in events if e.get("source") == "bus"]
        assert [e["event"] for e in bus_events][:2] == ["fault", "bus_restarted"], events
        lines = [r.getMessage() for r in caplog.records if "bus process died" in r.getMessage()]
        assert len(lines) == 1, lines
        # and it takes setpoints again, keeping the limits set before the restart
        jerk = [0.5 * v for v in st["hard_limits"]["jerk"]]
        r = get_json(watcher, "vsd/sim/setpoint/limits", json.dumps({"jerk": jerk}))
        assert r is not None and r["applied"] and r["value"]["velocity"] == pytest.approx(tight), r
        r = get_json(watcher, "vsd/sim/setpoint/enable", "")
        assert r is not None and r["applied"]
    finally:
        d.shutdown()
        sub.undeclare()
        watcher.close()


def test_bus_death_without_restart_ends_the_run_exit_1(tmp_path):
    port = free_port()
    dp = DaemonProcess(tmp_path, [f"zenoh.listen=['tcp/127.0.0.1:{port}']", "telemetry.bus_restart=false"],
                       duration_s=60).start()
    s = None
    try:
        s = dp.connect(f"tcp/127.0.0.1:{port}")
        st = dp.wait_ready(s)
        bus_pid = st["bus"]["pid"]
        os.kill(bus_pid, signal.SIGKILL)
        dp.proc.wait(20)
    finally:
        if s is not None:
            s.close()
        rc = dp.stop()
    assert rc == 1, dp.stderr()[-2000:]
    err = dp.stderr()
    assert "bus process died" in err and "ended on a fault" in err
    assert "ended by a fault" in dp.stdout()


def _children(pid: int) -> list[int]:
    out = []
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{tid}/children") as f:
                out += [int(x) for x in f.read().split()]
        except OSError:
            pass
    return out


def _running(pid: int) -> bool:
    """True while ``pid`` exists and is not a zombie (a zombie waits for its reaper: it runs no
    more code)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(") ", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_sigkilled_daemon_takes_the_bus_process_with_it(tmp_path):
    port = free_port()
    dp = DaemonProcess(tmp_path, [f"zenoh.listen=['tcp/127.0.0.1:{port}']"], duration_s=60).start()
    s = None
    try:
        s = dp.connect(f"tcp/127.0.0.1:{port}")
        st = dp.wait_ready(s)
        bus_pid = st["bus"]["pid"]
        assert bus_pid in _children(dp.proc.pid) and _running(bus_pid)
        os.kill(dp.proc.pid, signal.SIGKILL)
        dp.proc.wait(5)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 3.0 and _running(bus_pid):
            time.sleep(0.02)
        gone_after_s = time.monotonic() - t0
        assert gone_after_s < 1.0, f"bus process {bus_pid} still running {gone_after_s:.2f} s after the daemon"
    finally:
        if s is not None:
            s.close()
        dp.stop()


def _my_children() -> set[int]:
    import glob

    me = str(os.getpid())
    out = set()
    for stat in glob.glob("/proc/[0-9]*/stat"):
        try:
            with open(stat) as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if fields[1] == me and fields[0] != "Z":
            out.add(int(stat.split("/")[2]))
    return out


def test_a_failed_start_leaves_no_process_behind_without_shutdown():
    """A start that fails after the vision and bus processes were spawned (here: zenoh cannot
    listen on a port that is taken) releases them itself: a caller that never calls shutdown()
    (as a test expecting the error) must not leave a vision process running."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        before = _my_children()
        d = _daemon({}, port)
        with pytest.raises(Exception):
            d.start()
        t_end = time.monotonic() + 10.0
        while _my_children() - before and time.monotonic() < t_end:
            time.sleep(0.05)
        # the resource tracker of multiprocessing may stay (it is one per interpreter)
        left = {p for p in _my_children() - before
                if "resource_tracker" not in open(f"/proc/{p}/cmdline").read().replace("\0", " ")}
        assert not left, [open(f"/proc/{p}/cmdline").read().replace("\0", " ") for p in left]
