"""rmw_zenoh's key expressions, liveliness tokens and publication attachment (its docs/design.md;
ros2/rmw_zenoh), as plain functions.

* data: ``<domain_id>/<topic without its leading '/'>/<DDS type name>/<type hash>``;
* liveliness tokens under ``@ros2_lv/<domain_id>/<zenoh session id>/<node id>/<entity id>/<kind>/
  <enclave>/<namespace>/<node name>`` (kind NN: a node) followed, for a publisher (MP) or a
  subscription (MS), by ``/<topic>/<DDS type name>/<type hash>/<QoS>``; names have their '/'
  written '%' ("%" alone: the root or no enclave);
* a publication's attachment: sequence number (int64), source time (int64 ns), then the
  publisher's 16-byte GID preceded by its length (one byte, 16), all little-endian.
"""

from __future__ import annotations

import struct

ADMIN = "@ros2_lv"
NODE, PUBLISHER, SUBSCRIPTION = "NN", "MP", "MS"
# QoS as rmw_zenoh writes it in a token: reliability:durability:history,depth:deadline:lifespan:
# liveliness; an empty field is the default (reliable, volatile, keep last).  Depth 10.
DEFAULT_QOS = "::,10:,:,:,,"


def mangle(name: str) -> str:
    return "%" if name in ("", "/") else name.replace("/", "%")


def dds_type(ros_type: str) -> str:
    """``geometry_msgs/msg/TwistStamped`` -> ``geometry_msgs::msg::dds_::TwistStamped_``."""
    pkg, kind, msg = ros_type.split("/")
    return f"{pkg}::{kind}::dds_::{msg}_"


def topic_key(domain_id: int, topic: str, ros_type: str, type_hash: str) -> str:
    return f"{domain_id}/{topic.lstrip('/')}/{dds_type(ros_type)}/{type_hash}"


def node_token(domain_id: int, zid: str, node_id: int, namespace: str, node: str) -> str:
    return f"{ADMIN}/{domain_id}/{zid}/{node_id}/{node_id}/{NODE}/%/{mangle(namespace)}/{node}"


def endpoint_token(domain_id: int, zid: str, node_id: int, entity_id: int, kind: str, namespace: str,
                   node: str, topic: str, ros_type: str, type_hash: str, qos: str = DEFAULT_QOS) -> str:
    return (f"{ADMIN}/{domain_id}/{zid}/{node_id}/{entity_id}/{kind}/%/{mangle(namespace)}/{node}/"
            f"{mangle(topic)}/{dds_type(ros_type)}/{type_hash}/{qos}")


def attachment(seq: int, source_ns: int, gid: bytes) -> bytes:
    if len(gid) != 16:
        raise ValueError("a GID is 16 bytes")
    return struct.pack("<qqB", seq, source_ns, 16) + gid


def resolve(namespace: str, topic: str) -> str:
    """A topic name relative to ``namespace`` (``command`` -> ``/cell_a/command``); absolute
    names (``/tf``) stay as they are."""
    if topic.startswith("/"):
        return topic
    return ("" if namespace == "/" else namespace) + "/" + topic
