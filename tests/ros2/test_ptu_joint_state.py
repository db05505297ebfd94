"""The PTU's command (joint velocities) reaches ROS 2 as sensor_msgs/msg/JointState: vsd's
Ros2Node on a client session of a router, zenoh-ros2-sdk's subscriber on the ROS 2 side."""

from __future__ import annotations

import time

import numpy as np
import pytest

pytest.importorskip("zenoh_ros2_sdk")

from tests.ops.daemon_proc import free_port  # noqa: E402
from tests.plant.plant import session  # noqa: E402
from tests.ros2.sdk_messages import ROS_TYPES, reset_sdk, write_msg_files  # noqa: E402
from vsd.plant.router import RouterProcess  # noqa: E402
from vsd.ros2 import messages as m  # noqa: E402


@pytest.mark.timeout(60)
def test_ptu_command_is_a_joint_state_for_ros2(tmp_path):
    import zenoh_ros2_sdk.message_registry as registry
    from zenoh_ros2_sdk import ROS2Subscriber

    from vsd.ros2.config import Ros2Config
    from vsd.ros2.node import Ros2Node

    ep = f"tcp/127.0.0.1:{free_port()}"
    router = RouterProcess(tmp_path, [ep]).start()
    reset_sdk()
    registry.get_registry(str(write_msg_files(tmp_path / "msgs", ROS_TYPES)))
    zs = node = sub = None
    try:
        zs = session(ep)
        node = Ros2Node(zs, Ros2Config(enabled=True, namespace="/ptu", rate_hz=50.0, image_rate_hz=0.0), "ptu",
                        "joint_velocity", 2, np.eye(4), np.eye(3), lambda *a: {"applied": False},
                        joint_names=("pan", "tilt"))
        got = []
        sub = ROS2Subscriber("/ptu/command", m.JOINTS, got.append, router_ip="127.0.0.1",
                             router_port=int(ep.rsplit(":", 1)[1]), domain_id=0)
        state = {"t_s": 1.0, "mode": "servoing", "command": [0.1, -0.2], "b_T_e": []}
        deadline = time.monotonic() + 20
        while not got and time.monotonic() < deadline:
            node.on_state(state, time.time_ns())
            time.sleep(0.1)
        assert got, "no JointState received"
        assert list(got[0].name) == ["pan", "tilt"] and np.allclose(got[0].velocity, [0.1, -0.2])
    finally:
        if sub is not None:
            sub.close()
        reset_sdk()
        if node is not None:
            node.close()
        if zs is not None:
            zs.close()
        router.stop()
