"""A fake service manager: a real AF_UNIX datagram socket the test binds, like systemd's
$NOTIFY_SOCKET, collecting what the process under test sends."""

from __future__ import annotations

import os
import socket
import time
import uuid


class NotifySocket:
    """Bound datagram socket at a filesystem path (``abstract=False``) or ``@name``."""

    def __init__(self, directory: str, abstract: bool = False):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
        if abstract:
            name = f"vsd-test-{os.getpid()}-{uuid.uuid4().hex[:8]}"
            self.sock.bind("\0" + name)
            self.address = "@" + name
        else:
            path = os.path.join(directory, "notify.sock")
            self.sock.bind(path)
            self.address = path
        # SO_PASSCRED lets us check the sender's pid, as systemd does for NotifyAccess=main.
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_PASSCRED, 1)
        self.messages: list[tuple[float, str, int | None]] = []  # (monotonic time, text, pid)

    def receive(self, timeout_s: float) -> list[tuple[float, str, int | None]]:
        """Collect everything that arrives within ``timeout_s``; returns the new messages."""
        deadline = time.monotonic() + timeout_s
        new = []
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            self.sock.settimeout(left)
            try:
                data, anc, _flags, _addr = self.sock.recvmsg(4096, socket.CMSG_SPACE(12))
            except (TimeoutError, socket.timeout):
                break
            pid = None
            for level, kind, payload in anc:
                if level == socket.SOL_SOCKET and kind == socket.SCM_CREDENTIALS and len(payload) >= 4:
                    pid = int.from_bytes(payload[:4], "little")
            item = (time.monotonic(), data.decode(), pid)
            self.messages.append(item)
            new.append(item)
        return new

    def wait_for(self, text: str, timeout_s: float) -> tuple[float, str, int | None] | None:
        """Wait until a message containing the line ``text`` arrives (or was already received)."""
        for m in self.messages:
            if text in m[1].splitlines():
                return m
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for m in self.receive(min(0.05, max(0.0, deadline - time.monotonic()))):
                if text in m[1].splitlines():
                    return m
        return None

    def lines(self) -> list[str]:
        return [line for _, text, _ in self.messages for line in text.splitlines()]

    def close(self) -> None:
        self.sock.close()
