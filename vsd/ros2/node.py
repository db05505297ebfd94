"""vsd as a ROS 2 node on the daemon's own zenoh session, in rmw_zenoh's format (vsd/ros2/graph.py):
its node and every publisher and subscription are announced with rmw_zenoh liveliness tokens, so
``ros2 topic list`` (RMW_IMPLEMENTATION=rmw_zenoh_cpp) sees them; data are CDR (vsd/ros2/messages.py).

Runs in the bus process, fed by the publish loop (state messages) and the record service
(measurements and frames): never in the control process.  Topics, relative to ``[ros2] namespace``:

| topic | type | rate |
|---|---|---|
| ``command`` | geometry_msgs/msg/TwistStamped (arm, in the base frame) or sensor_msgs/msg/JointState (PTU) | rate_hz |
| ``/tf`` | tf2_msgs/msg/TFMessage: base->tool, tool->camera, camera->target | rate_hz |
| ``features`` | geometry_msgs/msg/PolygonStamped: tracked points, px | rate_hz |
| ``camera/image/compressed``, ``camera/camera_info`` | sensor_msgs/msg/CompressedImage (JPEG), CameraInfo | image_rate_hz |
| ``/diagnostics`` | diagnostic_msgs/msg/DiagnosticArray | status_rate_hz |

Setpoints (subscriptions; validated exactly as the zenoh setpoints, by the same handler):
``setpoint/gain``, ``setpoint/target_lost_timeout_s`` (std_msgs/msg/Float64), ``setpoint/law``
(std_msgs/msg/String), ``setpoint/json`` (std_msgs/msg/String "FIELD VALUE", any field, the value
as ``vsd set`` takes it), ``enable``, ``disable``, ``stop``, ``teach`` (std_msgs/msg/Empty); each
one's reply (the JSON a zenoh query gets: applied, reason, field) on ``setpoint/result``
(std_msgs/msg/String).
"""

from __future__ import annotations

import logging
import os
import threading
import time

import numpy as np

from vsd.ros2 import graph
from vsd.ros2 import messages as m
from vsd.telemetry.codec import dumps

log = logging.getLogger("vsd.ros2")

FLOAT_SETPOINTS = ("gain", "target_lost_timeout_s")
EMPTY_SETPOINTS = ("enable", "disable", "stop", "teach")


class _Throttle:
    def __init__(self, rate_hz: float):
        self.period = 1.0 / rate_hz if rate_hz > 0 else None
        self.last = -1e18

    def due(self, now: float) -> bool:
        if self.period is None or now - self.last < self.period * 0.999:
            return False
        self.last = now
        return True


class Ros2Node:
    """``handle_setpoint(field, payload: bytes, via) -> dict``: the bus's validated setpoint path.
    ``e_T_c``: the camera in ``camera_parent``'s frame (4x4): tool->camera on the hand, base->camera
    (b_T_c) for a fixed camera; ``K``: the camera's intrinsics (3x3, px)."""

    def __init__(self, session, rcfg, name: str, command_space: str, n_axes: int, e_T_c, K, handle_setpoint,
                 joint_names: tuple = (), camera_parent: str = "tool"):
        self.cfg = rcfg
        self.name = name
        self.command_space = command_space
        self.joint_names = list(joint_names) or [f"joint_{i}" for i in range(n_axes)]
        self.e_T_c = np.asarray(e_T_c, float)
        self.camera_parent = camera_parent
        self.K = np.asarray(K, float)
        self.handle_setpoint = handle_setpoint
        self.prefix = rcfg.namespace.strip("/") + "/" if rcfg.namespace != "/" else ""
        self._session = session
        self._zid = str(session.info.zid())
        self._gid_base = os.urandom(12)
        self._decl: list = []
        self._pubs: dict[str, tuple] = {}
        self._entity = 0
        self._lock = threading.Lock()
        self._c_T_o = None
        self._points = None
        self._features_new = False
        self._command = _Throttle(rcfg.rate_hz)
        self._features = _Throttle(rcfg.rate_hz)
        self._images = _Throttle(rcfg.image_rate_hz)
        self._status = _Throttle(rcfg.status_rate_hz)
        self.published = 0
        self.setpoints = 0
        self.undecodable = 0
        self._closed = False
        ns, node = rcfg.namespace, rcfg.node_name
        self._decl.append(session.liveliness().declare_token(
            graph.node_token(rcfg.domain_id, self._zid, 0, ns, node)))
        cmd_type = m.TWIST if command_space == "twist" else m.JOINTS
        for key, topic, typ in (("command", "command", cmd_type), ("tf", "/tf", m.TF),
                                ("features", "features", m.FEATURES), ("diagnostics", "/diagnostics", m.DIAGNOSTICS),
                                ("setpoint_result", "setpoint/result", m.STRING)):
            self._publisher(key, topic, typ)
        if rcfg.image_rate_hz > 0:
            self._publisher("image", "camera/image/compressed", m.IMAGE)
            self._publisher("camera_info", "camera/camera_info", m.CAMERA_INFO)
        for field in FLOAT_SETPOINTS:
            self._subscription(f"setpoint/{field}", m.FLOAT64, lambda msg, f=field: (f, repr(float(msg.data))))
        self._subscription("setpoint/law", m.STRING, lambda msg: ("law", msg.data))
        self._subscription("setpoint/json", m.STRING, _field_value)
        for field in EMPTY_SETPOINTS:
            self._subscription(field, m.EMPTY, lambda msg, f=field: (f, ""))

    # -- declarations -------------------------------------------------------------------------
    def _next_entity(self) -> int:
        self._entity += 1
        return self._entity

    def _token(self, kind: str, topic: str, ros_type: str, type_hash: str):
        c = self.cfg
        return self._session.liveliness().declare_token(graph.endpoint_token(
            c.domain_id, self._zid, 0, self._next_entity(), kind, c.namespace, c.node_name, topic, ros_type,
            type_hash))

    def _publisher(self, key: str, topic: str, ros_type: str) -> None:
        import zenoh

        topic = graph.resolve(self.cfg.namespace, topic)
        h = m.type_hash(ros_type)
        pub = self._session.declare_publisher(graph.topic_key(self.cfg.domain_id, topic, ros_type, h),
                                              congestion_control=zenoh.CongestionControl.DROP)
        self._decl += [pub, self._token(graph.PUBLISHER, topic, ros_type, h)]
        gid = self._gid_base + self._entity.to_bytes(4, "little")
        self._pubs[key] = (pub, ros_type, gid, [0])

    def _subscription(self, topic: str, ros_type: str, to_setpoint) -> None:
        topic = graph.resolve(self.cfg.namespace, topic)
        h = m.type_hash(ros_type)

        def on_sample(sample) -> None:
            try:
                msg = m.deserialize(sample.payload.to_bytes(), ros_type)
                field, value = to_setpoint(msg)
            except Exception as exc:  # never reaches the handler, never moves the robot
                self.undecodable += 1
                log.warning("ROS 2 setpoint on %s: not a %s message (%s)", topic, ros_type, type(exc).__name__)
                return
            self.setpoints += 1
            reply = self.handle_setpoint(field, str(value).encode(), "ros2")
            try:  # the same reply a zenoh query gets, for the ROS 2 side (topics carry no answer)
                self._put("setpoint_result", m.string(dumps(reply)), time.time_ns())
            except Exception:
                log.exception("ROS 2 setpoint result publication failed")

        sub = self._session.declare_subscriber(graph.topic_key(self.cfg.domain_id, topic, ros_type, h), on_sample)
        self._decl += [sub, self._token(graph.SUBSCRIPTION, topic, ros_type, h)]

    def _put(self, key: str, msg, stamp_ns: int) -> None:
        if self._closed:
            return
        pub, ros_type, gid, seq = self._pubs[key]
        seq[0] += 1
        pub.put(m.serialize(msg, ros_type), attachment=graph.attachment(seq[0], stamp_ns, gid))
        self.published += 1

    # -- data (bus process threads) ---------------------------------------------------------------
    def on_state(self, msg: dict, stamp_ns: int, extra_status: dict | None = None) -> None:
        """A state message (vsd/runtime/records.py state_message) stamped ``stamp_ns`` (wall)."""
        now = time.monotonic()
        try:
            if self._command.due(now):
                cmd = msg.get("command") or []
                if self.command_space == "twist" and len(cmd) == 6:
                    self._put("command", m.twist_stamped(stamp_ns, self.prefix + "base", cmd), stamp_ns)
                elif self.command_space != "twist":
                    self._put("command", m.joint_state(stamp_ns, self.joint_names[:len(cmd)], cmd), stamp_ns)
                b_T_e = np.asarray(msg["b_T_e"], float).reshape(4, 4) if msg.get("b_T_e") else None
                self._put("tf", m.tf_message(stamp_ns, self.prefix, b_T_e, self.e_T_c, self._c_T_o,
                                                          self.camera_parent), stamp_ns)
            if self._status.due(now):
                self._put("diagnostics", m.diagnostics(stamp_ns, self.name, msg, extra_status), stamp_ns)
        except Exception:
            log.exception("ROS 2 state publication failed")

    def on_measurement(self, points_px, c_T_o, stamp_ns: int) -> None:
        """A new measurement: tracked points (N, 2) px (None: target not found), c_T_o or None."""
        self._c_T_o = None if c_T_o is None else np.asarray(c_T_o, float)
        if self._features.due(time.monotonic()):
            try:
                self._put("features", m.features(stamp_ns, self.prefix + "camera", points_px), stamp_ns)
            except Exception:
                log.exception("ROS 2 features publication failed")

    @property
    def image_period_s(self) -> float | None:
        return self._images.period

    def image_due(self) -> bool:
        return "image" in self._pubs and self._images.due(time.monotonic())

    def on_image(self, jpeg: bytes, width: int, height: int, stamp_ns: int) -> None:
        """A JPEG frame (call only after image_due())."""
        frame = self.prefix + "camera"
        try:
            self._put("image", m.compressed_image(stamp_ns, frame, jpeg), stamp_ns)
            self._put("camera_info", m.camera_info(stamp_ns, frame, self.K, width, height), stamp_ns)
        except Exception:
            log.exception("ROS 2 image publication failed")

    def status(self) -> dict:
        return {"namespace": self.cfg.namespace, "node": self.cfg.node_name, "domain_id": self.cfg.domain_id,
                "published": self.published, "setpoints": self.setpoints}

    def close(self) -> None:
        self._closed = True
        for d in reversed(self._decl):
            try:
                d.undeclare()
            except Exception:
                pass
        self._decl = []


def _field_value(msg) -> tuple[str, str]:
    """``"FIELD VALUE"`` (the value may be empty or JSON with spaces)."""
    field, _, value = str(msg.data).strip().partition(" ")
    return field, value.strip()
