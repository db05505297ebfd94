"""The emulator's own control interface: JSON lines over TCP on its loopback address.

One JSON object per line in, one per line out (``{"ok": true, ...}`` or ``{"ok": false,
"error": "..."}``).  Commands (``"cmd"``):

- ``status``: modes, joint and TCP state, counters, recent events, per-connection stats;
- ``protective_stop`` (``reason``), ``emergency_stop``, ``release_emergency_stop``;
- ``stop_program`` (as if stopped on the pendant);
- ``reset``: every fault cleared and the controller as freshly started (Controller.reset: no
  program, safety normal, the arm at rest at its start pose); clients stay connected;
- ``drop_connections`` (``refuse_s``: also refuse new connections that long);
- ``stall`` (``seconds``: send no data packages that long);
- ``set_latency`` (``seconds``), ``set_drop_rate`` (``rate`` 0..1), ``set_input_latency``
  (``seconds``: received commands applied that much later);
- ``apply_log`` (``clear``): ``[[recv_ns, apply_ns, cmd, input_double_0], ...]`` on the
  shared CLOCK_MONOTONIC: when each input package arrived and when the script first acted on it;
- ``motion_log`` (``since_ns``: only rows after this CLOCK_MONOTONIC time): the arm's motion per
  control cycle, ``[[monotonic_ns, timestamp_s, motion, qd (6, rad/s), tcp_speed (6, m/s and
  rad/s, base frame)], ...]``; ``timestamp_s`` is the controller's own clock (ticks x period).

Fault specs on the command line use the same names: ``--fault protective_stop@2.5``.
"""

from __future__ import annotations

import json
import socket
import threading
import time

from .acceptor import Acceptor

DEFAULT_PORT = 30200


def apply_fault(emu, cmd: str, args: dict) -> dict:
    """Run one control command on a running emulator (``emu``: URControllerEmulator)."""
    c, f = emu.ctrl, emu.faults
    if cmd == "status":
        st = c.status()
        st["rtde_connections"] = emu.rtde.stats()
        st["faults"] = {"latency_s": f.latency_s, "drop_rate": f.drop_rate,
                        "input_latency_s": f.input_latency_s,
                        "stalled": time.monotonic_ns() < f.stall_until_ns}
        return st
    if cmd == "protective_stop":
        c.protective_stop(str(args.get("reason", "injected by the fault port")))
    elif cmd == "emergency_stop":
        c.emergency_stop(str(args.get("reason", "injected by the fault port")))
    elif cmd == "release_emergency_stop":
        c.release_emergency_stop()
    elif cmd == "reset":
        f.stall_until_ns = f.refuse_until_ns = 0
        f.latency_s = f.drop_rate = f.input_latency_s = 0.0
        with emu.rtde.lock:
            for conn in emu.rtde.conns:
                conn.delayed.clear()
        c.reset()
    elif cmd == "stop_program":
        c.stop_program(str(args.get("reason", "stopped on the pendant (fault port)")))
    elif cmd == "drop_connections":
        refuse_s = float(args.get("refuse_s", 0.0))
        f.refuse_until_ns = time.monotonic_ns() + int(refuse_s * 1e9)
        n = emu.drop_connections()
        c.event(f"fault: dropped {n} connections, refusing new ones for {refuse_s:g} s")
        return {"dropped": n}
    elif cmd == "stall":
        seconds = float(args.get("seconds", 1.0))
        f.stall_until_ns = time.monotonic_ns() + int(seconds * 1e9)
        c.event(f"fault: data packages stalled for {seconds:g} s")
    elif cmd == "set_latency":
        f.latency_s = max(0.0, float(args.get("seconds", 0.0)))
        c.event(f"fault: data package latency {f.latency_s * 1e3:g} ms")
    elif cmd == "set_drop_rate":
        f.drop_rate = min(max(float(args.get("rate", 0.0)), 0.0), 1.0)
        c.event(f"fault: data package drop rate {f.drop_rate:g}")
    elif cmd == "set_input_latency":
        f.input_latency_s = max(0.0, float(args.get("seconds", 0.0)))
        c.event(f"fault: command latency {f.input_latency_s * 1e3:g} ms")
    elif cmd == "apply_log":
        with c.lock:
            log = list(c.apply_log)
            if args.get("clear"):
                c.apply_log.clear()
        return {"log": log}
    elif cmd == "motion_log":
        since_ns = int(args.get("since_ns", 0))
        with c.lock:
            rows = [r for r in c.motion_log if r[0] > since_ns]
        return {"rows": [[t_ns, ts, m, list(qd), list(v)] for t_ns, ts, m, qd, v in rows],
                "period_s": c.dt}
    else:
        raise ValueError(f"unknown command {cmd!r}")
    return {}


class FaultPort:
    def __init__(self, emu, address: str, port: int = DEFAULT_PORT):
        self.emu = emu
        self._acceptor = Acceptor(address, port, "fault", self._connected)

    def start(self) -> None:
        self._acceptor.start()

    def _connected(self, sock: socket.socket, peer) -> None:
        threading.Thread(target=self._serve, args=(sock,), name="fault-conn", daemon=True).start()

    def _serve(self, sock: socket.socket) -> None:
        with sock:
            f = sock.makefile("rwb")
            for line in f:
                try:
                    req = json.loads(line)
                    if not isinstance(req, dict) or "cmd" not in req:
                        raise ValueError('expected a JSON object with "cmd"')
                    out = {"ok": True, **apply_fault(self.emu, str(req["cmd"]), req)}
                except Exception as exc:  # one bad request never takes the emulator down
                    out = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
                try:
                    f.write(json.dumps(out).encode() + b"\n")
                    f.flush()
                except OSError:
                    return

    def close(self) -> None:
        self._acceptor.close()


class FaultClient:
    """A small blocking client of the fault port (tests, benchmarks, ops)."""

    def __init__(self, address: str, port: int = DEFAULT_PORT, timeout_s: float = 5.0):
        self.sock = socket.create_connection((address, port), timeout=timeout_s)
        self.file = self.sock.makefile("rwb")

    def call(self, cmd: str, **args) -> dict:
        self.file.write(json.dumps({"cmd": cmd, **args}).encode() + b"\n")
        self.file.flush()
        line = self.file.readline()
        if not line:
            raise ConnectionError("ur emulator closed the fault port")
        out = json.loads(line)
        if not out.get("ok"):
            raise RuntimeError(f"ur emulator: {cmd}: {out.get('error')}")
        return out

    def close(self) -> None:
        try:
            self.file.close()
            self.sock.close()
        except OSError:
            pass

    def __enter__(self) -> "FaultClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
