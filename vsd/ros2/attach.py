"""The ROS 2 node's place in the bus process: created on the bus's zenoh session once it is open
(a client may still be waiting for its router), fed by the publish loop and the record service."""

from __future__ import annotations

import logging
import threading

log = logging.getLogger("vsd.ros2")


class Ros2Attach:
    def __init__(self, cfg, facts, bus, epoch_t0_ns: int):
        self.cfg = cfg
        self.facts = facts
        self.bus = bus
        self.epoch = int(epoch_t0_ns)
        self.node = None
        self._lock = threading.Lock()
        self._failed = False
        rate = cfg.ros2.image_rate_hz
        self.image_period_s = 1.0 / rate if rate > 0 else None

    def _node(self):
        if self.node is not None or self._failed or self.bus.session is None:
            return self.node
        with self._lock:
            if self.node is None and not self._failed:
                from vsd.ros2.node import Ros2Node

                try:
                    from vsd.control.mount import Mount

                    n_axes = len(self.facts.hard_limits[0])
                    parent, p_T_c = Mount.from_config(self.cfg.robot).camera_parent()
                    self.node = Ros2Node(self.bus.session, self.cfg.ros2, self.cfg.name, self.facts.command_space,
                                         n_axes, p_T_c, self.cfg.camera.K, self.bus.handle_setpoint,
                                         joint_names=tuple(getattr(self.facts, "joint_names", ())),
                                         camera_parent=parent)
                    self.bus.status_extras["ros2"] = self.node.status
                    log.info("ROS 2 node %s/%s on domain %d (rmw_zenoh format)", self.cfg.ros2.namespace,
                             self.cfg.ros2.node_name, self.cfg.ros2.domain_id)
                except Exception:
                    self._failed = True  # reported once; the daemon goes on without ROS 2
                    log.exception("the ROS 2 node could not be declared")
        return self.node

    def on_state(self, msg: dict) -> None:
        node = self._node()
        if node is not None:
            from vsd.record.schema import wall_ns

            link = self.bus.link.status() if self.bus.link is not None else {}
            node.on_state(msg, wall_ns(float(msg.get("t_s", 0.0)), self.epoch),
                          {"router_connected": link.get("router_connected")} if link.get("connect") else None)

    def on_measurement(self, m: dict) -> None:
        """A new measurement (vsd/record/schema.py measurement_dict)."""
        node = self._node()
        if node is not None:
            from vsd.record.schema import wall_ns

            pts = m["points_px"] if m.get("valid") else None
            node.on_measurement(pts, m.get("c_T_o") if m.get("valid") else None, wall_ns(m["capture_s"], self.epoch))

    def image_due(self) -> bool:
        node = self._node()
        return node is not None and node.image_due()

    def on_frame(self, image, capture_s: float, jpeg_quality: int) -> None:
        from vsd.record.schema import wall_ns
        from vsd.record.service import _jpeg

        h, w = image.shape[:2]
        self.node.on_image(_jpeg(image, jpeg_quality), w, h, wall_ns(capture_s, self.epoch))

    def close(self) -> None:
        if self.node is not None:
            self.node.close()
