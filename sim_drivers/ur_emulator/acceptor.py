"""The accept loop every emulator port shares (RTDE, dashboard, script, fault port).

A listener on (address, port) and a daemon thread that hands each accepted socket (blocking
mode) to ``on_connect(sock, peer)``.  While ``refuse_until()`` (monotonic ns) lies in the
future, new connections are closed at once: the "dropped connection" fault.  The 0.2 s accept
timeout lets :meth:`close` end the thread promptly.
"""

from __future__ import annotations

import socket
import threading
import time
from typing import Callable


class Acceptor:
    def __init__(self, address: str, port: int, name: str,
                 on_connect: Callable[[socket.socket, tuple], None],
                 refuse_until: Callable[[], int] = lambda: 0):
        self.listener = socket.create_server((address, port))
        self.listener.settimeout(0.2)
        self.running = True
        self._on_connect = on_connect
        self._refuse_until = refuse_until
        self.thread = threading.Thread(target=self._run, name=f"{name}-accept", daemon=True)

    def start(self) -> None:
        self.thread.start()

    def _run(self) -> None:
        while self.running:
            try:
                sock, peer = self.listener.accept()
            except socket.timeout:
                continue
            except OSError:
                break
            if time.monotonic_ns() < self._refuse_until():
                sock.close()
                continue
            sock.settimeout(None)
            self._on_connect(sock, peer)

    def close(self) -> None:
        self.running = False
        try:
            self.listener.close()
        except OSError:
            pass
