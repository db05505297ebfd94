"""The daemon's link to its zenoh routers, watched from the bus process (never the control loop).

With ``zenoh.connect`` set, the daemon's session is expected to reach at least one router.  Zenoh
itself reconnects a peer or client whose router went away (and returns, within its retry period);
this only notices the change, so the status can say so and an event is published once the link is
back.  Without a router the control loop goes on unchanged: setpoints simply do not arrive.
"""

from __future__ import annotations

import time

POLL_S = 0.25  # how often the publish loop asks zenoh for the connected routers


class RouterLink:
    """Tracks whether ``session`` has a router.  ``expected``: the daemon was configured to
    connect to one (``zenoh.connect`` non-empty); otherwise the link is only reported."""

    def __init__(self, session, mode: str, connect: list[str], clock=time.monotonic):
        self._session = session
        self._clock = clock
        self.mode = mode
        self.connect = list(connect)
        self.expected = bool(connect)
        self.routers = self._routers()
        self.connected = bool(self.routers)
        self.losses = 0
        self._lost_at: float | None = None if self.connected or not self.expected else clock()
        self.last_outage_s: float | None = None
        self._next = clock()

    def _routers(self) -> list[str]:
        try:
            return [str(z) for z in self._session.info.routers_zid()]
        except Exception:  # a session being closed
            return []

    def poll(self) -> dict | None:
        """Check the link (at most every POLL_S); an event dict when it changed, else None."""
        now = self._clock()
        if now < self._next:
            return None
        self._next = now + POLL_S
        self.routers = self._routers()
        up = bool(self.routers)
        if up == self.connected:
            return None
        self.connected = up
        if not self.expected:
            return None
        if not up:
            self.losses += 1
            self._lost_at = now
            return {"event": "router_lost", "source": "bus", "connect": self.connect,
                    "detail": "no zenoh router reachable; the control loop goes on, setpoints cannot arrive"}
        outage = None if self._lost_at is None else now - self._lost_at
        self._lost_at = None
        self.last_outage_s = None if outage is None else round(outage, 3)
        return {"event": "router_connected", "source": "bus", "routers": self.routers,
                "outage_s": self.last_outage_s, "losses": self.losses}

    def status(self) -> dict:
        """The ``zenoh`` part of the daemon's status."""
        st = {"mode": self.mode, "connect": self.connect, "routers": len(self.routers),
              "router_connected": self.connected, "router_losses": self.losses,
              "last_outage_s": self.last_outage_s}
        if self.expected and not self.connected and self._lost_at is not None:
            st["router_lost_for_s"] = round(self._clock() - self._lost_at, 3)
        return st
