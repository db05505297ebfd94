"""The zenoh side of the daemon: one session, state/events publishers, status and setpoint
queryables, the liveliness token.

The session is configured explicitly (no implicit discovery): ``[zenoh]`` mode, listen and
connect endpoints, multicast scouting (off by default), and an optional JSON5 file merged
first (TLS, authentication, access control).  Callbacks run on zenoh's threads holding the
GIL, so they only copy, validate and hand over; they never touch the robot.  The bus runs in
its own process (vsd/runtime/bus_process.py), never in the control process.

Replies go out on the daemon's concrete keys (``vsd/<name>/status``, ``vsd/<name>/setpoint/gain``),
so ``get vsd/<name>/**`` or ``get vsd/*/status`` is answered on keys a client can consolidate.
A query whose key is a wildcard (``vsd/<name>/setpoint/**``, ``vsd/<name>/**``) is never taken
as a setpoint: under ``setpoint/`` it gets an error reply, elsewhere no setpoint reply at all.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from typing import Callable

import zenoh

from vsd.errors import ConfigError, HardwareError
from vsd.telemetry import keys
from vsd.ops.journal import format_event
from vsd.telemetry.codec import dumps
from vsd.plant import stamp
from vsd.plant.link import RouterLink

log = logging.getLogger("vsd.bus")

RETRY_OPEN_S = 1.0  # a client with no router at start-up tries again this often
CONNECT_RETRY = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}


def is_wildcard(key: str) -> bool:
    """True for a key expression that names more than one key (``*``, ``**``, ``$*``)."""
    return "*" in key


def zenoh_config(zcfg) -> "zenoh.Config":
    """Build a zenoh.Config from the validated ``[zenoh]`` section."""
    if zcfg.config_file:
        try:
            conf = zenoh.Config.from_file(zcfg.config_file)
        except Exception as exc:
            raise ConfigError("zenoh.config_file", f"cannot load {zcfg.config_file}: {exc}") from None
    else:
        conf = zenoh.Config()
    try:
        conf.insert_json5("mode", json.dumps(zcfg.mode))
        conf.insert_json5("listen/endpoints", json.dumps(zcfg.listen))
        conf.insert_json5("connect/endpoints", json.dumps(zcfg.connect))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(zcfg.multicast_scouting))
        if zcfg.connect and conf.get_json("connect/retry") in ("null", ""):
            # back to a restarted router within ~1 s (zenoh's default backoff reaches 4 s)
            conf.insert_json5("connect/retry", json.dumps(CONNECT_RETRY))
    except Exception as exc:
        raise ConfigError("zenoh", f"invalid zenoh setting: {exc}") from None
    return conf


class TelemetryBus:
    """``status_fn() -> dict`` answers status queries; ``setpoint_handler.handle(field,
    payload: bytes, via) -> dict`` answers setpoints (None: every setpoint is rejected)."""

    def __init__(self, zcfg, name: str, status_fn: Callable[[], dict], setpoint_handler=None):
        self.zcfg = zcfg
        self.name = name
        self.status_fn = status_fn
        self.setpoint_handler = setpoint_handler
        self.session = None
        self._decl = []
        self.published = 0
        self.rejected_setpoints = 0
        self._closing = False
        self._state_pub = self._events_pub = self._token = None
        self.link: RouterLink | None = None
        self.status_extras: dict[str, Callable[[], dict]] = {}  # e.g. "ros2": the ROS 2 node's counters
        self._lock = threading.Lock()
        self._stop_retry = threading.Event()
        self._retry: threading.Thread | None = None

    def open(self) -> None:
        """Open the session and declare the keys.  A client whose routers are all down at
        start-up (zenoh refuses to open a client session then) keeps trying in the background
        instead of failing the daemon: the network is never needed for the control loop."""
        conf = zenoh_config(self.zcfg)
        try:
            session = zenoh.open(conf)
        except Exception as exc:
            reason = str(exc).split(" at /")[0].replace("\n", " ")
            if self.zcfg.mode == "client" and self.zcfg.connect and "connect" in reason:
                log.warning("zenoh: no router reachable at %s (%s); retrying in the background",
                            ", ".join(self.zcfg.connect), reason)
                self._retry = threading.Thread(target=self._open_later, args=(conf,), name="zenoh-connect",
                                               daemon=True)
                self._retry.start()
                return
            # e.g. the port is taken: an environment problem (exit 1), not a config typo.
            raise HardwareError(f"zenoh: cannot open the session (listen {', '.join(self.zcfg.listen)}): {reason}") from None
        self._declare(session)

    def _open_later(self, conf) -> None:
        while not self._stop_retry.wait(RETRY_OPEN_S):
            try:
                session = zenoh.open(conf)
            except Exception:
                continue
            with self._lock:
                if self._closing:
                    session.close()
                    return
                self._declare(session)
            log.warning("zenoh: connected to a router at %s", ", ".join(self.zcfg.connect))
            return

    def _declare(self, s) -> None:
        enc = zenoh.Encoding.APPLICATION_JSON
        self._state_pub = s.declare_publisher(keys.state(self.name), encoding=enc,
                                              congestion_control=zenoh.CongestionControl.DROP, express=True)
        self._events_pub = s.declare_publisher(keys.events(self.name), encoding=enc)
        self._decl += [self._state_pub, self._events_pub]
        self._decl.append(s.declare_queryable(keys.status(self.name), self._on_status))
        self._decl.append(s.declare_queryable(keys.setpoint(self.name), self._on_setpoint_query))
        self._decl.append(s.declare_subscriber(keys.setpoint(self.name), self._on_setpoint_put))
        self._token = s.liveliness().declare_token(keys.alive(self.name))
        self.link = RouterLink(s, self.zcfg.mode, self.zcfg.connect)
        self.session = s

    def poll_link(self) -> None:
        """Notice a lost or regained router (cheap; call from the publish loop): logged, and
        published as an event (a ``router_lost`` one reaches only local subscribers)."""
        if self.link is None:
            return
        ev = self.link.poll()
        if ev is not None:
            log.warning("%s", format_event(ev))
            self.publish_event(ev)

    # -- outgoing ---------------------------------------------------------------------------
    def publish_state(self, state: dict) -> None:
        if self._state_pub is None:  # a client still waiting for its router
            return
        self.published += 1
        # seq and publication time (vsd/plant/stamp.py): latency and losses for a subscriber
        self._state_pub.put(dumps(state), attachment=stamp.pack(self.published, time.time_ns()))

    def publish_event(self, event: "dict | str | bytes") -> None:
        """``event``: a dict, or an already encoded JSON text."""
        if self._closing or self._events_pub is None:
            return
        try:
            self._events_pub.put(event if isinstance(event, (str, bytes)) else dumps(event))
        except Exception as exc:
            log.warning("could not publish an event: %s", " ".join(str(exc).split())[:200])

    # -- incoming ---------------------------------------------------------------------------
    def _on_status(self, query) -> None:
        try:
            status = self.status_fn()
            if self.link is not None:
                status["zenoh"] = self.link.status()
            for key, fn in list(self.status_extras.items()):
                status[key] = fn()
            payload = dumps(status)
            query.reply(keys.status(self.name), payload, encoding=zenoh.Encoding.APPLICATION_JSON)
        except Exception as exc:
            try:
                query.reply_err(dumps({"error": f"{type(exc).__name__}: {exc}"}))
            except Exception:
                pass

    def _field(self, key_expr) -> str:
        prefix = keys.setpoint(self.name, "")
        key = str(key_expr)
        return key[len(prefix):] if key.startswith(prefix) else key

    def _handle(self, field: str, payload: bytes, via: str) -> dict:
        if self._closing:
            return {"applied": False, "field": field, "reason": "the daemon is stopping"}
        if self.setpoint_handler is None:
            reply = {"applied": False, "field": field, "reason": "this daemon accepts no setpoints"}
        else:
            try:
                reply = self.setpoint_handler.handle(field, payload, via)
            except Exception as exc:  # the handler must not raise; never let it kill a zenoh thread
                reply = {"applied": False, "field": field, "reason": f"internal error: {type(exc).__name__}: {exc}"}
        if not reply.get("applied"):
            self.rejected_setpoints += 1
            ev = {"event": "setpoint_rejected", "field": field, "via": via, "reason": reply.get("reason", "")}
            log.warning("%s", format_event(ev))  # once, here (summarised in a flood)
            self.publish_event(ev)
        return reply

    def handle_setpoint(self, field: str, payload: bytes, via: str) -> dict:
        """A setpoint from another front end (the ROS 2 node): validated, counted and, when
        rejected, published as an event exactly as a zenoh setpoint is."""
        return self._handle(field, payload, via)

    def _on_setpoint_query(self, query) -> None:
        try:
            key = str(query.key_expr)
            if is_wildcard(key):
                if key.startswith(keys.setpoint(self.name, "")):
                    query.reply_err(dumps({"applied": False, "reason": "a setpoint needs a concrete key "
                                           f"({keys.setpoint(self.name, '<field>')}), got {key}"}))
                return  # e.g. get vsd/<name>/**: the status queryable answers, not this one
            payload = query.payload.to_bytes() if query.payload is not None else b""
            reply = self._handle(self._field(key), payload, "query")
            query.reply(key, dumps(reply), encoding=zenoh.Encoding.APPLICATION_JSON)
        except Exception:
            log.exception("setpoint query failed")

    def _on_setpoint_put(self, sample) -> None:
        try:
            if sample.kind != zenoh.SampleKind.PUT or is_wildcard(str(sample.key_expr)):
                return
            self._handle(self._field(sample.key_expr), sample.payload.to_bytes(), "put")
        except Exception:
            log.exception("setpoint put failed")

    def close(self) -> None:
        self._stop_retry.set()
        with self._lock:
            self._closing = True  # callbacks still in flight answer "stopping" and publish nothing
        if self._retry is not None:
            self._retry.join(timeout=RETRY_OPEN_S + 5.0)
        if self.session is None:
            return
        try:
            self._token.undeclare()
        except Exception:
            pass
        for d in reversed(self._decl):  # subscribers and queryables first, publishers last
            try:
                d.undeclare()
            except Exception:
                pass
        self._decl = []
        try:
            self.session.close()
        except Exception:
            pass
        self.session = None
