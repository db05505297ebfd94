"""Client command behaviour that the real daemon rarely shows: the daemon going away under
``vsd watch``, error replies, usage errors, and formatting of partial messages.  A small zenoh
peer stands in for the daemon here (the daemon itself is exercised in test_daemon_setpoints)."""

from __future__ import annotations

import json
import threading
import time

import pytest
import zenoh

from tests.ops.daemon_proc import free_port
from vsd.cli.client import format_state, format_status
from vsd.cli.main import main as vsd_main


@pytest.fixture
def stand_in():
    """A peer listening on a free loopback port with the daemon's alive token, a state
    publisher at 50 Hz and a setpoint queryable that answers with a zenoh error reply."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps([ep]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    s = zenoh.open(conf)
    token = s.liveliness().declare_token("vsd/sim/alive")
    pub = s.declare_publisher("vsd/sim/state")
    q = s.declare_queryable("vsd/sim/setpoint/**", lambda query: query.reply_err("field is read-only"))
    stop = threading.Event()

    def publish():
        i = 0
        while not stop.wait(0.02):
            pub.put(json.dumps({"mode": "servoing", "t_s": i * 0.02, "feature_error_px": 3.5}))
            i += 1

    t = threading.Thread(target=publish, daemon=True)
    t.start()
    box = {"endpoint": ep, "token": token, "publisher": pub}
    try:
        yield box
    finally:
        stop.set()
        t.join(2)
        for d in (q, pub):
            d.undeclare()
        if box["token"] is not None:
            box["token"].undeclare()
        s.close()


@pytest.mark.timeout(30)
def test_watch_exits_1_when_the_daemon_goes_away(stand_in, capsys):
    result = {}
    watcher = threading.Thread(target=lambda: result.setdefault(
        "rc", vsd_main(["watch", "--connect", stand_in["endpoint"], "--duration", "10", "--rate", "20"])))
    watcher.start()
    deadline = time.monotonic() + 10  # until the watcher has subscribed to the state
    while not stand_in["publisher"].matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.02)
    time.sleep(0.5)
    t0 = time.monotonic()
    stand_in["token"].undeclare()
    stand_in["token"] = None
    watcher.join(8)
    assert not watcher.is_alive()
    assert result["rc"] == 1 and time.monotonic() - t0 < 3.0
    captured = capsys.readouterr()
    assert "[servoing]" in captured.out and "err    3.50 px" in captured.out
    assert "went away" in captured.err


@pytest.mark.timeout(30)
def test_error_reply_is_a_rejection(stand_in, capsys):
    assert vsd_main(["set", "gain", "1", "--connect", stand_in["endpoint"]]) == 3
    assert "field is read-only" in capsys.readouterr().err


@pytest.mark.timeout(30)
@pytest.mark.parametrize("argv", [["set", "gain/x", "1"], ["set", "*", "1"], ["status", "--name", "a b"],
                                  ["status", "--timeout", "0"], ["status", "--zenoh-config", "/nonexistent.json5"],
                                  ["set", "gain"], ["set", "law"], ["set", "limits"]])
def test_usage_errors_exit_2(argv, capsys):
    assert vsd_main([*argv, "--connect", f"tcp/127.0.0.1:{free_port()}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("vsd: ")


def test_formatting_tolerates_partial_and_odd_messages():
    assert format_state({}) == "[?]  err    -   px"
    line = format_state({"mode": "converged", "t_s": 1.5, "law": "pbvs", "feature_error_px": None,
                         "command": [0.1, -0.2, 0, 0, 0, "x"], "timing": {"lateness_us": 12.0, "missed": 2}})
    assert "[converged]" in line and "law pbvs" in line and "late   12.0 us" in line and "cmd" not in line
    text = format_status({"name": "sim", "mode": "disabled", "gain": None, "limits": {"velocity": [0.1, 0.2]},
                          "extra": {"a": 1}})
    assert "mode:" in text and "limits velocity:" in text and "extra a:" in text


def test_a_field_that_needs_a_value_is_a_usage_error_before_any_connection(capsys):
    t0 = time.monotonic()
    assert vsd_main(["set", "gain", "--connect", f"tcp/127.0.0.1:{free_port()}", "--timeout", "10"]) == 2
    assert time.monotonic() - t0 < 5.0  # no 10 s connection attempt
    err = capsys.readouterr().err
    assert "vsd set gain needs a VALUE" in err and "0.8" in err


def test_an_invalid_zenoh_config_is_one_line_without_the_rust_source_path(tmp_path, capsys):
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    assert vsd_main(["status", "--zenoh-config", str(bad), "--connect", f"tcp/127.0.0.1:{free_port()}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--zenoh-config" in err[0] and ".rs:" not in err[0] and " at /" not in err[0]


@pytest.mark.timeout(30)
@pytest.mark.parametrize("json_mode", [False, True])
def test_watch_count_counts_what_it_shows(stand_in, capsys, json_mode):
    argv = ["watch", "--connect", stand_in["endpoint"], "--count", "3", "--rate", "20", "--duration", "15"]
    assert vsd_main(argv + (["--json"] if json_mode else [])) == 0
    lines = [x for x in capsys.readouterr().out.splitlines() if x.strip()]
    if json_mode:
        assert len(lines) == 3 and all(json.loads(x)["mode"] == "servoing" for x in lines)
    else:
        assert len(lines) == 3 and all(x.startswith("[servoing]") for x in lines)


def test_status_summary_is_readable_not_raw_json():
    text = format_status({"name": "sim", "timing": {"cycles": 10, "missed": 0, "lateness_us": {"p50": 1.0, "p99": 2.5}},
                          "summary": {"converged": True, "law": "ibvs", "frames": 98},
                          "versions": {"vsd": "0.1.0", "zenoh": "1.10.2"}})
    assert "{" not in text
    rows = dict(line.split(":", 1) for line in text.splitlines())
    assert rows["timing lateness us p99"].strip() == "2.5" and rows["summary converged"].strip() == "yes"
    assert rows["versions zenoh"].strip() == "1.10.2"


def test_status_versions_come_from_the_installed_distributions():
    from importlib import metadata

    from vsd.runtime.bus_process import _versions

    v = _versions()
    assert v["zenoh"] == metadata.version("eclipse-zenoh") and v["zenoh"] != "?"
