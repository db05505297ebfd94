"""Every setpoint on the real daemon (``vsd run`` on the simulated arm and camera), through a raw
zenoh session and through the vsd client commands; rejected puts produce events; a fuzz of
thousands of malformed payloads leaves the daemon up and its state unchanged."""

from __future__ import annotations

import json
import random
import threading
import time

import numpy as np
import pytest

from tests.ops.daemon_proc import DaemonProcess, free_port, get_json
from vsd.cli.main import main as vsd_main

pytestmark = pytest.mark.timeout(120)

STATE_KEYS = ("law", "gain", "adaptive_gain", "goal_px", "limits", "target_lost_timeout_s")


@pytest.fixture(scope="module")
def daemon(tmp_path_factory):
    work = tmp_path_factory.mktemp("daemon")
    ep = f"tcp/127.0.0.1:{free_port()}"
    d = DaemonProcess(work, [f"zenoh.listen=['{ep}']"], duration_s=110).start()
    session = None
    try:
        session = d.connect(ep)
        d.wait_ready(session)
        d.endpoint, d.session = ep, session
        yield d
    finally:
        if session is not None:
            session.close()
        rc = d.stop()
        assert rc == 0, d.stderr()[-3000:]


def status(d) -> dict:
    st = get_json(d.session, "vsd/sim/status")
    assert st is not None, "daemon stopped answering"
    return st


def setpoint(d, field: str, payload) -> dict:
    if not isinstance(payload, (bytes, str)):
        payload = json.dumps(payload)
    reply = get_json(d.session, f"vsd/sim/setpoint/{field}", payload)
    assert reply is not None, f"no reply to {field}"
    return reply


def wait_for(d, predicate, timeout_s: float = 10.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        st = status(d)
        if predicate(st) or time.monotonic() > deadline:
            return st
        time.sleep(0.05)


def cli(d, *argv: str) -> int:
    return vsd_main([*argv, "--connect", d.endpoint, "--timeout", "2"])


def rest(d) -> dict:
    """Disable and wait until the daemon reports disabled (the robot at rest)."""
    assert setpoint(d, "disable", "")["applied"]
    st = wait_for(d, lambda s: s["mode"] == "disabled")
    assert st["mode"] == "disabled"
    return st


def test_every_setpoint_over_raw_zenoh(daemon):
    d = daemon
    st = wait_for(d, lambda s: s["mode"] == "converged", 40.0)
    assert st["mode"] == "converged"
    goal0 = np.array(st["goal_px"])

    # gain: fixed, then adaptive, then fixed again
    r = setpoint(d, "gain", 0.9)
    assert r == {"applied": True, "reason": "fixed gain set to 0.9", "field": "gain", "value": 0.9}
    assert wait_for(d, lambda s: s["gain"] == 0.9)["gain"] == 0.9
    assert setpoint(d, "gain", {"lambda_0": 4.0, "lambda_inf": 0.5, "slope_0": 30.0})["applied"]
    st = wait_for(d, lambda s: s["adaptive_gain"] is not None)
    assert st["adaptive_gain"] == {"lambda_0": 4.0, "lambda_inf": 0.5, "slope_0": 30.0}
    assert setpoint(d, "gain", "1.5")["applied"]
    assert wait_for(d, lambda s: s["adaptive_gain"] is None)["gain"] == 1.5

    # target_lost_timeout_s
    assert setpoint(d, "target_lost_timeout_s", "0.4")["applied"]
    assert wait_for(d, lambda s: s["target_lost_timeout_s"] == 0.4)["target_lost_timeout_s"] == 0.4

    # limits: tighten one, keep the others, never loosen, reset
    hard = st["hard_limits"]
    tight = [0.5 * v for v in hard["velocity"]]
    assert setpoint(d, "limits", {"velocity": tight})["applied"]
    st = wait_for(d, lambda s: s["limits"]["velocity"] == pytest.approx(tight))
    assert st["limits"]["velocity"] == pytest.approx(tight)
    assert st["limits"]["jerk"] == pytest.approx(hard["jerk"])
    loose = list(hard["acceleration"])
    loose[0] *= 1.5
    r = setpoint(d, "limits", {"acceleration": loose})
    assert not r["applied"] and "hard limit" in r["reason"]
    assert status(d)["limits"]["acceleration"] == pytest.approx(hard["acceleration"])

    # law: refused while engaged, accepted at rest
    r = setpoint(d, "law", "pbvs")
    assert not r["applied"] and "not allowed in mode" in r["reason"]
    rest(d)
    assert setpoint(d, "law", "pbvs")["applied"]
    assert wait_for(d, lambda s: s["law"] == "pbvs")["law"] == "pbvs"
    assert setpoint(d, "law", "ibvs")["applied"]
    assert wait_for(d, lambda s: s["law"] == "ibvs")["law"] == "ibvs"

    # desired_features (explicit goal) then teach (back to the current view)
    goal1 = goal0 + [25.0, -15.0]
    assert setpoint(d, "desired_features", goal1.tolist())["applied"]
    st = wait_for(d, lambda s: np.allclose(s["goal_px"], goal1))
    assert np.allclose(st["goal_px"], goal1)
    assert st["feature_error_px"] > 20  # the robot is still where it converged to goal0
    assert setpoint(d, "teach", "")["applied"]
    st = wait_for(d, lambda s: not np.allclose(s["goal_px"], goal1))
    assert np.abs(np.array(st["goal_px"]) - goal0).max() < 3.0  # the current view ~ goal0

    # enable -> servo to a new explicit goal under the tightened limits; stop halts
    assert setpoint(d, "desired_features", goal1.tolist())["applied"]
    assert setpoint(d, "enable", "true")["applied"]
    st = wait_for(d, lambda s: s["mode"] in ("servoing", "converged"))
    assert st["mode"] in ("servoing", "converged")
    st = wait_for(d, lambda s: s["feature_error_px"] is not None and s["feature_error_px"] < 10, 30.0)
    assert st["feature_error_px"] < 10
    assert setpoint(d, "stop", "")["applied"]
    assert wait_for(d, lambda s: s["mode"] == "stopped")["mode"] == "stopped"
    assert setpoint(d, "limits", "reset")["applied"]
    assert wait_for(d, lambda s: s["limits"] == hard)["limits"] == hard
    assert setpoint(d, "enable", "")["applied"]
    assert wait_for(d, lambda s: s["mode"] in ("servoing", "converged"))["mode"] in ("servoing", "converged")


def test_every_client_command(daemon, capsys):
    d = daemon
    assert cli(d, "status") == 0
    assert "mode:" in capsys.readouterr().out
    assert cli(d, "status", "--json") == 0
    assert json.loads(capsys.readouterr().out)["name"] == "sim"

    assert cli(d, "set", "gain", "0.8") == 0
    assert "gain: applied" in capsys.readouterr().out
    assert cli(d, "set", "gain", "-3") == 3
    assert "gain must be > 0" in capsys.readouterr().err
    assert cli(d, "set", "target_lost_timeout_s", "0.3", "--json") == 0
    assert json.loads(capsys.readouterr().out)["value"] == 0.3
    hard = status(d)["hard_limits"]
    assert cli(d, "set", "limits", json.dumps({"jerk": [0.5 * j for j in hard["jerk"]]})) == 0
    assert cli(d, "disable") == 0
    assert wait_for(d, lambda s: s["mode"] == "disabled")["mode"] == "disabled"
    assert cli(d, "set", "law", "ibvs-mean") == 0
    goal = np.array(status(d)["goal_px"]) + [10.0, 10.0]
    assert cli(d, "set", "desired_features", json.dumps(goal.tolist())) == 0
    assert cli(d, "set", "teach") == 0
    assert cli(d, "set", "nonsense", "1") == 3
    assert "unknown field" in capsys.readouterr().err
    st = wait_for(d, lambda s: s["law"] == "ibvs-mean" and not np.allclose(s["goal_px"], goal))
    assert st["gain"] == 0.8 and st["target_lost_timeout_s"] == 0.3 and st["law"] == "ibvs-mean"
    assert st["limits"]["jerk"] == pytest.approx([0.5 * j for j in hard["jerk"]])
    assert cli(d, "set", "limits", "reset") == 0
    assert cli(d, "set", "law", "ibvs") == 0
    assert cli(d, "set", "gain", "1.5") == 0
    assert cli(d, "enable") == 0
    assert wait_for(d, lambda s: s["mode"] in ("servoing", "converged"))["mode"] in ("servoing", "converged")
    capsys.readouterr()
    assert cli(d, "watch", "--json", "--count", "5") == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert len([x for x in lines if "cycle" in x]) >= 5
    assert cli(d, "watch", "--duration", "0.5") == 0
    assert "err" in capsys.readouterr().out
    assert cli(d, "stop") == 0
    assert wait_for(d, lambda s: s["mode"] == "stopped")["mode"] == "stopped"
    assert cli(d, "enable") == 0


def test_rejected_put_produces_an_event(daemon):
    d = daemon
    events = []
    sub = d.session.declare_subscriber("vsd/sim/events", lambda s: events.append(json.loads(s.payload.to_bytes())))
    try:
        time.sleep(0.2)
        d.session.put("vsd/sim/setpoint/gain", "NaN")
        d.session.put("vsd/sim/setpoint/warp_drive", "9")
        deadline = time.monotonic() + 3
        while time.monotonic() < deadline and len([e for e in events if e.get("event") == "setpoint_rejected"]) < 2:
            time.sleep(0.05)
    finally:
        sub.undeclare()
    rejected = [e for e in events if e.get("event") == "setpoint_rejected"]
    assert [(e["field"], e["via"]) for e in rejected] == [("gain", "put"), ("warp_drive", "put")]
    assert "finite" in rejected[0]["reason"] and "unknown field" in rejected[1]["reason"]


def test_client_reports_no_daemon():
    port = free_port()
    for cmd in (["status"], ["set", "gain", "1"], ["watch", "--count", "1"], ["enable"]):
        assert vsd_main([*cmd, "--connect", f"tcp/127.0.0.1:{port}", "--timeout", "0.5"]) == 1


# -- fuzz ---------------------------------------------------------------------------------

FIELDS = ["enable", "disable", "stop", "law", "gain", "desired_features", "teach", "limits",
          "target_lost_timeout_s"]


def malformed_payloads(rng: random.Random, n: int) -> list[tuple[str, bytes]]:
    """``n`` (field, payload) pairs, each invalid by construction."""
    huge = ["1e309", "-1e309", "1e300", "-1e300", str(10 ** 40), "NaN", "Infinity", "-Infinity", "nan", "inf"]
    wrong_types = ["null", "false", '"text"', "[]", "{}", '{"a": 1}', "[[]]", '"0.5"', '["ibvs"]', "0x1F"]

    def broken_json() -> str:
        good = rng.choice(['{"lambda_0": 4, "lambda_inf": 0.4, "slope_0": 30}', "[[1, 2], [3, 4], [5, 6], [7, 8]]",
                           '{"velocity": [0.1, 0.1, 0.1, 0.1, 0.1, 0.1]}', '"ibvs"'])
        cut = rng.randrange(1, len(good) - 1)
        return good[:cut] + rng.choice(["", "}", "]]", ",", ":", "\"", "{{"])

    def garbage() -> bytes:
        return b"\xff" + bytes(rng.randrange(256) for _ in range(rng.randrange(0, 64)))

    out: list[tuple[str, bytes]] = []
    while len(out) < n:
        kind = rng.randrange(9)
        field = rng.choice(FIELDS)
        if kind == 0:  # binary garbage (never valid UTF-8)
            out.append((field, garbage()))
        elif kind == 1:  # broken JSON
            out.append((field, broken_json().encode()))
        elif kind == 2:  # NaN, Inf, huge numbers, in scalars and inside vectors
            x = rng.choice(huge)
            out.append((field, rng.choice([x, f"[{x}, 1]", f'{{"velocity": [{x}, 0.1, 0.1, 0.1, 0.1, 0.1]}}',
                                           f"[[{x}, 1], [2, 3], [4, 5], [6, 7]]",
                                           f'{{"lambda_0": {x}, "lambda_inf": 0.1, "slope_0": 1}}']).encode()))
        elif kind == 3:  # wrong types
            payload = rng.choice(wrong_types)
            if field in ("enable", "disable", "stop", "teach"):
                payload = rng.choice(["false", "1", "0", "{}", '"yes"', "[true]"])
            out.append((field, payload.encode()))
        elif kind == 4:  # unknown fields (also nested), with otherwise plausible payloads
            name = rng.choice(["gains", "Gain", "law2", "enable/now", "x" * rng.randrange(1, 80), "setpoint",
                               "limits/velocity", "_", "teach/all"])
            out.append((name, rng.choice([b"", b"true", b"0.5", b"ibvs"])))
        elif kind == 5:  # out of range per field
            table = {"gain": ["0", "-0.5", "100.5", "1e6"], "target_lost_timeout_s": ["0", "60.5", "-1"],
                     "law": ["no_such_law", "IBVS", "pbvs2"],
                     "limits": ['{"velocity": [10, 10, 10, 10, 10, 10]}', '{"jerk": [0, 1, 1, 1, 1, 1]}',
                                '{"velocity": [0.1, 0.1]}', '{"velocty": [0.1, 0.1, 0.1, 0.1, 0.1, 0.1]}'],
                     "desired_features": ["[[-5, 10], [100, 10], [100, 100], [10, 100]]",
                                          "[[10, 10], [10, 10], [100, 100], [10, 100]]",
                                          "[[10, 10], [20, 20], [30, 30], [40, 40]]",
                                          "[[10, 10], [100, 10], [100, 100]]",
                                          "[[10, 10], [100, 10], [100, 100], [10, 9999]]"]}
            f = rng.choice(sorted(table))
            out.append((f, rng.choice(table[f]).encode()))
        elif kind == 6:  # oversized
            out.append((field, b"[" + b"1," * rng.randrange(5000, 20000) + b"1]"))
        elif kind == 7:  # deep nesting
            depth = rng.randrange(100, 3000)
            out.append((field, b"[" * depth + b"]" * depth))
        else:  # control characters inside otherwise valid payloads
            out.append((rng.choice(["law", "gain", "target_lost_timeout_s"]),
                        rng.choice([b"ibvs\x00", b"0.5\x07", b"\x1b[2J0.5", b"0.\x005"])))
    return out


@pytest.mark.slow
def test_fuzz_malformed_setpoints_are_all_rejected_and_change_nothing(daemon):
    d = daemon
    before = rest(d)
    time.sleep(0.3)
    before = status(d)
    rng = random.Random(20261215)
    cases = malformed_payloads(rng, 3000)
    events = []
    lock = threading.Lock()

    def on_event(sample):
        e = json.loads(sample.payload.to_bytes())
        if e.get("event") == "setpoint_rejected" and e.get("via") == "put":
            with lock:
                events.append(e)

    sub = d.session.declare_subscriber("vsd/sim/events", on_event)
    try:
        time.sleep(0.2)
        applied = []
        for i, (field, payload) in enumerate(cases):
            if i % 3 == 2:  # a third as puts (answered by an event), the rest as queries
                d.session.put(f"vsd/sim/setpoint/{field}", payload)
                continue
            reply = get_json(d.session, f"vsd/sim/setpoint/{field}", payload, timeout_s=2.0)
            assert reply is not None, (field, payload[:60])
            if reply["applied"]:
                applied.append((field, payload[:60], reply))
        n_puts = len(cases) // 3
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and len(events) < n_puts:
            time.sleep(0.05)
    finally:
        sub.undeclare()
    assert applied == []
    assert len(events) == n_puts
    assert d.alive()
    after = status(d)
    assert after["mode"] == "disabled"
    for key in STATE_KEYS:
        assert after[key] == before[key], key
    # and it still accepts a valid setpoint
    assert setpoint(d, "gain", "1.5")["applied"] and setpoint(d, "enable", "")["applied"]
