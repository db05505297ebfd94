"""Issue 18: vsd seen as a ROS 2 node by an implementation nobody here wrote: zenoh-ros2-sdk
(ROBOTIS, pure Python, rmw_zenoh's key and liveliness format) discovers vsd's topics through a
router and decodes every message type; its publishers send setpoints that go through the same
validation as the zenoh setpoints.  The SDK gets its message definitions from files written from
rosbags' store (it would clone them from GitHub otherwise) and computes the type hashes itself."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

pytest.importorskip("zenoh_ros2_sdk")

from tests.ops.daemon_proc import free_port  # noqa: E402
from tests.plant.plant import plant_daemon, session, statuses, wait_for  # noqa: E402
from tests.ros2.sdk_messages import ROS_TYPES, reset_sdk, write_msg_files  # noqa: E402
from vsd.plant.router import RouterProcess  # noqa: E402
from vsd.ros2 import messages as m  # noqa: E402

NAME, NS = "cell-a-r1", "/cell_a"


@pytest.fixture(scope="module")
def ros2_plant(tmp_path_factory):
    import zenoh_ros2_sdk.message_registry as registry

    root = tmp_path_factory.mktemp("ros2")
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    router = RouterProcess(root, [ep]).start()
    daemon = plant_daemon(root, NAME, ep, None, ["ros2.enabled=true", f"ros2.namespace='{NS}'",
                                                  "ros2.rate_hz=10.0", "ros2.image_rate_hz=2.0",
                                                  "ros2.status_rate_hz=2.0"]).start()
    reset_sdk()
    registry.get_registry(str(write_msg_files(root / "msgs", ROS_TYPES)))
    zs = None
    try:
        zs = session(ep)
        wait_for(lambda: daemon.alive() and statuses(zs, NAME).get(NAME, {}).get("timing", {}).get("cycles", 0) > 0,
                 90, "the daemon cycling behind the router", 0.5)
        yield {"port": port, "ep": ep, "zs": zs, "daemon": daemon, "root": root}
    finally:
        reset_sdk()
        if zs is not None:
            zs.close()
        daemon.stop()
        router.stop()


@pytest.mark.timeout(180)
def test_ros2_side_discovers_and_decodes_every_topic(ros2_plant):
    from zenoh_ros2_sdk import ROS2Subscriber, get_topic_names_and_types

    port = ros2_plant["port"]
    expected = {f"{NS}/command": m.TWIST, "/tf": m.TF, f"{NS}/features": m.FEATURES,
                f"{NS}/camera/image/compressed": m.IMAGE, f"{NS}/camera/camera_info": m.CAMERA_INFO,
                "/diagnostics": m.DIAGNOSTICS, f"{NS}/setpoint/gain": m.FLOAT64, f"{NS}/setpoint/law": m.STRING,
                f"{NS}/setpoint/json": m.STRING, f"{NS}/stop": m.EMPTY, f"{NS}/enable": m.EMPTY,
                f"{NS}/setpoint/result": m.STRING}
    topics = wait_for(lambda: (lambda t: t if all(k in t for k in expected) else None)(
        dict(get_topic_names_and_types(domain_id=0, router_ip="127.0.0.1", router_port=port, timeout=1.0))),
        30, "vsd's topics in the ROS 2 graph")
    for topic, ros_type in expected.items():
        assert topics[topic] == [ros_type], topic

    got: dict[str, list] = {t: [] for t in expected if "setpoint" not in t and not t.endswith(("stop", "enable"))}
    subs = [ROS2Subscriber(topic, expected[topic], (lambda msg, t=topic: got[t].append(msg)),
                           router_ip="127.0.0.1", router_port=port, domain_id=0) for topic in got]
    try:
        wait_for(lambda: all(got.values()), 60, "a message on every topic: " +
                 ", ".join(t for t, v in got.items() if not v), 0.2)
    finally:
        for s in subs:
            s.close()
    tw = got[f"{NS}/command"][-1]
    assert tw.header.frame_id == "cell_a/base" and np.isfinite(tw.twist.linear.x) and tw.header.stamp.sec > 1.6e9
    children = {t.child_frame_id for msg in got["/tf"] for t in msg.transforms}
    assert {"cell_a/tool", "cell_a/camera"} <= children
    img = got[f"{NS}/camera/image/compressed"][-1]
    assert img.format == "jpeg" and bytes(img.data[:2]) == b"\xff\xd8"
    info = got[f"{NS}/camera/camera_info"][-1]
    assert info.width > 0 and info.height > 0 and info.k[0] > 0 and info.header.frame_id == "cell_a/camera"
    assert any(len(f.polygon.points) >= 4 for f in got[f"{NS}/features"])  # the target's points, px
    diag = got["/diagnostics"][-1].status[0]
    assert diag.name == f"vsd/{NAME}" and diag.message in ("servoing", "converged", "target_lost", "disabled")
    assert {kv.key for kv in diag.values} >= {"mode", "law", "gain"}
    st = statuses(ros2_plant["zs"], NAME)[NAME]["ros2"]  # the daemon's status counts what it sent
    assert st["namespace"] == NS and st["node"] == "vsd" and st["published"] > 0


@pytest.mark.timeout(180)
def test_ros2_setpoints_take_the_same_validation(ros2_plant):
    from zenoh_ros2_sdk import ROS2Publisher, ROS2Subscriber

    zs, port = ros2_plant["zs"], ros2_plant["port"]
    events, results = [], []
    sub = zs.declare_subscriber(f"vsd/{NAME}/events", lambda s: events.append(json.loads(s.payload.to_bytes())))
    ends = [ROS2Subscriber(f"{NS}/setpoint/result", m.STRING, lambda msg: results.append(json.loads(msg.data)),
                           router_ip="127.0.0.1", router_port=port, domain_id=0)]
    try:
        gain = ROS2Publisher(f"{NS}/setpoint/gain", m.FLOAT64, router_ip="127.0.0.1", router_port=port, domain_id=0)
        text = ROS2Publisher(f"{NS}/setpoint/json", m.STRING, router_ip="127.0.0.1", router_port=port, domain_id=0)
        ends += [gain, text]

        def gain_is(x):
            return statuses(zs, NAME).get(NAME, {}).get("gain") == pytest.approx(x)

        def send_until(pub, predicate, what, **msg):
            deadline = time.monotonic() + 30  # the daemon's subscription may see the SDK's publisher late
            while not predicate():
                assert time.monotonic() < deadline, what
                pub.publish(**msg)
                time.sleep(0.5)

        send_until(gain, lambda: gain_is(0.6), "gain 0.6 from ROS 2", data=0.6)
        send_until(gain, lambda: any(e.get("event") == "setpoint_rejected" and e.get("via") == "ros2"
                                     for e in events), "a rejected NaN gain", data=float("nan"))
        rejected = [e for e in events if e.get("event") == "setpoint_rejected" and e.get("via") == "ros2"]
        assert rejected[0]["field"] == "gain"
        assert gain_is(0.6)  # NaN never applied
        send_until(text, lambda: gain_is(0.9), "gain 0.9 through setpoint/json", data="gain 0.9")
        assert statuses(zs, NAME)[NAME]["ros2"]["setpoints"] >= 3
        # each setpoint's reply reaches the ROS 2 side too
        wait_for(lambda: any(r["field"] == "gain" and r["applied"] is False for r in results)
                 and any(r.get("applied") for r in results), 20, "setpoint results on ROS 2")
    finally:
        for p in ends:
            p.close()
        sub.undeclare()
