"""sd_notify(3) without libsystemd: READY, STATUS, WATCHDOG, STOPPING over $NOTIFY_SOCKET.

``SystemdNotifier.from_env()`` reads ``NOTIFY_SOCKET`` (a path, or ``@name`` for the abstract
namespace), ``WATCHDOG_USEC`` and ``WATCHDOG_PID`` the way sd_watchdog_enabled(3) does.  Outside
systemd (no NOTIFY_SOCKET) every method is a cheap no-op returning False, so the daemon calls
them unconditionally.  Sending never raises: a vanished socket only makes the call return False
(and the first failure is logged).  Thread-safe.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
from typing import Mapping

log = logging.getLogger("vsd.ops.notify")


class SystemdNotifier:
    """Notifications to the service manager through one connected AF_UNIX datagram socket.

    ``address``: the socket address as in $NOTIFY_SOCKET (None: not under systemd);
    ``watchdog_usec``: the watchdog timeout WATCHDOG_USEC in microseconds (None: no watchdog).
    """

    def __init__(self, address: str | None, watchdog_usec: int | None = None):
        self.address = address or None
        self.watchdog_usec = watchdog_usec if watchdog_usec and watchdog_usec > 0 else None
        self._lock = threading.Lock()
        self._sock: socket.socket | None = None
        self._failed_once = False

    @classmethod
    def from_env(cls, env: Mapping[str, str] | None = None, unset_environment: bool = False) -> "SystemdNotifier":
        """Build from the environment (``env``, default ``os.environ``).

        The watchdog is enabled when WATCHDOG_USEC is a positive integer and WATCHDOG_PID is unset
        or equals this process's pid (so a child process never pings for its parent).
        ``unset_environment`` removes the variables from ``os.environ`` (as sd_notify's
        unset_environment does) so that spawned children do not inherit them.
        """
        e = os.environ if env is None else env
        address = e.get("NOTIFY_SOCKET") or None
        usec = None
        raw = e.get("WATCHDOG_USEC", "")
        pid = e.get("WATCHDOG_PID", "")
        if raw.isdigit() and int(raw) > 0 and (not pid or (pid.isdigit() and int(pid) == os.getpid())):
            usec = int(raw)
        if unset_environment and env is None:
            for k in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID"):
                os.environ.pop(k, None)
        return cls(address, usec)

    @property
    def enabled(self) -> bool:
        """True when running under a service manager that listens for notifications."""
        return self.address is not None

    @property
    def watchdog_interval_s(self) -> float | None:
        """How often to send WATCHDOG=1: half the watchdog timeout (None: no watchdog)."""
        return None if self.watchdog_usec is None else self.watchdog_usec / 2e6

    # -- messages ---------------------------------------------------------------------------
    def ready(self, status: str | None = None) -> bool:
        """READY=1: start-up is complete (call after the hardware is initialised)."""
        return self.notify("READY=1" + (f"\nSTATUS={_line(status)}" if status else ""))

    def status(self, text: str) -> bool:
        """STATUS=<one line>, shown by ``systemctl status``."""
        return self.notify(f"STATUS={_line(text)}")

    def watchdog(self) -> bool:
        """WATCHDOG=1: the service is alive (sent by WatchdogPinger while healthy)."""
        return self.notify("WATCHDOG=1")

    def stopping(self, status: str | None = None) -> bool:
        """STOPPING=1: shutdown has begun."""
        return self.notify("STOPPING=1" + (f"\nSTATUS={_line(status)}" if status else ""))

    def extend_timeout(self, seconds: float) -> bool:
        """EXTEND_TIMEOUT_USEC: ask for more time (slow hardware start-up or shutdown)."""
        return self.notify(f"EXTEND_TIMEOUT_USEC={max(0, int(seconds * 1e6))}")

    def notify(self, message: str) -> bool:
        """Send one raw notification (newline-separated assignments); never raises."""
        if self.address is None:
            return False
        data = message.encode("utf-8", "replace")
        with self._lock:
            for attempt in (0, 1):  # reconnect once: the manager may have re-created its socket
                try:
                    if self._sock is None:
                        self._sock = self._connect()
                    self._sock.send(data)
                    return True
                except OSError as exc:
                    self._close_locked()
                    if attempt == 1:
                        if not self._failed_once:
                            self._failed_once = True
                            log.warning("sd_notify to %s failed: %s", self.address, exc)
                        return False
        return False

    def close(self) -> None:
        with self._lock:
            self._close_locked()

    def _connect(self) -> socket.socket:
        addr = self.address
        assert addr is not None
        if addr[0] == "@":
            addr = "\0" + addr[1:]  # abstract namespace
        elif addr[0] != "/":
            raise OSError(f"unsupported NOTIFY_SOCKET address {self.address!r}")
        s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
        try:
            s.connect(addr)
        except OSError:
            s.close()
            raise
        return s

    def _close_locked(self) -> None:
        if self._sock is not None:
            try:
                self._sock.close()
            finally:
                self._sock = None


def _line(text: str) -> str:
    """One line: systemd takes a STATUS value up to the newline."""
    return " ".join(str(text).split())
