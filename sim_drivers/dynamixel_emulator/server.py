"""The emulated servo chain behind a pseudo-terminal, plus its control socket.

The pty slave is what the host opens (``PATH`` is a symlink to it, like
``/dev/serial/by-id/...`` for a USB adapter).  The host's baud rate is read from the pty's
termios on every read (a pty shares one termios between master and slave), so a host at the
wrong baud rate gets no answer, exactly as on a real bus.

Control interface: a Unix stream socket (default ``PATH + ".ctl"``), one JSON object per
line in, one per line out.  Operations (``op``): ``ping``, ``status``, ``read`` (id, address,
length), ``poke`` (id, name, value: set a register bypassing the checks, for test set-up),
``hardware_error`` (id, bits, sticky), ``condition`` (id, temperature_c / input_voltage_v),
``faults`` (id or null for all; no_reply_rate, no_reply_count, corrupt_rate, corrupt_count,
slow_reply_ms, stale_count; instruction: only replies to it, e.g. 130 Sync Read), ``clear_faults``, ``quit``; and for fault-injection soaks: ``motion`` (since_s:
the servos' motion sampled every ``STEP_S`` on the emulator's CLOCK_MONOTONIC, rows
``[t_s, [[id, goal_velocity, velocity, torque, hardware_error, bus_watchdog], ...]]`` in velocity
units), ``trip_watchdog`` (id or null for all: as if the host had been silent longer than the
Bus Watchdog), ``close_bus`` (the pty hangs up, like an unplugged adapter: the host gets EIO)
and ``reopen_bus`` (a new pty behind the same link).  See :mod:`.control` for a client.
"""

from __future__ import annotations

import collections
import json
import os
import select
import socket
import termios
import time
import tty

from vsd.sim_drivers.dynamixel_emulator.chain import Chain, Faults

_SPEEDS = {getattr(termios, n): int(n[1:]) for n in dir(termios)
           if n.startswith("B") and n[1:].isdigit()}
STEP_S = 0.002  # physics and watchdog tick when the bus is idle
#: motion rows encoded per turn of the serve loop: a soak's motion request (seconds of rows) once
#: kept the bus unserved for ~100 ms while it was encoded, and the driver saw a silent servo
MOTION_ROWS_PER_TURN = 100
SPIN_S = 0.0015  # replies due sooner than this are sent by busy-waiting


def make_realtime(priority: int) -> str | None:
    """SCHED_FIFO for the emulator process (it stands in for hardware, which is never late on a
    loaded PC); returns a warning when not permitted."""
    if priority <= 0:
        return None
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        return f"cannot use SCHED_FIFO {priority} ({exc}); running SCHED_OTHER"
    return None


class PtyEmulator:
    """Owns the pty, the symlink and the control socket; :meth:`serve` runs until stopped."""

    def __init__(self, chain: Chain, link: str, control_path: str | None = None, log=None,
                 trace: bool = False):
        """``trace``: log every chunk the host wrote and every status packet sent (hex) with
        ``log`` (a callable taking one line)."""
        self.trace = trace
        self.chain = chain
        self.link = os.path.abspath(link)
        self.control_path = control_path if control_path is not None else self.link + ".ctl"
        self.log = log or (lambda msg: None)
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.slave_name = os.ttyname(self.slave)
        self._make_link()
        self.ctl = None
        if self.control_path:
            if os.path.exists(self.control_path):
                os.unlink(self.control_path)
            self.ctl = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            self.ctl.bind(self.control_path)
            self.ctl.listen(4)
        self.clients: dict[socket.socket, bytearray] = {}
        #: replies still being encoded, per client, in request order (iterators of bytes)
        self.outbox: dict[socket.socket, collections.deque] = {}
        self.unsent: dict[socket.socket, bytearray] = {}  # encoded, not yet taken by the client
        self.pending: list[tuple[float, bytes]] = []
        self.running = True
        self.motion_log: collections.deque = collections.deque(maxlen=10000)  # 20 s at STEP_S
        self._motion_next_s = 0.0

    def _make_link(self) -> None:
        if os.path.islink(self.link):
            os.unlink(self.link)  # a stale link from an earlier run
        elif os.path.exists(self.link):
            raise FileExistsError(f"{self.link} exists and is not a symlink; refusing to replace it")
        os.symlink(self.slave_name, self.link)

    def host_baud(self) -> int:
        if self.master is None:  # bus closed (close_bus)
            return 0
        attrs = termios.tcgetattr(self.master)
        return _SPEEDS.get(attrs[5], 0)

    def close(self) -> None:
        for c in list(self.clients):
            c.close()
        if self.ctl is not None:
            self.ctl.close()
            try:
                os.unlink(self.control_path)
            except FileNotFoundError:
                pass
        try:
            if os.path.islink(self.link) and os.readlink(self.link) == self.slave_name:
                os.unlink(self.link)
        except OSError:
            pass
        self._close_pty()

    def _close_pty(self) -> None:
        if self.master is not None:
            os.close(self.master)
            os.close(self.slave)
        self.master = self.slave = None
        self.pending.clear()

    def _record_motion(self, now: float) -> None:
        if now < self._motion_next_s:
            return
        self._motion_next_s = now + STEP_S
        self.motion_log.append((now, [(s.dxl_id, s.value("Goal Velocity"), s.vel, int(s.torque),
                                       s.hardware_error, s.mem[98]) for s in self.chain.servos]))

    # ------------------------------------------------------------------ loop
    def serve(self, until_s: float | None = None) -> None:
        while self.running and (until_s is None or time.monotonic() < until_s):
            now = time.monotonic()
            # a reply piece to encode: no wait; bytes a client has not taken yet: wake when it does
            timeout = 0.0 if any(not self.unsent.get(c) for c in self.outbox) else STEP_S
            wlist = [c for c, b in self.unsent.items() if b]
            if self.pending:
                timeout = max(0.0, min(timeout, self.pending[0][0] - now))
            rlist = ([self.master] if self.master is not None else []) + ([self.ctl] if self.ctl else []) \
                + list(self.clients)
            ready, _, _ = select.select(rlist, wlist, [], timeout)
            now = time.monotonic()
            for r in ready:
                if r == self.master:
                    self._on_bus(now)
                elif r == self.ctl:
                    conn, _ = self.ctl.accept()
                    self.clients[conn] = bytearray()
                else:
                    self._on_client(r)
            now = time.monotonic()
            self._flush(now)
            self.chain.step(now)
            self._record_motion(now)
            self._send_some()

    def _send_some(self) -> None:
        """One piece of each client's reply in progress (the bus is served between pieces),
        sent without blocking: a slow reader must not hold the bus either (unsent bytes wait)."""
        for conn in list(self.outbox):
            q = self.outbox[conn]
            unsent = self.unsent.setdefault(conn, bytearray())
            try:
                if not unsent and q:
                    piece = next(q[0], None)
                    if piece is None:
                        q.popleft()
                    else:
                        unsent += piece
                if unsent:
                    del unsent[:conn.send(unsent, socket.MSG_DONTWAIT)]
            except BlockingIOError:
                pass
            except OSError:
                q.clear()
                unsent.clear()
            if not q and not unsent:
                del self.outbox[conn]
                self.unsent.pop(conn, None)

    def _on_bus(self, now: float) -> None:
        try:
            data = os.read(self.master, 4096)
        except OSError:
            return
        if not data:
            return
        baud = self.host_baud()
        if self.trace:
            self.log(f"{now:.6f} host@{baud} -> {data.hex(' ')}")
        replies = self.chain.receive(data, baud, now)
        if replies:
            self.pending.extend(replies)
            self.pending.sort(key=lambda r: r[0])
            self._flush(time.monotonic())

    def _flush(self, now: float) -> None:
        while self.pending:
            due = self.pending[0][0]
            if due > now + SPIN_S:
                return
            # due within SPIN_S (wire time, Return Delay): wait on the clock rather than sleep, a
            # wake-up on a loaded machine can cost milliseconds and a real servo is never late
            while now < due:
                now = time.monotonic()
            _, data = self.pending.pop(0)
            os.write(self.master, data)
            if self.trace:
                self.log(f"{now:.6f} chain   <- {data.hex(' ')}")

    # ------------------------------------------------------------------ control
    def _on_client(self, conn: socket.socket) -> None:
        try:
            data = conn.recv(65536)
        except OSError:
            data = b""
        if not data:
            self.clients.pop(conn, None)
            self.outbox.pop(conn, None)
            self.unsent.pop(conn, None)
            conn.close()
            return
        buf = self.clients[conn]
        buf += data
        while b"\n" in buf:
            line, _, rest = bytes(buf).partition(b"\n")
            buf[:] = rest
            try:
                req = json.loads(line)
                if isinstance(req, dict) and req.get("op") == "motion":
                    # seconds of rows: encoded piecewise between bus turns (see _send_some)
                    self.outbox.setdefault(conn, collections.deque()).append(
                        self._motion_reply(float(req.get("since_s", 0.0))))
                    continue
                reply = self.handle_control(req)
            except Exception as exc:  # a bad request must never stop the bus
                reply = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
            data = (json.dumps(reply) + "\n").encode()
            if conn in self.outbox:  # behind a reply in progress: keep the order
                self.outbox[conn].append(iter((data,)))
            else:
                conn.sendall(data)

    def _motion_reply(self, since: float):
        """The ``motion`` reply as bytes pieces of MOTION_ROWS_PER_TURN rows: the rows newer than
        ``since`` (scanned from the newest; the log is in time order), snapshot now."""
        self.chain.step(time.monotonic())
        rows = []
        for t, servos in reversed(self.motion_log):
            if t <= since:
                break
            rows.append((t, servos))
        rows.reverse()
        yield b'{"ok": true, "rows": ['
        for k in range(0, len(rows), MOTION_ROWS_PER_TURN):
            chunk = json.dumps([[t, [list(x) for x in servos]] for t, servos in rows[k:k + MOTION_ROWS_PER_TURN]])
            yield (("," if k else "") + chunk[1:-1]).encode()
        yield b"]}\n"

    def handle_control(self, req: dict) -> dict:
        op = req.get("op")
        ch = self.chain
        now = time.monotonic()
        ch.step(now)

        def servo():
            s = ch.servo(int(req["id"]))
            if s is None:
                raise KeyError(f"no servo with id {req['id']}")
            return s

        if op == "ping":
            return {"ok": True, "link": self.link, "pty": self.slave_name}
        if op == "status":
            return {"ok": True, "host_baud": self.host_baud(), "counters": vars(ch.counters) | {
                "by_instruction": {str(k): v for k, v in ch.counters.by_instruction.items()}},
                "servos": [servo_status(s) for s in ch.servos]}
        if op == "read":
            s = servo()
            err, data = s.read(int(req["address"]), int(req["length"]))
            return {"ok": err == 0, "data": list(data)}
        if op == "poke":
            s = servo()
            if req["name"] == "position":  # the shaft angle itself (position units)
                s.pos = float(req["value"])
                s.refresh_present(now)
            else:
                s.set_value(req["name"], int(req["value"]))
            return {"ok": True}
        if op == "hardware_error":
            servo().inject_hardware_error(int(req["bits"]), bool(req.get("sticky", False)))
            return {"ok": True}
        if op == "clear_sticky":
            servo().clear_sticky()
            return {"ok": True}
        if op == "condition":
            s = servo()
            if "temperature_c" in req:
                s.temperature_c = float(req["temperature_c"])
            if "input_voltage_v" in req:
                s.input_voltage_v = float(req["input_voltage_v"])
            return {"ok": True}
        if op == "faults":
            key = -1 if req.get("id") is None else int(req["id"])
            ch.faults[key] = Faults(
                no_reply_rate=float(req.get("no_reply_rate", 0.0)),
                no_reply_count=int(req.get("no_reply_count", 0)),
                corrupt_rate=float(req.get("corrupt_rate", 0.0)),
                corrupt_count=int(req.get("corrupt_count", 0)),
                slow_reply_s=float(req.get("slow_reply_ms", 0.0)) / 1000.0,
                stale_count=int(req.get("stale_count", 0)),
                instruction=int(req.get("instruction", 0)))
            return {"ok": True}
        if op == "clear_faults":
            ch.faults.clear()
            return {"ok": True}
        if op == "motion":  # answered piecewise by _on_client; here for direct callers
            since = float(req.get("since_s", 0.0))
            return json.loads(b"".join(self._motion_reply(since)))
        if op == "trip_watchdog":
            for s in ([servo()] if req.get("id") is not None else ch.servos):
                s.mem[98] = 0xFF  # tripped: the servo stops, goals read-only until 98 is written 0
            return {"ok": True}
        if op == "close_bus":
            if self.master is not None:
                self._close_pty()
                self.log("control: bus closed (the host sees a hang-up)")
            return {"ok": True}
        if op == "reopen_bus":
            if self.master is None:
                self.master, self.slave = os.openpty()
                tty.setraw(self.slave)
                self.slave_name = os.ttyname(self.slave)
                self._make_link()
                self.log(f"control: bus reopened: {self.link} -> {self.slave_name}")
            return {"ok": True, "pty": self.slave_name}
        if op == "quit":
            self.running = False
            return {"ok": True}
        raise ValueError(f"unknown op {op!r}")


def servo_status(s) -> dict:
    return {
        "id": s.dxl_id, "model": s.model.name, "baud": s.baud_bps,
        "operating_mode": s.mem[11], "torque": s.torque, "hardware_error": s.hardware_error,
        "bus_watchdog": s.value("Bus Watchdog"), "goal_velocity": s.value("Goal Velocity"),
        "present_velocity": s.value("Present Velocity"), "present_position": s.value("Present Position"),
        "position_units": s.pos, "velocity_units": s.vel, "return_delay_time": s.mem[9],
        "status_return_level": s.mem[68], "profile_acceleration": s.value("Profile Acceleration"),
        "velocity_limit": s.value("Velocity Limit"),
    }
