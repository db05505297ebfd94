"""Issue 18's plant: daemons of two cells behind one ``vsd router`` with the shipped per-cell
ACL (configs/plant/).  ``vsd list`` and ``vsd status/watch --name '*'`` see every daemon on its
own keys; operator A sets cell A and only reads cell B; with the router gone each daemon keeps
its control loop, reports the loss, and is back when the router returns."""

from __future__ import annotations

import json
import time

import pytest

from tests.ops.daemon_proc import free_port
from tests.plant.plant import install, plant_daemon, session, statuses, wait_for
from vsd.cli.main import main as vsd_main
from vsd.plant import stamp
from vsd.plant.router import RouterProcess
from vsd.modes import SERVO_MODES

NAMES = ("cell-a-r1", "cell-b-r1")


@pytest.fixture(scope="module")
def plant(tmp_path_factory):
    root = tmp_path_factory.mktemp("plant")
    cfg = install(root)
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = RouterProcess(root, [ep], cfg / "router-cells-acl.json5")
    # cell A's daemon starts before any router is up: a client keeps trying in the background
    a = plant_daemon(root, NAMES[0], ep, cfg / "cell-a.json5").start()
    daemons = [a]
    op = None
    try:
        time.sleep(2.0)
        assert a.alive(), a.stderr()[-2000:]
        router.start()
        # cell B's daemon is a peer with a loopback listener of its own: reachable on the robot PC
        # while the router is away (its status says so).  User/password auth is all or nothing on
        # a link, so its listener checks the same users (this link has no ACL: loopback only)
        local = f"tcp/127.0.0.1:{free_port()}"
        (cfg / "cell-b-local.json5").write_text(json.dumps({"transport": {"auth": {"usrpwd": {
            "user": "cell-b", "password": "change-me-cell-b", "dictionary_file": str(cfg.parent / "plant-users.txt")}}}}))
        daemons.append(plant_daemon(root, NAMES[1], ep, cfg / "cell-b-local.json5",
                                    ["zenoh.mode='peer'", f"zenoh.listen=['{local}']"]).start())
        op = session(ep, cfg / "operator-a.json5")
        wait_for(lambda: all(d.alive() for d in daemons) and
                 all(s.get("timing", {}).get("cycles", 0) > 0 for s in statuses(op).values())
                 and set(statuses(op)) == set(NAMES), 90, "both daemons cycling behind the router", 0.5)
        yield {"ep": ep, "cfg": cfg, "router": router, "daemons": dict(zip(NAMES, daemons)), "op": op,
               "local_b": local}
    finally:
        if op is not None:
            op.close()
        for d in daemons:
            d.stop()
        router.stop()


def cli(*argv) -> int:
    return vsd_main(list(argv))


@pytest.mark.timeout(240)
def test_list_status_and_watch_every_daemon(plant, capsys):
    conn = ["--connect", plant["ep"], "--zenoh-config", str(plant["cfg"] / "operator-b.json5")]
    assert cli("list", *conn, "--json") == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in rows] == list(NAMES)
    for r in rows:
        assert r["alive"] and r["mode"] in SERVO_MODES
        assert r["law"] and r["host"]
        assert r["feature_error_px"] is None or isinstance(r["feature_error_px"], float)  # None: target not seen
        assert r["router_connected"] is True
    assert cli("list", *conn) == 0
    text = capsys.readouterr().out
    assert "NAME" in text and all(n in text for n in NAMES)

    assert cli("status", *conn, "--name", "*", "--json") == 0
    st = json.loads(capsys.readouterr().out)
    assert sorted(st) == list(NAMES) and all(st[n]["name"] == n for n in NAMES)  # each on its own key
    assert cli("status", *conn, "--name", "cell-b-*", "--json") == 0
    assert list(json.loads(capsys.readouterr().out)) == ["cell-b-r1"]

    assert cli("watch", *conn, "--name", "*", "--json", "--count", "40", "--duration", "30") == 0
    seen = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert {m["name"] for m in seen if "t_s" in m} == set(NAMES)
    assert cli("list", *conn, "--name", "cell-c-*") == 1


@pytest.mark.timeout(120)
def test_state_carries_sequence_and_publication_time(plant):
    got = {n: [] for n in NAMES}

    def on_state(sample):
        att = stamp.unpack(sample.attachment.to_bytes() if sample.attachment is not None else None)
        got[str(sample.key_expr).split("/")[1]].append((att, time.time_ns()))

    sub = plant["op"].declare_subscriber("vsd/*/state", on_state)
    try:
        wait_for(lambda: all(len(v) >= 20 for v in got.values()), 60, "20 states from each daemon")
    finally:
        sub.undeclare()
    for n, samples in got.items():
        assert all(att is not None for att, _ in samples), n
        seqs = [att[0] for att, _ in samples]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs), n
        assert all(0 <= t_rx - att[1] < 5e9 for att, t_rx in samples), n  # same clock, after publication


@pytest.mark.timeout(240)
def test_operator_of_cell_a_sets_a_and_only_reads_b(plant, capsys):
    op = plant["op"]  # operator-a
    conn = ["--connect", plant["ep"], "--zenoh-config", str(plant["cfg"] / "operator-a.json5"), "--timeout", "2"]
    assert cli("set", "gain", "0.7", *conn, "--name", "cell-a-r1") == 0
    wait_for(lambda: statuses(op, "cell-a-r1").get("cell-a-r1", {}).get("gain") == pytest.approx(0.7), 10,
             "cell A's gain 0.7")
    gain_b = statuses(op, "cell-b-r1")["cell-b-r1"]["gain"]
    assert cli("set", "gain", "0.3", *conn, "--name", "cell-b-r1") == 1  # no reply: the router dropped it
    assert "not authorised" in capsys.readouterr().err
    op.put("vsd/cell-b-r1/setpoint/gain", "0.3")  # a put is dropped the same way
    for reply in op.get("vsd/*/setpoint/gain", payload="0.3", timeout=1.0):  # so is a wildcard
        raise AssertionError(f"a wildcard setpoint got a reply: {reply}")
    time.sleep(1.0)
    st_b = statuses(op, "cell-b-r1")["cell-b-r1"]
    assert st_b["gain"] == gain_b != pytest.approx(0.3)  # cell B is read, never set, by operator A
    states = []
    sub = op.declare_subscriber("vsd/cell-b-r1/state", lambda s: states.append(1))
    wait_for(lambda: len(states) >= 3, 20, "cell B's state read by operator A")
    sub.undeclare()
    # a client without credentials cannot connect at all
    with pytest.raises(Exception):
        session(plant["ep"], timeout_s=1.0).close()


@pytest.mark.timeout(240)
def test_router_restart_keeps_the_loops_and_reconnects(plant):
    op, router, daemons = plant["op"], plant["router"], plant["daemons"]
    before = statuses(op)
    router.stop()
    t_lost = time.monotonic()
    local = session(plant["local_b"], plant["cfg"] / "operator-b.json5")  # on cell B's PC, straight to it
    try:
        def lost():
            st = statuses(local, "cell-b-r1").get("cell-b-r1", {})
            return st if st.get("zenoh", {}).get("router_connected") is False else None

        first = wait_for(lost, 20, "cell B's status reporting the router lost")
        second = wait_for(lambda: (lambda st: st if st and st["zenoh"]["router_lost_for_s"] >
                                   first["zenoh"]["router_lost_for_s"] + 0.5 else None)(lost()),
                          20, "a later status of cell B, the router still lost")
    finally:
        local.close()
    assert second["timing"]["cycles"] > first["timing"]["cycles"]  # its loop goes on meanwhile
    time.sleep(max(0.0, 3.0 - (time.monotonic() - t_lost)))
    assert all(d.alive() for d in daemons.values())
    router.start()
    back = wait_for(lambda: (lambda s: set(s) == set(NAMES) and all(
        v.get("zenoh", {}).get("router_losses", 0) >= 1 for v in s.values()) and s)(statuses(op)),
        60, "both daemons back through the restarted router", 0.3)
    for n in NAMES:
        z = back[n]["zenoh"]
        assert z["router_connected"] is True and z["last_outage_s"] >= 2.5, (n, z)
        t0, t1 = before[n], back[n]
        cycles = t1["timing"]["cycles"] - t0["timing"]["cycles"]
        periods = cycles + t1["timing"]["missed_deadlines"] - t0["timing"]["missed_deadlines"]
        dt = t1["uptime_s"] - t0["uptime_s"]  # the daemon's own clock between the two status records
        # the control loop went on while the router was away: it cycled, and its periods (cycles
        # run + periods a starved loop skipped, on this loaded machine) cover the time
        assert cycles > 0 and periods >= 0.5 * 125 * dt, (n, cycles, periods, dt, t1["timing"])
        assert "router_lost" in daemons[n].stderr() and "router_connected" in daemons[n].stderr()
