"""The daemon on simulated hardware, in real time: convergence, a smooth stop when the target is
hidden, recovery, and telemetry seen by an independent zenoh session."""

import json
import time

import numpy as np
import pytest
import zenoh

from vsd.config import load_config
from vsd.runtime.daemon import Daemon

from tests.net import free_tcp_port

PORT = free_tcp_port()  # per session: a second copy of the suite may run at the same time
HIDE = (1.5, 3.0)  # seconds after the control loop started: while the arm is moving fast


@pytest.fixture(scope="module")
def run():
    """One daemon run of ~11 s shared by the assertions below (vision start-up is ~2 s)."""
    cfg = load_config(None, {
        "zenoh": {"listen": [f"tcp/127.0.0.1:{PORT}"]},
        "camera": {"options": {"hide_target": [list(HIDE)]}},
    })
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{PORT}"]))
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    states, events = [], []
    d = Daemon(cfg, record_commands=20000)
    d.start()
    s = zenoh.open(conf)
    try:
        sub = s.declare_subscriber("vsd/sim/state", lambda smp: states.append(json.loads(smp.payload.to_string())))
        sub_ev = s.declare_subscriber("vsd/sim/events", lambda smp: events.append(json.loads(smp.payload.to_string())))
        time.sleep(1.0)
        replies = []
        for _ in range(5):
            replies = [r.ok.payload.to_string() for r in s.get("vsd/sim/status", timeout=2.0) if r.ok is not None]
            if replies:
                break
            time.sleep(0.2)
        d.wait(duration_s=9.0)
        d.shutdown()
        sub.undeclare()
        sub_ev.undeclare()
    finally:
        s.close()
        d.shutdown()
    n = min(d.commands_logged, d.command_log.shape[0])
    log = d.command_log[:n].copy()
    log[:, 0] -= d.control_start_s  # times relative to the control loop's start, like HIDE
    for m in states:
        m["t_s"] -= d.control_start_s
    return {"daemon": d, "cfg": cfg, "states": states, "events": events, "status": replies, "log": log}


@pytest.mark.timeout(60)
def test_converges(run):
    s = run["daemon"].summary()
    assert s["converged"], s
    assert s["time_to_converge_s"] < 9.0  # includes the 1.5 s with the target hidden
    assert s["final_feature_error_px"] < 1.0
    assert s["cycles"] > 3000


@pytest.mark.timeout(60)
def test_commands_stay_within_limits_everywhere(run):
    cfg, log = run["cfg"], run["log"]
    v = log[:, 1:]
    dt = 1.0 / cfg.robot.rate_hz
    assert np.all(np.abs(v) <= cfg.robot.limits.velocity * (1 + 1e-9))
    # Consecutive logged cycles (missed ticks would make a gap; skip those pairs).
    gaps = np.diff(log[:, 0])
    ok = gaps < 1.5 * dt
    acc = np.diff(v, axis=0)[ok] / dt
    assert np.all(np.abs(acc) <= cfg.robot.limits.acceleration * (1 + 1e-3))


@pytest.mark.timeout(60)
def test_hidden_target_brings_the_robot_smoothly_to_rest_and_servoing_resumes(run):
    d, log, states = run["daemon"], run["log"], run["states"]
    t = log[:, 0]
    v = log[:, 1:]
    timeout = run["cfg"].control.target_lost_timeout_s
    # The arm was moving when the target vanished ...
    before = (t > HIDE[0] - 0.3) & (t < HIDE[0])
    assert np.max(np.abs(v[before])) > 0.01
    # ... and well before it reappears the command is exactly zero (at rest, via ruckig).
    during = (t > HIDE[0] + timeout + 0.8) & (t < HIDE[1])
    assert during.any()
    assert np.all(np.abs(v[during]) < 1e-9)
    # The arm itself is at rest: its pose does not change over the rest of the window.
    poses = np.array([m["b_T_e"] for m in states if HIDE[0] + timeout + 0.8 < m["t_s"] < HIDE[1]])
    assert len(poses) > 5
    assert np.max(np.abs(poses - poses[0])) < 1e-6
    modes = [m["mode"] for m in states]
    assert "target_lost" in modes
    # Lost within a frame or two of the target vanishing (a start-up blip before the first
    # fresh measurement may also read target_lost: it is not this one).
    lost_times = [m["t_s"] for m in states if m["mode"] == "target_lost" and m["t_s"] >= HIDE[0]]
    assert lost_times and min(lost_times) < HIDE[0] + timeout + 0.2
    # Recovery: servoing again after the target reappears, and converged at the end.
    after = [m["mode"] for m in states if m["t_s"] > HIDE[1] + 0.5 and m["mode"] != "stopped"]  # stopped: shutdown
    assert after and set(after) <= {"servoing", "converged"}
    assert d.controller.converged


@pytest.mark.timeout(60)
def test_independent_zenoh_session_sees_state_and_status(run):
    states, status = run["states"], run["status"]
    assert len(states) > 200  # 50 Hz for several seconds
    st = states[-1]
    for key in ("t_s", "mode", "law", "feature_error_px", "command", "timing"):
        assert key in st
    assert status, "no status reply"
    body = json.loads(status[0])
    assert body["name"] == "sim" and body["law"] == "ibvs" and "timing" in body and "versions" in body
    kinds = [e["event"] for e in run["events"]]
    assert "mode" in kinds
