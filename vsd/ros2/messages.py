"""vsd's data as ROS 2 messages, CDR-encoded by rosbags' typestore (the standard definitions of
ROS 2 Jazzy, with their RIHS01 type hashes; nothing encoded by hand here).

Times are wall-clock (ROS time); frames are named ``<prefix>base``, ``<prefix>tool``,
``<prefix>camera``, ``<prefix>target`` (the prefix: the node's namespace without its leading
'/', plus '/'), the frames of vsd's recordings.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

TWIST = "geometry_msgs/msg/TwistStamped"
JOINTS = "sensor_msgs/msg/JointState"
TF = "tf2_msgs/msg/TFMessage"
IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
FEATURES = "geometry_msgs/msg/PolygonStamped"
DIAGNOSTICS = "diagnostic_msgs/msg/DiagnosticArray"
FLOAT64 = "std_msgs/msg/Float64"
STRING = "std_msgs/msg/String"
EMPTY = "std_msgs/msg/Empty"


@lru_cache(maxsize=1)
def typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def type_hash(ros_type: str) -> str:
    return typestore().hash_rihs01(ros_type)


def serialize(msg, ros_type: str) -> bytes:
    return bytes(typestore().serialize_cdr(msg, ros_type))


def deserialize(data: bytes, ros_type: str):
    return typestore().deserialize_cdr(data, ros_type)


def _t(name: str):
    return typestore().types[name]


def header(stamp_ns: int, frame_id: str):
    T = _t("builtin_interfaces/msg/Time")
    return _t("std_msgs/msg/Header")(stamp=T(sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000)),
                                     frame_id=frame_id)


def twist_stamped(stamp_ns: int, frame_id: str, v) -> object:
    """``v``: (vx, vy, vz, wx, wy, wz) in ``frame_id`` (m/s, rad/s)."""
    V = _t("geometry_msgs/msg/Vector3")
    v = [float(x) for x in v]
    return _t(TWIST)(header=header(stamp_ns, frame_id),
                     twist=_t("geometry_msgs/msg/Twist")(linear=V(x=v[0], y=v[1], z=v[2]),
                                                         angular=V(x=v[3], y=v[4], z=v[5])))


def joint_state(stamp_ns: int, names: list[str], velocity_rad_s) -> object:
    """Commanded joint velocities (rad/s); positions and efforts left empty."""
    empty = np.zeros(0, np.float64)
    return _t(JOINTS)(header=header(stamp_ns, ""), name=list(names), position=empty,
                      velocity=np.asarray(velocity_rad_s, np.float64), effort=empty)


def transform_stamped(stamp_ns: int, parent: str, child: str, p_T_c) -> object:
    from vsd.record.schema import _quat

    T = np.asarray(p_T_c, float)
    x, y, z, w = _quat(T[:3, :3])
    tr = _t("geometry_msgs/msg/Transform")(
        translation=_t("geometry_msgs/msg/Vector3")(x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
        rotation=_t("geometry_msgs/msg/Quaternion")(x=float(x), y=float(y), z=float(z), w=float(w)))
    return _t("geometry_msgs/msg/TransformStamped")(header=header(stamp_ns, parent), child_frame_id=child,
                                                    transform=tr)


def tf_message(stamp_ns: int, prefix: str, b_T_e, e_T_c, c_T_o, camera_parent: str = "tool") -> object:
    """base->tool (when the robot reports its pose), tool->camera (``camera_parent`` "base":
    base->camera, ``e_T_c`` is then b_T_c: a fixed camera), camera->target (measured)."""
    tfs = []
    if b_T_e is not None:
        tfs.append(transform_stamped(stamp_ns, prefix + "base", prefix + "tool", b_T_e))
    tfs.append(transform_stamped(stamp_ns, prefix + camera_parent, prefix + "camera", e_T_c))
    if c_T_o is not None and np.all(np.isfinite(c_T_o)):
        tfs.append(transform_stamped(stamp_ns, prefix + "camera", prefix + "target", c_T_o))
    return _t(TF)(transforms=tfs)


def compressed_image(stamp_ns: int, frame_id: str, jpeg: bytes) -> object:
    return _t(IMAGE)(header=header(stamp_ns, frame_id), format="jpeg",
                     data=np.frombuffer(jpeg, dtype=np.uint8).copy())


def camera_info(stamp_ns: int, frame_id: str, K, width: int, height: int, distortion=()) -> object:
    """Pinhole ``K`` (3x3, px); plumb_bob distortion ``distortion`` (k1 k2 p1 p2 k3; none: zeros),
    or rational_polynomial for 8 coefficients (k1 k2 p1 p2 k3 k4 k5 k6)."""
    K = np.asarray(K, float).reshape(3, 3)
    P = np.zeros((3, 4))
    P[:, :3] = K
    d = np.zeros(5) if len(distortion) == 0 else np.asarray(distortion, float)
    roi = _t("sensor_msgs/msg/RegionOfInterest")(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return _t(CAMERA_INFO)(header=header(stamp_ns, frame_id), height=int(height), width=int(width),
                           distortion_model="rational_polynomial" if len(d) == 8 else "plumb_bob", d=np.asarray(d, np.float64),
                           k=K.reshape(-1).astype(np.float64), r=np.eye(3).reshape(-1), p=P.reshape(-1),
                           binning_x=0, binning_y=0, roi=roi)


def features(stamp_ns: int, frame_id: str, points_px) -> object:
    """Tracked image points (px; z = 0) as a polygon in the camera's image (an empty polygon:
    target not found)."""
    P = _t("geometry_msgs/msg/Point32")
    pts = [] if points_px is None else [P(x=float(x), y=float(y), z=0.0) for x, y in np.asarray(points_px).reshape(-1, 2)]
    return _t(FEATURES)(header=header(stamp_ns, frame_id), polygon=_t("geometry_msgs/msg/Polygon")(points=pts))


LEVELS = {"fault": 2, "target_lost": 1, "stopped": 1}


def diagnostics(stamp_ns: int, name: str, state: dict, extra: dict | None = None) -> object:
    """One DiagnosticStatus for the daemon: level ERROR in fault, WARN target lost or stopped,
    else OK; the message is the mode; values: the state's scalars (and ``extra``)."""
    KV = _t("diagnostic_msgs/msg/KeyValue")
    values = []
    for key in ("mode", "law", "gain", "feature_error_px", "measurement_age_s", "limits_hit", "cycle"):
        if key in state:
            values.append(KV(key=key, value=str(state[key])))
    timing = state.get("timing") or {}
    for key, v in timing.items():
        values.append(KV(key=f"timing.{key}", value=str(v)))
    for key, v in (extra or {}).items():
        values.append(KV(key=key, value=str(v)))
    mode = str(state.get("mode", "?"))
    st = _t("diagnostic_msgs/msg/DiagnosticStatus")(level=LEVELS.get(mode, 0), name=f"vsd/{name}", message=mode,
                                                     hardware_id=name, values=values)
    return _t(DIAGNOSTICS)(header=header(stamp_ns, ""), status=[st])


def float64(x: float):
    return _t(FLOAT64)(data=float(x))


def string(s: str):
    return _t(STRING)(data=str(s))


def empty():
    return _t(EMPTY)(structure_needs_at_least_one_member=0)
