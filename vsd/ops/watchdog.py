"""The systemd watchdog pinger: WATCHDOG=1 every WATCHDOG_USEC/2, only while the daemon is healthy.

``WatchdogPinger(notifier, is_healthy)`` runs a small helper thread.  ``is_healthy()`` is the
daemon's own judgement (the control loop ran recently and on time); while it returns False (or
raises) no ping is sent, so systemd kills and restarts a stalled daemon after WatchdogSec.  The
pinger itself never touches the control thread.  Transitions are logged and reported as STATUS.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Callable

from vsd.ops.notify import SystemdNotifier

log = logging.getLogger("vsd.ops.watchdog")


class WatchdogPinger:
    """Pings ``notifier`` while ``is_healthy()`` is true.

    ``interval_s``: seconds between checks (default: the notifier's WATCHDOG_USEC/2).  With no
    watchdog configured :meth:`start` does nothing and returns False.  ``pings`` and ``withheld``
    count sent and withheld pings (for the status).
    """

    def __init__(self, notifier: SystemdNotifier, is_healthy: Callable[[], bool],
                 interval_s: float | None = None):
        self._notifier = notifier
        self._is_healthy = is_healthy
        self.interval_s = interval_s if interval_s is not None else notifier.watchdog_interval_s
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.pings = 0
        self.withheld = 0
        self.healthy: bool | None = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> bool:
        """Start the helper thread; False (and no thread) when there is no watchdog."""
        if self.interval_s is None or self.interval_s <= 0 or not self._notifier.enabled:
            return False
        if self.running:
            return True
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="vsd-watchdog", daemon=True)
        self._thread.start()
        return True

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop pinging and join the thread (idempotent)."""
        self._stop.set()
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout_s)
        self._thread = None

    def check_once(self) -> bool:
        """One watchdog decision: ping if healthy.  Returns whether a ping was sent."""
        try:
            healthy = bool(self._is_healthy())
            problem = ""
        except Exception as exc:  # a broken health check must read as unhealthy, not crash
            healthy, problem = False, f" (health check failed: {exc})"
        if healthy != self.healthy:
            if healthy and self.healthy is not None:
                log.warning("control loop healthy again: resuming watchdog pings")
                self._notifier.status("control loop healthy again")
            elif not healthy:
                log.error("control loop stalled or late: withholding watchdog pings%s", problem)
                self._notifier.status("control loop stalled: watchdog pings withheld")
            self.healthy = healthy
        if not healthy:
            self.withheld += 1
            return False
        if self._notifier.watchdog():
            self.pings += 1
        return True

    def _run(self) -> None:
        assert self.interval_s is not None
        next_t = time.monotonic()
        while not self._stop.is_set():
            self.check_once()
            next_t += self.interval_s
            delay = next_t - time.monotonic()
            if delay < 0:  # we were descheduled: do not burst, restart the schedule from now
                next_t, delay = time.monotonic(), 0.0
            self._stop.wait(delay)

    def __enter__(self) -> "WatchdogPinger":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
