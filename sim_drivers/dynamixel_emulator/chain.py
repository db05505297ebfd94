"""A daisy chain of emulated servos on one half-duplex bus: instruction dispatch, reply
scheduling (wire time at the bus baud rate, Return Delay Time) and fault injection.

No I/O here: :meth:`Chain.receive` takes the bytes the host wrote and the host's baud rate and
returns the replies as ``(send_at_s, bytes)``, ``send_at_s`` being when the last byte of the
status packet would have arrived on a real bus; the pty layer writes them when due.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field

from vsd.drivers.dynamixel_control_table import MODELS
from vsd.sim_drivers.dynamixel_emulator.protocol import (
    BROADCAST_ID, ERR_CRC, ERR_DATA_LENGTH, ERR_DATA_RANGE, ERR_INSTRUCTION, ERR_NONE, INST_ACTION, INST_BULK_READ,
    INST_BULK_WRITE, INST_CLEAR, INST_FACTORY_RESET, INST_PING, INST_READ, INST_REBOOT,
    INST_REG_WRITE, INST_SYNC_READ, INST_SYNC_WRITE, INST_WRITE, BadPacket, StreamParser,
    build_status, u16,
)
from vsd.sim_drivers.dynamixel_emulator.servo import Servo

BITS_PER_BYTE = 10  # 8N1


@dataclass
class Faults:
    """Reply faults for one servo.  Rates are probabilities per reply; counts are consumed first."""

    no_reply_rate: float = 0.0
    no_reply_count: int = 0
    corrupt_rate: float = 0.0
    corrupt_count: int = 0
    slow_reply_s: float = 0.0
    #: replies preceded by a copy of this servo's previous status packet (a late reply still in
    #: the adapter's buffer, or an echo): the host must check each reply's ID, length, instruction
    stale_count: int = 0
    #: apply the faults only to replies to this instruction (e.g. 0x82 Sync Read); 0: to all
    instruction: int = 0

    def active(self) -> bool:
        return bool(self.no_reply_rate or self.no_reply_count or self.corrupt_rate or self.corrupt_count
                    or self.slow_reply_s or self.stale_count)


@dataclass
class Counters:
    packets: int = 0
    crc_errors: int = 0
    stuffing_errors: int = 0
    baud_mismatch_bytes: int = 0
    replies: int = 0
    dropped_replies: int = 0
    corrupted_replies: int = 0
    stale_replies: int = 0
    by_instruction: dict = field(default_factory=dict)


class Chain:
    """Servos by ID.  ``seed`` drives the random fault draws (deterministic runs)."""

    def __init__(self, ids, model: str = "XM430-W350", now_s: float = 0.0, seed: int = 0,
                 **servo_kwargs):
        try:
            m = MODELS[model]
        except KeyError:
            raise ValueError(f"unknown model {model!r} (known: {', '.join(MODELS)})") from None
        self.servos: list[Servo] = [Servo(m, i, now_s, **servo_kwargs) for i in ids]
        self.faults: dict[int, Faults] = {}
        self.counters = Counters()
        self.rng = random.Random(seed)
        self.parsers: dict[int, StreamParser] = {}
        self.last_rx_end_s = now_s
        self.last_reply: dict[int, bytes] = {}  # per servo ID, for the stale-reply fault

    # ------------------------------------------------------------------ lookup
    def servo(self, dxl_id: int) -> Servo | None:
        for s in self.servos:
            if s.dxl_id == dxl_id:
                return s
        return None

    def _listening(self, baud: int, now_s: float) -> list[Servo]:
        return [s for s in self.servos if s.baud_bps == baud and now_s >= s.booting_until_s]

    def fault_for(self, dxl_id: int) -> Faults:
        return self.faults.get(dxl_id) or self.faults.get(-1) or Faults()

    # ------------------------------------------------------------------ bus
    def step(self, now_s: float) -> None:
        for s in self.servos:
            s.step(now_s)

    def receive(self, data: bytes, host_baud: int, now_s: float) -> list[tuple[float, bytes]]:
        """Bytes written by the host at ``host_baud`` -> scheduled replies ``(send_at_s, bytes)``.

        Every baud rate has its own receiver: a servo only understands bytes sent at its baud.
        Bytes at a rate no servo listens at are line noise and are counted.
        """
        self.step(now_s)
        bauds = {s.baud_bps for s in self.servos}
        if host_baud not in bauds:
            self.counters.baud_mismatch_bytes += len(data)
            return []
        parser = self.parsers.setdefault(host_baud, StreamParser())
        byte_s = BITS_PER_BYTE / host_baud
        # the instruction is fully on the wire len*byte_s after the host wrote it
        t = max(now_s, self.last_rx_end_s) + len(data) * byte_s
        self.last_rx_end_s = t
        replies: list[tuple[float, bytes]] = []
        for pkt in parser.feed(data):
            for delay_s, reply in self._handle(pkt, host_baud, now_s):
                # a status starts after the previous one ended plus this servo's delay, and the
                # host has it when its last byte arrived: it is sent at that instant, whole
                start = max(t, replies[-1][0] if replies else t) + delay_s
                replies.append((start + len(reply) * byte_s, reply))
        return replies

    def _handle(self, pkt, baud: int, now_s: float) -> list[tuple[float, bytes]]:
        """A parsed packet -> [(delay after the previous reply, bytes)] from servos at ``baud``."""
        c = self.counters
        servos = self._listening(baud, now_s)
        if isinstance(pkt, BadPacket):
            if pkt.reason == "stuffing":
                c.stuffing_errors += 1
                return []  # a strict receiver re-syncs on the bare header: nothing executes
            c.crc_errors += 1
            target = next((s for s in servos if s.dxl_id == pkt.dxl_id), None)
            if target is None or pkt.dxl_id == BROADCAST_ID or target.status_return_level < 2:
                return []
            return self._reply(target, ERR_CRC)
        c.packets += 1
        c.by_instruction[pkt.instruction] = c.by_instruction.get(pkt.instruction, 0) + 1
        inst, p, pid = pkt.instruction, pkt.params, pkt.dxl_id
        broadcast = pid == BROADCAST_ID
        targets = servos if broadcast else [s for s in servos if s.dxl_id == pid]

        if inst in (INST_SYNC_READ, INST_SYNC_WRITE, INST_BULK_READ, INST_BULK_WRITE):
            if not broadcast:
                return [] if not targets else self._reply(targets[0], ERR_INSTRUCTION)
            return self._group(inst, p, servos, now_s)
        if not targets:
            return []
        for s in targets:
            s.touch(now_s)
        if inst == INST_PING:
            out = []
            for s in sorted(targets, key=lambda s: s.dxl_id):
                info = s.mem[0:2] + s.mem[6:7]
                out += self._reply(s, ERR_NONE, info, level=0)
            return out
        s = targets[0]
        if inst == INST_READ:
            if broadcast or len(p) != 4:
                return [] if broadcast else self._reply(s, ERR_DATA_LENGTH, level=1)
            err, data = s.read(u16(p, 0), u16(p, 2))
            return self._reply(s, err, data, level=1)
        if inst in (INST_WRITE, INST_REG_WRITE):
            if len(p) < 3:
                return [] if broadcast else self._reply(s, ERR_DATA_LENGTH)
            addr, data = u16(p, 0), p[2:]
            out = []
            for t in targets:
                err = t.write(addr, data) if inst == INST_WRITE else t.reg_write(addr, data)
                if not broadcast:
                    out += self._reply(t, err)
            return out
        if inst == INST_ACTION:
            for t in targets:
                t.action()
            return []  # Action never returns a status packet (the SDK does not wait for one)
        if inst == INST_REBOOT:
            out = [] if broadcast else self._reply(s, ERR_NONE)
            for t in targets:
                t.reboot(now_s)
            return out
        if inst == INST_FACTORY_RESET:
            if len(p) != 1:
                return [] if broadcast else self._reply(s, ERR_DATA_LENGTH)
            # the status packet goes out before the reset takes effect (old baud, old ID)
            out = [] if broadcast else self._reply(s, s.check_factory_reset(p[0]))
            for t in targets:
                t.factory_reset(p[0], now_s)
            return out
        if inst == INST_CLEAR:
            if p != bytes([0x01, 0x44, 0x58, 0x4C, 0x22]):
                err = ERR_DATA_LENGTH if len(p) != 5 else ERR_DATA_RANGE
                return [] if broadcast else self._reply(s, err)
            out = []
            for t in targets:
                err = t.clear_multi_turn()
                if not broadcast:
                    out += self._reply(t, err)
            return out
        return [] if broadcast else self._reply(s, ERR_INSTRUCTION)

    def _group(self, inst: int, p: bytes, servos: list[Servo], now_s: float):
        by_id = {s.dxl_id: s for s in servos}
        out: list[tuple[float, bytes]] = []
        if inst in (INST_SYNC_READ, INST_SYNC_WRITE):
            if len(p) < 4:
                return []
            addr, n = u16(p, 0), u16(p, 2)
            if inst == INST_SYNC_READ:
                for dxl_id in p[4:]:
                    s = by_id.get(dxl_id)
                    if s is None:
                        continue  # an absent servo stays silent; the host times out on it
                    s.touch(now_s)
                    err, data = s.read(addr, n)
                    out += self._reply(s, err, data, level=1, inst=inst)
                return out
            body = p[4:]
            if n == 0 or len(body) % (n + 1):
                return []
            for k in range(0, len(body), n + 1):
                s = by_id.get(body[k])
                if s is not None:
                    s.touch(now_s)
                    s.write(addr, body[k + 1:k + 1 + n])
            return []
        # bulk
        if inst == INST_BULK_READ:
            if len(p) % 5:
                return []
            for k in range(0, len(p), 5):
                s = by_id.get(p[k])
                if s is None:
                    continue
                s.touch(now_s)
                err, data = s.read(u16(p, k + 1), u16(p, k + 3))
                out += self._reply(s, err, data, level=1)
            return out
        k = 0
        while k + 5 <= len(p):
            dxl_id, addr, n = p[k], u16(p, k + 1), u16(p, k + 3)
            data = p[k + 5:k + 5 + n]
            k += 5 + n
            s = by_id.get(dxl_id)
            if s is not None and len(data) == n:
                s.touch(now_s)
                s.write(addr, data)
        return []

    def _reply(self, s: Servo, err: int, params: bytes = b"", level: int = 2, inst: int | None = None):
        """The status packet of ``s`` if its Status Return Level allows, with faults applied.

        ``level``: 0 ping (always answered), 1 read, 2 everything else; ``inst``: the request's
        instruction where a fault may be limited to it (``Faults.instruction``).
        """
        if s.status_return_level < level:
            return []
        f = self.fault_for(s.dxl_id)
        if f.instruction and inst != f.instruction:
            f = Faults()
        c = self.counters
        if f.no_reply_count > 0 or (f.no_reply_rate and self.rng.random() < f.no_reply_rate):
            if f.no_reply_count > 0:
                f.no_reply_count -= 1
            c.dropped_replies += 1
            return []
        pkt = bytearray(build_status(s.dxl_id, s.error_byte(err), params))
        if f.corrupt_count > 0 or (f.corrupt_rate and self.rng.random() < f.corrupt_rate):
            if f.corrupt_count > 0:
                f.corrupt_count -= 1
            # damage a payload byte (or the CRC of an empty status): the CRC check must catch it
            i = self.rng.randrange(8, len(pkt))
            pkt[i] ^= 1 << self.rng.randrange(8)
            c.corrupted_replies += 1
        c.replies += 1
        out = [(s.return_delay_s + f.slow_reply_s, bytes(pkt))]
        previous = self.last_reply.get(s.dxl_id)
        self.last_reply[s.dxl_id] = bytes(pkt)
        if f.stale_count > 0 and previous is not None:
            f.stale_count -= 1
            c.stale_replies += 1
            out.insert(0, (s.return_delay_s + f.slow_reply_s, previous))
        return out

