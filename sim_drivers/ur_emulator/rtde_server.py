"""RTDE server (TCP 30004, protocol v2) of the emulated controller.

Per connection: a reader thread parses packages (``uint16 size`` including the 3-byte header,
``uint8 type``, payload; big-endian) and answers each setup request with exactly one reply
(ur_rtde reads exactly one package per request, so nothing is sent unsolicited before the
``S`` reply).  Input recipes are numbered 1, 2, 3... as they arrive; one output recipe per
connection, streamed by the controller's tick thread through :meth:`RTDEServer.stream` at the
recipe's frequency (the base rate divided by an integer).

Data-package faults live here: ``stall_until_ns`` (nothing is sent), ``latency_s`` (every
package is held back that long), ``drop_rate`` (each package is skipped with that probability,
seeded), ``input_latency_s`` (received commands are applied that much later).  A client that
does not read fast enough loses packages (never blocks the tick thread), as on a real
controller.
"""

from __future__ import annotations

import collections
import fcntl
import random
import socket
import struct
import sys
import termios
import threading
import time

from .acceptor import Acceptor
from .controller import Controller
from .rtde_types import TYPE_CODES, input_type, output_type, register_of, struct_format

T_PROTOCOL_VERSION = ord("V")
T_URCONTROL_VERSION = ord("v")
T_TEXT_MESSAGE = ord("M")
T_DATA_PACKAGE = ord("U")
T_SETUP_OUTPUTS = ord("O")
T_SETUP_INPUTS = ord("I")
T_START = ord("S")
T_PAUSE = ord("P")

_HEADER = struct.Struct(">HB")
_SO_TIMESTAMPNS = 35  # Linux SO_TIMESTAMPNS == SCM_TIMESTAMPNS (not exported by the socket module)
_STAMP = struct.Struct("qq")  # struct timespec


def package(ptype: int, payload: bytes) -> bytes:
    return _HEADER.pack(len(payload) + 3, ptype) + payload


class _OutputRecipe:
    def __init__(self, rid: int, names: list[str], types: list[str], getters, decimation: int):
        self.rid = rid
        self.names = names
        self.struct = struct.Struct(struct_format(types))
        self.getters = getters
        self.decimation = decimation
        self.next_tick = 0

    def encode(self) -> bytes:
        values = []
        for g in self.getters:
            values.extend(g())
        return package(T_DATA_PACKAGE, bytes([self.rid]) + self.struct.pack(*values))


class _InputRecipe:
    def __init__(self, rid: int, names: list[str], types: list[str]):
        self.rid = rid
        self.names = names
        self.struct = struct.Struct(struct_format(types))
        # (name, register kind or None, index, number of values), parsed once per recipe
        self.fields = [(n, *(register_of(n) or (None, None, None))[1:], TYPE_CODES[t][1])
                       for n, t in zip(names, types)]


class Faults:
    """Data-package faults shared by every RTDE connection (set by the control port)."""

    def __init__(self, seed: int = 0):
        self.stall_until_ns = 0
        self.latency_s = 0.0
        self.drop_rate = 0.0
        self.input_latency_s = 0.0
        self.refuse_until_ns = 0
        self.rng = random.Random(seed)


class RTDEConnection:
    def __init__(self, server: "RTDEServer", sock: socket.socket, peer):
        self.server = server
        self.sock = sock
        self.peer = peer
        self.output: _OutputRecipe | None = None
        self.inputs: dict[int, _InputRecipe] = {}
        self.claimed: set[str] = set()
        self.started = False
        self.send_lock = threading.Lock()
        self.pending = b""  # bytes of a partially sent data package
        self.delayed: collections.deque = collections.deque()  # (due_ns, bytes) under latency
        self.closed = False
        self.sent = 0
        self.dropped = 0
        self.last_send_ns = 0
        self.max_gap_ns = 0  # longest interval between two data packages sent
        self.gaps_over_10ms = 0

    # -- sending ---------------------------------------------------------------------
    def reply(self, data: bytes) -> None:
        with self.send_lock:
            self._flush_pending(blocking=True)
            self.sock.sendall(data)

    def _flush_pending(self, blocking: bool) -> bool:
        while self.pending:
            try:
                if blocking:
                    self.sock.sendall(self.pending)
                    self.pending = b""
                else:
                    n = self.sock.send(self.pending, socket.MSG_DONTWAIT)
                    self.pending = self.pending[n:]
            except BlockingIOError:
                return False
        return True

    def send_data(self, data: bytes) -> None:
        """Non-blocking: a package that does not fit the socket buffer is dropped."""
        with self.send_lock:
            try:
                if not self._flush_pending(blocking=False):
                    self.dropped += 1
                    return
                n = self.sock.send(data, socket.MSG_DONTWAIT)
                if n < len(data):
                    self.pending = data[n:]
                self.sent += 1
                now = time.monotonic_ns()
                if self.last_send_ns:
                    gap = now - self.last_send_ns
                    self.max_gap_ns = max(self.max_gap_ns, gap)
                    self.gaps_over_10ms += gap > 10_000_000
                self.last_send_ns = now
            except BlockingIOError:
                self.dropped += 1
            except OSError:
                self.close()

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self.started = False
        try:
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        try:
            self.sock.close()
        except OSError:
            pass
        self.server.forget(self)

    # -- receiving --------------------------------------------------------------------
    def run(self) -> None:
        from .emulator import set_fifo

        set_fifo(self.server.rt_priority)
        buf = b""
        try:
            stamped = True
            try:  # the kernel's receive time of each segment (CLOCK_REALTIME)
                self.sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
            except OSError:
                stamped = False
            while not self.closed:
                chunk, ancillary, _, _ = self.sock.recvmsg(65536, socket.CMSG_SPACE(_STAMP.size) if stamped else 0)
                if not chunk:
                    break
                read_ns = recv_ns = time.monotonic_ns()
                for level, kind, data in ancillary:
                    if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(data) >= _STAMP.size:
                        sec, nsec = _STAMP.unpack_from(data)
                        # the newest segment's arrival, on CLOCK_MONOTONIC (never after the read)
                        recv_ns = min(read_ns, sec * 1_000_000_000 + nsec - (time.time_ns() - time.monotonic_ns()))
                buf += chunk
                while len(buf) >= 3:
                    size, ptype = _HEADER.unpack_from(buf)
                    if size < 3:
                        raise ValueError(f"bad package size {size}")
                    if len(buf) < size:
                        break
                    payload, buf = buf[3:size], buf[size:]
                    self.handle(ptype, payload, recv_ns, read_ns)
        except ConnectionResetError:
            pass  # the client went away: nothing to report
        except (OSError, ValueError, struct.error) as exc:
            if not self.closed:
                print(f"ur-emulator: RTDE {self.peer}: {exc}", file=sys.stderr, flush=True)
        finally:
            self.close()

    def handle(self, ptype: int, payload: bytes, recv_ns: int, read_ns: int | None = None) -> None:
        ctrl = self.server.ctrl
        if ptype == T_DATA_PACKAGE:
            rid = payload[0]
            recipe = self.inputs.get(rid)
            if recipe is None:
                return  # a real controller ignores data for unknown recipes
            values = recipe.struct.unpack_from(payload, 1)
            delay = self.server.faults.input_latency_s
            if delay > 0.0:
                wait = recv_ns + int(delay * 1e9) - time.monotonic_ns()
                if wait > 0:
                    time.sleep(wait * 1e-9)
            ctrl.write_inputs(recipe.fields, values, recv_ns, read_ns)
        elif ptype == T_PROTOCOL_VERSION:
            (version,) = struct.unpack_from(">H", payload)
            self.reply(package(T_PROTOCOL_VERSION, bytes([1 if version == 2 else 0])))
        elif ptype == T_URCONTROL_VERSION:
            v = ctrl.version
            self.reply(package(T_URCONTROL_VERSION, struct.pack(">IIII", v.major, v.minor, v.bugfix, v.build)))
        elif ptype == T_SETUP_OUTPUTS:
            (freq,) = struct.unpack_from(">d", payload)
            names = [n for n in payload[8:].decode("ascii", "replace").split(",") if n]
            self.reply(package(T_SETUP_OUTPUTS, self._setup_outputs(freq, names)))
        elif ptype == T_SETUP_INPUTS:
            names = [n for n in payload.decode("ascii", "replace").split(",") if n]
            self.reply(package(T_SETUP_INPUTS, self._setup_inputs(names)))
        elif ptype == T_START:
            ok = self.output is not None or bool(self.inputs)
            self.reply(package(T_START, bytes([1 if ok else 0])))
            if self.output is not None:
                self.output.next_tick = ctrl.ticks
            self.started = ok
        elif ptype == T_PAUSE:
            self.started = False
            self.reply(package(T_PAUSE, bytes([1])))
        elif ptype == T_TEXT_MESSAGE:
            pass  # client log messages: nothing to do
        else:
            print(f"ur-emulator: RTDE {self.peer}: unknown package type {ptype}", file=sys.stderr, flush=True)

    def _setup_outputs(self, freq: float, names: list[str]) -> bytes:
        ctrl = self.server.ctrl
        version = (ctrl.version.major, ctrl.version.minor)
        types = [output_type(n, version) or "NOT_FOUND" for n in names]
        if "NOT_FOUND" in types or not names or not (0.0 < freq <= ctrl.rate_hz):
            self.output = None
            return bytes([0]) + ",".join(types).encode()
        decimation = max(1, int(round(ctrl.rate_hz / freq)))
        getters = [ctrl.output_getter(n) for n in names]
        self.output = _OutputRecipe(1, names, types, getters, decimation)
        return bytes([1]) + ",".join(types).encode()

    def _setup_inputs(self, names: list[str]) -> bytes:
        types = []
        for n in names:
            t = input_type(n)
            if t is None:
                types.append("NOT_FOUND")
            elif self.server.claimed_by_other(self, n):
                types.append("IN_USE")
            else:
                types.append(t)
        if not names or any(t in ("NOT_FOUND", "IN_USE") for t in types):
            return bytes([0]) + ",".join(types).encode()
        rid = len(self.inputs) + 1
        self.inputs[rid] = _InputRecipe(rid, names, types)
        self.claimed.update(names)
        return bytes([rid]) + ",".join(types).encode()


class RTDEServer:
    def __init__(self, ctrl: Controller, address: str, port: int = 30004, faults: Faults | None = None,
                 rt_priority: int = 0):
        self.ctrl = ctrl
        self.rt_priority = rt_priority
        self.faults = faults or Faults()
        self.conns: list[RTDEConnection] = []
        self.lock = threading.Lock()
        self._acceptor = Acceptor(address, port, "rtde", self._connected, lambda: self.faults.refuse_until_ns)

    def start(self) -> None:
        self._acceptor.start()

    def _connected(self, sock: socket.socket, peer) -> None:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn = RTDEConnection(self, sock, peer)
        with self.lock:
            self.conns.append(conn)
        threading.Thread(target=conn.run, name=f"rtde-{peer[1]}", daemon=True).start()

    def forget(self, conn: RTDEConnection) -> None:
        with self.lock:
            if conn in self.conns:
                self.conns.remove(conn)

    def claimed_by_other(self, conn: RTDEConnection, name: str) -> bool:
        with self.lock:
            return any(name in c.claimed for c in self.conns if c is not conn and not c.closed)

    def unread_input_bytes(self) -> int:
        """Bytes received from input-recipe clients that their reader threads have not read yet."""
        with self.lock:
            socks = [c.sock for c in self.conns if c.inputs and not c.closed]
        total = 0
        for sock in socks:
            try:
                total += struct.unpack("i", fcntl.ioctl(sock, termios.FIONREAD, b"\0\0\0\0"))[0]
            except OSError:
                pass
        return total

    def drop_all(self) -> int:
        with self.lock:
            conns = list(self.conns)
        for c in conns:
            c.close()
        return len(conns)

    def stream(self) -> None:
        """Called by the tick thread after each control cycle (the controller lock is free)."""
        f = self.faults
        now = time.monotonic_ns()
        with self.lock:
            conns = [c for c in self.conns if c.started and c.output is not None]
        ticks = self.ctrl.ticks
        for c in conns:
            rec = c.output
            if ticks < rec.next_tick:
                continue
            # the next package one recipe period after this one: never closer together than
            # the recipe's frequency, even after a late wake-up of the tick thread
            rec.next_tick = ticks + rec.decimation
            with self.ctrl.lock:
                data = rec.encode()
            if now < f.stall_until_ns:
                c.dropped += 1
                continue
            if f.drop_rate > 0.0 and f.rng.random() < f.drop_rate:
                c.dropped += 1
                continue
            if f.latency_s > 0.0 or c.delayed:
                c.delayed.append((now + int(f.latency_s * 1e9), data))
            else:
                c.send_data(data)
        for c in conns:
            while c.delayed and c.delayed[0][0] <= now:
                c.send_data(c.delayed.popleft()[1])

    def stats(self) -> list[dict]:
        with self.lock:
            return [{"peer": list(c.peer), "started": c.started, "sent": c.sent, "dropped": c.dropped,
                     "max_gap_ms": c.max_gap_ns * 1e-6, "gaps_over_10ms": c.gaps_over_10ms,
                     "inputs": len(c.inputs),
                     "output_fields": len(c.output.names) if c.output else 0} for c in self.conns]

    def close(self) -> None:
        self._acceptor.close()
        self.drop_all()


__all__ = ["RTDEServer", "Faults", "TYPE_CODES"]
