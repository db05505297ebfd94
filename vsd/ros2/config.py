"""``[ros2]``: vsd seen by ROS 2 nodes running rmw_zenoh (opt-in)."""

from __future__ import annotations

import re
from dataclasses import dataclass

from vsd.errors import ConfigError

_ROS_NAME = re.compile(r"(/[A-Za-z_][A-Za-z0-9_]*)+|/")
_NODE_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


@dataclass(frozen=True)
class Ros2Config:
    enabled: bool = False
    domain_id: int = 0  # ROS_DOMAIN_ID of the ROS 2 side
    namespace: str = ""  # "": "/" + the daemon's name with '-' as '_'
    node_name: str = "vsd"
    rate_hz: float = 25.0  # command, /tf, features: at most this often (from the state messages)
    image_rate_hz: float = 2.0  # CompressedImage + CameraInfo at most this often (0: none)
    status_rate_hz: float = 1.0  # /diagnostics


def default_namespace(name: str) -> str:
    """A ROS namespace from a daemon name (ROS names take letters, digits and '_' only)."""
    ns = re.sub(r"[^A-Za-z0-9_]", "_", name)
    return "/" + (ns if re.match(r"[A-Za-z_]", ns) else "_" + ns)


def parse_ros2(s, name: str, state_rate_hz: float) -> Ros2Config:
    """The validated ``[ros2]`` section (``s``: a vsd.config_reader.Section)."""
    cfg = Ros2Config(
        enabled=s.bool("enabled", False),
        domain_id=s.int("domain_id", 0, lo=0, hi=232),
        namespace=s.str("namespace", ""),
        node_name=s.str("node_name", "vsd"),
        rate_hz=s.float("rate_hz", min(25.0, state_rate_hz), lo=0.1, hi=1000.0),
        image_rate_hz=s.float("image_rate_hz", 2.0, lo=0.0, hi=60.0),
        status_rate_hz=s.float("status_rate_hz", 1.0, lo=0.1, hi=100.0),
    )
    s.finish()
    if cfg.namespace and not _ROS_NAME.fullmatch(cfg.namespace):
        raise ConfigError("ros2.namespace", f"must be a ROS namespace such as /cell_a (letters, digits, '_'), "
                                            f"got {cfg.namespace!r}")
    if not _NODE_NAME.fullmatch(cfg.node_name):
        raise ConfigError("ros2.node_name", f"must be a ROS node name (letters, digits, '_'), got {cfg.node_name!r}")
    if cfg.rate_hz > state_rate_hz:
        raise ConfigError("ros2.rate_hz", f"must not exceed telemetry.state_rate_hz ({state_rate_hz:g}): "
                                          "the ROS 2 topics are made from the state messages")
    if cfg.enabled:
        import importlib.util

        if importlib.util.find_spec("rosbags") is None:
            raise ConfigError("ros2.enabled", "needs the rosbags package (pip install 'vsd[ros2]')")
    if not cfg.namespace:
        cfg = Ros2Config(**{**cfg.__dict__, "namespace": default_namespace(name)})
    return cfg
