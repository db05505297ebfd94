"""``vsd router``: a zenoh router from the eclipse-zenoh package, for tests and development.

Production uses ``zenohd`` (or ROS 2's ``rmw_zenohd``) with the same JSON5 config; this is the
same router (zenoh's Rust core in router mode) started from Python, so no separate binary is
needed on a development PC.  It listens on loopback unless told otherwise, with multicast
scouting off, like the daemon.
"""

from __future__ import annotations

import json

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


def router_config(listen: list[str], config_file: str = ""):
    """A zenoh.Config in router mode listening on ``listen``; ``config_file`` (JSON5: ACL,
    authentication, TLS) is loaded first and its mode/listen/scouting are overridden."""
    import zenoh

    conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def open_router(listen: list[str], config_file: str = ""):
    """An open router session (zenoh.ZError when an endpoint cannot be bound)."""
    import zenoh

    return zenoh.open(router_config(listen, config_file))
