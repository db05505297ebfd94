"""The emulated controller's line-oriented servers: dashboard (29999) and script port (30003).

Dashboard: a welcome line on connect, then one reply line per command line; replies end in
``\\n`` only (ur_rtde compares them exactly, e.g. ``Stopped``, ``Protective stop releasing``).
Only what ur_rtde's RTDEControlInterface and DashboardClient need is answered; anything else
gets the real server's ``could not understand`` reply.

Script port: URScript arrives as text, never answered.  A complete top-level program
(``def name():`` ... a line ``end`` at column 0) is handed to the controller.
"""

from __future__ import annotations

import re
import socket
import sys
import threading

from .acceptor import Acceptor
from .controller import (ROBOT_MODE, ROBOT_MODE_NAME, RUNTIME_NAME, RUNTIME_PLAYING,
                         SAFETY_MODE_NAME, Controller)


class _LineServer:
    name = "line"

    def __init__(self, ctrl: Controller, address: str, port: int, refuse_until=lambda: 0):
        self.ctrl = ctrl
        self.conns: list[socket.socket] = []
        self.lock = threading.Lock()
        self._acceptor = Acceptor(address, port, self.name, self._connected, refuse_until)

    def start(self) -> None:
        self._acceptor.start()

    def _connected(self, sock: socket.socket, peer) -> None:
        with self.lock:
            self.conns.append(sock)
        threading.Thread(target=self._serve_guarded, args=(sock,), name=f"{self.name}-{peer[1]}",
                         daemon=True).start()

    def _serve_guarded(self, sock: socket.socket) -> None:
        try:
            self.serve(sock)
        except OSError:
            pass
        finally:
            with self.lock:
                if sock in self.conns:
                    self.conns.remove(sock)
            try:
                sock.close()
            except OSError:
                pass

    def serve(self, sock: socket.socket) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def drop_all(self) -> int:
        with self.lock:
            conns = list(self.conns)
        for s in conns:
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        return len(conns)

    def close(self) -> None:
        self._acceptor.close()
        self.drop_all()


class DashboardServer(_LineServer):
    name = "dashboard"

    def serve(self, sock: socket.socket) -> None:
        sock.sendall(b"Connected: Universal Robots Dashboard Server\n")
        buf = b""
        while True:
            chunk = sock.recv(4096)
            if not chunk:
                return
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                cmd = line.decode("utf-8", "replace").strip()
                if not cmd:
                    continue
                reply = self.answer(cmd)
                sock.sendall(reply.encode() + b"\n")
                if cmd == "quit":
                    return

    def answer(self, cmd: str) -> str:
        c = self.ctrl
        v = c.version
        low = cmd.lower()
        if low == "polyscopeversion":
            return f"URSoftware {v.polyscope} (Mar 22 2022)"
        if low == "get serial number":
            return c.serial_number
        if low == "get robot model":
            return c.model.name.rstrip("e").upper()
        if low == "is in remote control":
            return "true"
        if low == "robotmode":
            return f"Robotmode: {ROBOT_MODE_NAME.get(c.robot_mode, 'UNKNOWN')}"
        if low == "safetymode":
            return f"Safetymode: {SAFETY_MODE_NAME.get(c.safety_mode, 'UNKNOWN')}"
        if low == "safetystatus":
            return f"Safetystatus: {SAFETY_MODE_NAME.get(c.safety_mode, 'UNKNOWN')}"
        if low == "programstate":
            return f"{RUNTIME_NAME.get(c.runtime_state, 'STOPPED')} {c.program_name}"
        if low == "running":
            return f"Program running: {'true' if c.runtime_state == RUNTIME_PLAYING else 'false'}"
        if low == "get loaded program":
            return f"Loaded program: {c.program_name}"
        if low == "stop":
            c.stop_program("dashboard stop")
            return "Stopped"
        if low == "pause":
            return "Pausing program" if c.pause() else "Failed to execute: Pause"
        if low == "play":
            return "Starting program" if c.play() else "Failed to execute: Play"
        if low == "unlock protective stop":
            return c.unlock_protective_stop()
        if low == "close safety popup":
            return "closing safety popup"
        if low == "close popup":
            return "closing popup"
        if low == "power on":
            return c.power_on()
        if low == "power off":
            return c.power_off()
        if low == "brake release":
            return c.brake_release()
        if low == "restart safety":
            c.stop_program("restart safety")
            with c.lock:
                if not c.estop_engaged:
                    c.safety_mode = 1
                c.robot_mode = ROBOT_MODE["POWER_OFF"]
            return "Restarting safety"
        if low == "isprogramsaved":
            return f"true {c.program_name}"
        if low == "quit":
            return "Disconnected"
        if low.startswith("popup ") or low.startswith("log "):
            return "showing popup" if low.startswith("popup") else "Added log message"
        return f"could not understand: '{cmd}'"


_END = re.compile(r"^end\s*$", re.MULTILINE)
_START = re.compile(r"^\s*(def|sec)\s+\w+\s*\(\s*\)\s*:", re.MULTILINE)


class ScriptServer(_LineServer):
    name = "script"

    def serve(self, sock: socket.socket) -> None:
        buf = ""
        while True:
            chunk = sock.recv(1 << 16)
            if not chunk:
                return
            buf += chunk.decode("utf-8", "replace")
            while True:
                start = _START.search(buf)
                if start is None:
                    if buf.strip() and "\n" in buf and not buf.lstrip().startswith(("def", "sec")):
                        line, buf = buf.split("\n", 1)
                        print(f"ur-emulator: script port: bare command {line.strip()[:60]!r} "
                              "is not emulated (ignored)", file=sys.stderr, flush=True)
                        continue
                    break
                end = _END.search(buf, start.end())
                if end is None:
                    break
                program, buf = buf[start.start():end.end()], buf[end.end():]
                self.ctrl.load_program(program)
