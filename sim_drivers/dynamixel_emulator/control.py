"""Client of the emulator's control socket (JSON lines over a Unix stream socket)."""

from __future__ import annotations

import json
import socket


class EmulatorControl:
    """``EmulatorControl(path).call(op="status")`` -> the reply dict (raises on ok=False)."""

    def __init__(self, path: str, timeout_s: float = 5.0):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(timeout_s)
        self.sock.connect(path)
        self.buf = b""

    def call(self, **req) -> dict:
        self.sock.sendall((json.dumps(req) + "\n").encode())
        while b"\n" not in self.buf:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise ConnectionError("emulator control socket closed")
            self.buf += chunk
        line, _, self.buf = self.buf.partition(b"\n")
        reply = json.loads(line)
        if not reply.get("ok", False) and "error" in reply:
            raise RuntimeError(f"emulator: {reply['error']}")
        return reply

    def status(self) -> dict:
        return self.call(op="status")

    def servo(self, dxl_id: int) -> dict:
        for s in self.status()["servos"]:
            if s["id"] == dxl_id:
                return s
        raise KeyError(dxl_id)

    def close(self) -> None:
        self.sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
