"""Dynamixel Protocol 2.0 wire codec: CRC-16, byte stuffing, packet building and a stream parser.

Packet layout (e-manual ``protocol2.md``)::

    FF FF FD 00 | ID | LEN_L LEN_H | INST | [ERR] | PARAMS... | CRC_L CRC_H

LEN counts everything after itself (instruction, error byte for status packets, the
*stuffed* parameters, and the CRC).  Stuffing covers the region from the instruction to the
last parameter: every ``FF FF FD`` there is sent as ``FF FF FD FD``.  The CRC
(CRC-16/BUYPASS: poly 0x8005, init 0, no reflection, no final xor) is computed over the
stuffed packet from the first header byte to the last parameter.

Pure functions and one small parser object; no I/O.  Shared by the emulator (both
directions) and by the conformance tests.
"""

from __future__ import annotations

from dataclasses import dataclass

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
MAX_ID = 252
#: longest LEN we accept before calling a header garbage (SDK RXPACKET_MAX_LEN is 1024)
MAX_LEN = 1024

INST_PING = 0x01
INST_READ = 0x02
INST_WRITE = 0x03
INST_REG_WRITE = 0x04
INST_ACTION = 0x05
INST_FACTORY_RESET = 0x06
INST_REBOOT = 0x08
INST_CLEAR = 0x10
INST_STATUS = 0x55
INST_SYNC_READ = 0x82
INST_SYNC_WRITE = 0x83
INST_FAST_SYNC_READ = 0x8A
INST_BULK_READ = 0x92
INST_BULK_WRITE = 0x93
INST_FAST_BULK_READ = 0x9A

# Status error numbers (bits 0-6 of the error byte); bit 7 is the hardware Alert.
ERR_NONE = 0
ERR_RESULT_FAIL = 1
ERR_INSTRUCTION = 2
ERR_CRC = 3
ERR_DATA_RANGE = 4
ERR_DATA_LENGTH = 5
ERR_DATA_LIMIT = 6
ERR_ACCESS = 7
ALERT = 0x80


def _make_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_CRC_TABLE = _make_table()


def crc16(data: bytes | bytearray, crc: int = 0) -> int:
    """CRC-16/BUYPASS of ``data`` (the Dynamixel 2.0 CRC), continuing from ``crc``."""
    table = _CRC_TABLE
    for b in data:
        crc = ((crc << 8) ^ table[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def stuff(body: bytes | bytearray) -> bytes:
    """Byte-stuff the instruction..params region: each ``FF FF FD`` becomes ``FF FF FD FD``.

    The pattern is matched on the *unstuffed* stream, so ``FF FF FD FF FF FD`` becomes
    ``FF FF FD FD FF FF FD FD``.
    """
    out = bytearray()
    for b in body:
        out.append(b)
        if b == 0xFD and len(out) >= 3 and out[-2] == 0xFF and out[-3] == 0xFF:
            # the FF FF before must themselves be data (not a previously inserted FD): they are,
            # because an inserted byte is FD, never FF.
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes | bytearray) -> bytes:
    """Inverse of :func:`stuff`; raises ValueError on an unstuffed ``FF FF FD`` (a bare header)."""
    out = bytearray()
    i, n = 0, len(body)
    while i < n:
        b = body[i]
        out.append(b)
        if b == 0xFD and i >= 2 and body[i - 1] == 0xFF and body[i - 2] == 0xFF:
            if i + 1 < n and body[i + 1] == 0xFD:
                i += 2
                continue
            raise ValueError(f"unstuffed FF FF FD at body offset {i - 2}")
        i += 1
    return bytes(out)


def has_header_pattern(body: bytes | bytearray) -> bool:
    """True if ``FF FF FD`` occurs in ``body`` (it would need stuffing)."""
    return b"\xff\xff\xfd" in bytes(body)


def build_packet(dxl_id: int, instruction: int, params: bytes | bytearray = b"",
                 error: int | None = None) -> bytes:
    """A complete, stuffed, CRC'd packet.  ``error`` set -> a status packet (INST 0x55)."""
    body = bytes([instruction]) + (bytes([error]) if error is not None else b"") + bytes(params)
    body = stuff(body)
    length = len(body) + 2
    head = HEADER + bytes([dxl_id, length & 0xFF, length >> 8])
    pkt = head + body
    crc = crc16(pkt)
    return pkt + bytes([crc & 0xFF, crc >> 8])


def build_status(dxl_id: int, error: int, params: bytes | bytearray = b"") -> bytes:
    return build_packet(dxl_id, INST_STATUS, params, error=error)


@dataclass(frozen=True)
class Packet:
    """One received packet: ``params`` already unstuffed; ``raw`` the bytes as on the wire."""

    dxl_id: int
    instruction: int
    params: bytes
    raw: bytes
    error: int | None = None  # status packets only


@dataclass(frozen=True)
class BadPacket:
    """A framed packet that failed a check: ``reason`` is "crc" or "stuffing"."""

    dxl_id: int
    instruction: int
    reason: str
    raw: bytes


class StreamParser:
    """Finds packets in a byte stream (instruction packets by default, or status packets).

    ``feed(data)`` returns a list of :class:`Packet` and :class:`BadPacket`.  Bytes that are
    not part of a well-formed header are skipped and counted in ``skipped_bytes``.  A body
    containing an unstuffed ``FF FF FD`` is reported as BadPacket("stuffing") — a strict
    receiver cannot tell it from a new header, so it must not be executed.
    """

    def __init__(self, status: bool = False):
        self.buf = bytearray()
        self.status = status
        self.skipped_bytes = 0

    def reset(self) -> None:
        self.buf.clear()

    def feed(self, data: bytes) -> list:
        self.buf += data
        out: list = []
        buf = self.buf
        while True:
            idx = buf.find(HEADER)
            if idx < 0:
                # keep a possible partial header at the end
                keep = 0
                for k in (3, 2, 1):
                    if len(buf) >= k and bytes(buf[-k:]) == HEADER[:k]:
                        keep = k
                        break
                self.skipped_bytes += len(buf) - keep
                del buf[: len(buf) - keep]
                return out
            if idx:
                self.skipped_bytes += idx
                del buf[:idx]
            if len(buf) < 7:
                return out
            dxl_id = buf[4]
            length = buf[5] | (buf[6] << 8)
            min_len = 4 if self.status else 3
            if length < min_len or length > MAX_LEN or dxl_id in (0xFD, 0xFF):
                self.skipped_bytes += 1
                del buf[:1]
                continue
            total = 7 + length
            if len(buf) < total:
                return out
            raw = bytes(buf[:total])
            del buf[:total]
            instruction = raw[7]
            crc_rx = raw[-2] | (raw[-1] << 8)
            if crc16(raw[:-2]) != crc_rx:
                out.append(BadPacket(dxl_id, instruction, "crc", raw))
                continue
            try:
                body = unstuff(raw[7:-2])
            except ValueError:
                out.append(BadPacket(dxl_id, instruction, "stuffing", raw))
                continue
            if self.status:
                out.append(Packet(dxl_id, body[0], bytes(body[2:]), raw, error=body[1]))
            else:
                out.append(Packet(dxl_id, body[0], bytes(body[1:]), raw))


def u16(b: bytes, i: int = 0) -> int:
    return b[i] | (b[i + 1] << 8)


def le_bytes(value: int, size: int) -> bytes:
    """Two's-complement little-endian ``size`` bytes of ``value``."""
    return int(value & ((1 << (8 * size)) - 1)).to_bytes(size, "little")


def from_le(data: bytes, signed: bool) -> int:
    return int.from_bytes(bytes(data), "little", signed=signed)
