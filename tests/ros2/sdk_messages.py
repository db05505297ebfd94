"""Message definitions for zenoh-ros2-sdk, which reads ``<pkg>/msg/<Name>.msg`` files (and would
otherwise clone them from GitHub at run time: no network in tests).  Written from rosbags'
store of the standard ROS 2 Jazzy definitions, the SDK then parses them and computes the type
hashes itself."""

from __future__ import annotations

from pathlib import Path

SEPARATOR = "=" * 80
# every type vsd's ROS 2 node publishes or subscribes to (vsd/ros2/messages.py)
ROS_TYPES = ["geometry_msgs/msg/TwistStamped", "sensor_msgs/msg/JointState", "tf2_msgs/msg/TFMessage",
             "sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/CameraInfo", "geometry_msgs/msg/PolygonStamped",
             "diagnostic_msgs/msg/DiagnosticArray", "std_msgs/msg/Float64", "std_msgs/msg/String",
             "std_msgs/msg/Empty"]


def write_msg_files(root: Path, ros_types: list[str]) -> Path:
    """``root/<pkg>/msg/<Name>.msg`` for every type in ``ros_types`` and every type they use."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    for ros_type in ros_types:
        text, _ = store.generate_msgdef(ros_type, ros_version=2)
        blocks = text.split(SEPARATOR + "\n")
        named = [(ros_type, blocks[0])]
        for block in blocks[1:]:
            first, _, body = block.partition("\n")
            assert first.startswith("MSG: "), first
            pkg, name = first[5:].strip().split("/")
            named.append((f"{pkg}/msg/{name}", body))
        for full, body in named:
            pkg, _, name = full.split("/")
            path = root / pkg / "msg" / f"{name}.msg"
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(body.strip() + "\n")
    return root


def reset_sdk() -> None:
    """Close zenoh-ros2-sdk's process-wide session and forget its message registry (both are
    singletons: a test must not inherit another test's router or message files)."""
    import zenoh_ros2_sdk.message_registry as registry
    from zenoh_ros2_sdk import ZenohSession

    if ZenohSession._instance is not None:
        ZenohSession._instance.close()
    ZenohSession._instance = None
    registry._registry = None
