"""The plant's small parts without daemons: name patterns, usage errors, the router command, and
RouterLink on real zenoh sessions (a router closed and opened again)."""

from __future__ import annotations

import json
import time

import pytest
import zenoh

from tests.ops.daemon_proc import free_port
from tests.plant.plant import wait_for
from vsd.cli.main import main as vsd_main
from vsd.plant.link import RouterLink
from vsd.plant.listing import format_rows, name_pattern, rows
from vsd.plant.router import open_router


@pytest.mark.parametrize("text, key", [("sim", "sim"), ("*", "*"), ("cell-a-*", "cell-a-$*"), ("*-r1", "$*-r1"),
                                       ("a/b", None), ("**", None), ("a$b", None), ("", None), ("a b", None)])
def test_name_patterns(text, key):
    assert name_pattern(text) == key


@pytest.mark.parametrize("argv", [["set", "gain", "1", "--name", "*"], ["stop", "--name", "cell-*"],
                                  ["status", "--name", "a/b"], ["watch", "--name", "**"], ["list", "--name", "x?"],
                                  ["router", "--listen", "tcp/127.0.0.1"], ["router", "--duration", "-1"]])
def test_usage_errors_exit_2_with_one_line(argv, capsys):
    assert vsd_main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("vsd: ")


def test_router_on_a_taken_port_exits_1(capsys):
    ep = f"tcp/127.0.0.1:{free_port()}"
    first = open_router([ep])
    try:
        assert vsd_main(["router", "--listen", ep, "--duration", "0.1"]) == 1
        assert "cannot listen on" in capsys.readouterr().err
    finally:
        first.close()


def test_router_runs_for_its_duration(capsys):
    ep = f"tcp/127.0.0.1:{free_port()}"
    t0 = time.monotonic()
    assert vsd_main(["router", "--listen", ep, "--duration", "0.3"]) == 0
    assert time.monotonic() - t0 >= 0.3 and f"listening on {ep}" in capsys.readouterr().out


def test_list_rows_show_missing_values_as_dashes():
    table = rows(["a", "b"], {"a": {"mode": "servoing", "law": "ibvs", "feature_error_px": None, "host": "pc1",
                                    "zenoh": {"router_connected": True}}})
    assert table[0]["router_connected"] is True and table[1]["status"] == "no status reply"
    text = format_rows(table)
    assert "servoing" in text and "pc1" in text and "(no status reply)" in text


def _client(ep: str):
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("connect/endpoints", json.dumps([ep]))
    c.insert_json5("listen/endpoints", "[]")
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/retry", json.dumps({"period_init_ms": 100, "period_max_ms": 200}))
    return zenoh.open(c)


@pytest.mark.timeout(60)
def test_router_link_reports_loss_and_return():
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = open_router([ep])
    s = _client(ep)
    try:
        link = RouterLink(s, "peer", [ep])
        assert link.connected and link.status()["router_connected"] is True
        router.close()
        router = None
        lost = wait_for(link.poll, 10, "router_lost", 0.05)
        assert lost["event"] == "router_lost" and link.status()["router_connected"] is False
        time.sleep(0.3)
        assert link.status()["router_lost_for_s"] >= 0.3
        router = open_router([ep])
        back = wait_for(link.poll, 10, "router_connected", 0.05)
        assert back["event"] == "router_connected" and back["outage_s"] >= 0.3 and back["losses"] == 1
        st = link.status()
        assert st["router_connected"] is True and st["router_losses"] == 1 and "router_lost_for_s" not in st
    finally:
        s.close()
        if router is not None:
            router.close()


def test_router_link_without_connect_reports_but_raises_no_event():
    ep = f"tcp/127.0.0.1:{free_port()}"
    s = _client(ep)  # nothing listens there; the link was not asked for (connect = [])
    try:
        link = RouterLink(s, "peer", [])
        time.sleep(0.3)
        assert link.poll() is None and link.status()["router_losses"] == 0
    finally:
        s.close()
