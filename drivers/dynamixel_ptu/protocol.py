"""Protocol 2.0 transactions on one bus, every reply validated before it is believed.

Packets are built here (header, byte stuffing, CRC with the SDK's own ``addStuffing`` and
``updateCRC``; the SDK's ``txPacket`` drops the stuffing) and status packets are framed by the
SDK's ``rxPacket`` (header search, CRC, de-stuffing).  A status packet is the answer to a
request only if its ID is the one asked and its parameter count is the one the request implies
(an error status may carry none); anything else -- a late reply to an earlier request still in
the adapter's buffer, an echo -- is dropped and counted (``stale_replies``), and reading goes on
until the reply timeout.  That is how the health read once took a motion reply for its own
(issue 10 item 4: "pan (ID 1) at 255 C", the FF of a negative velocity read as a temperature).

Every OS-level failure of the port (see :mod:`.link`) leaves this module as :class:`BusLost`.

The cyclic block: Indirect Address 1..13 map Hardware Error Status (70), Bus Watchdog (98),
Present Velocity and Position (128..135), Present Input Voltage (144) and Present Temperature
(146) to Indirect Data 1..13 (224..236), so one sync read per cycle sees motion, health, a
hardware error and a tripped Bus Watchdog at once (2 x 24 bytes on the wire).
"""

from __future__ import annotations

import functools
import os
import time
from dataclasses import dataclass
from typing import Callable

import dynamixel_sdk as sdk

from vsd.drivers import dynamixel_control_table as ct
from vsd.drivers.dynamixel_ptu.link import IO_ERRORS, BusLost, PortHandler, bus_lost
from vsd.errors import HardwareError, Timeout

ALERT = 0x80
_PARAM0 = sdk.PKT_PARAMETER0 + 1  # first parameter of a status packet (after the error byte)

ADDR_INDIRECT_ADDRESS_1 = 168
ADDR_INDIRECT_DATA_1 = 224
CYCLIC_SOURCES = (ct.ADDR_HARDWARE_ERROR, ct.ADDR_BUS_WATCHDOG, *range(ct.ADDR_PRESENT_VELOCITY, 136),
                  ct.ADDR_PRESENT_INPUT_VOLTAGE, ct.ADDR_PRESENT_INPUT_VOLTAGE + 1, ct.ADDR_PRESENT_TEMPERATURE)
CYCLIC_SIZE = len(CYCLIC_SOURCES)


@dataclass(frozen=True)
class Cyclic:
    """One servo's cyclic block, decoded.  Velocity/position in servo units."""

    hardware_error: int  # Hardware Error Status bits (70)
    bus_watchdog: int  # signed: -1 = tripped, 0 = off, N = N x 20 ms
    velocity: int
    position: int
    input_voltage_v: float
    temperature_c: int
    status_error: int  # the status packet's error byte (bit 7: Alert)


def decode_cyclic(data: bytes, status_error: int) -> Cyclic:
    return Cyclic(hardware_error=data[0], bus_watchdog=int.from_bytes(data[1:2], "little", signed=True),
                  velocity=int.from_bytes(data[2:6], "little", signed=True),
                  position=int.from_bytes(data[6:10], "little", signed=True),
                  input_voltage_v=(data[10] | data[11] << 8) / 10.0, temperature_c=data[12],
                  status_error=status_error)


def cyclic_indirect_params() -> list[int]:
    """The 26 bytes written at Indirect Address 1 (168) that set up the cyclic block."""
    out = []
    for addr in CYCLIC_SOURCES:
        out += [addr & 0xFF, addr >> 8]
    return out


def _guarded(method):
    """Every OS-level error of the port inside ``method`` becomes BusLost (one line)."""
    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        try:
            return method(self, *args, **kwargs)
        except IO_ERRORS as exc:
            raise bus_lost(self.where, exc) from None
    return wrapper


class Bus:
    """Transactions on one open port.  ``names``: servo ID -> joint name (for messages);
    ``counters``: a dict shared with the driver; ``on_alert(id)``: called when a reply carries
    the Alert bit (hardware error) and the caller did not opt out."""

    def __init__(self, port: PortHandler, path: str, retries: int, latency_ms: float,
                 names: dict[int, str], counters: dict, on_alert: Callable[[int], None] | None = None):
        self.port = port
        self.path = path
        self.retries = retries
        self.latency_ms = latency_ms
        self.names = names
        self.counters = counters
        self.on_alert = on_alert
        self.ph = sdk.PacketHandler(2.0)
        self.last_tx_ns = 0
        self.failed_id: int | None = None  # the servo the last failed sync read stopped at
        real = os.path.realpath(path)  # a symlink (/dev/serial/by-id/..., an emulator's link)
        self.where = path if real == path else f"{path} ({real})"

    def joint(self, dxl_id: int) -> str:
        return self.names.get(dxl_id, f"ID {dxl_id}")

    # ------------------------------------------------------------------ framing
    def _tx(self, dxl_id: int, instruction: int, params: list[int]) -> None:
        n = len(params) + 3
        pkt = [0xFF, 0xFF, 0xFD, 0x00, dxl_id, n & 0xFF, n >> 8, instruction, *params, 0, 0]
        plain = len(pkt)
        pkt = self.ph.addStuffing(pkt)
        if len(pkt) != plain:
            self.counters["stuffed_tx"] += 1
        crc = self.ph.updateCRC(0, pkt, len(pkt) - 2)
        pkt[-2], pkt[-1] = crc & 0xFF, crc >> 8
        self.port.clearPort()  # bytes still here are late replies to earlier requests
        self.last_tx_ns = time.monotonic_ns()
        if self.port.writePort(pkt) != len(pkt):
            raise HardwareError(f"dynamixel: {self.path}: short write to the adapter")

    def _rx(self, dxl_id: int, n_params: int, what: str, count: bool = True) -> tuple[bytes, int]:
        """The status packet of ``dxl_id`` with ``n_params`` parameters -> (params, error byte).
        ``count``: count a timeout in ``rx_timeouts`` (not for pings that probe baud rates)."""
        while True:
            rx, result = self.ph.rxPacket(self.port, False)
            if result == sdk.COMM_RX_TIMEOUT:
                self.counters["rx_timeouts"] += count
                raise Timeout(f"dynamixel: {what}: no reply ({self.ph.getTxRxResult(result)})")
            if result != sdk.COMM_SUCCESS:
                if result == sdk.COMM_RX_CORRUPT:
                    self.counters["rx_corrupt"] += 1
                raise HardwareError(f"dynamixel: {what}: {self.ph.getTxRxResult(result)}")
            got = (rx[sdk.PKT_LENGTH_L] | rx[sdk.PKT_LENGTH_H] << 8) - 4
            error = rx[sdk.PKT_ERROR]
            if rx[sdk.PKT_ID] == dxl_id and (got == n_params or (got == 0 and error & 0x7F)):
                return bytes(rx[_PARAM0:_PARAM0 + got]), error
            self.counters["stale_replies"] += 1  # not the answer to this request: keep reading

    def _after_failure(self) -> None:
        # a late reply must not be taken for the answer to the next request
        time.sleep(0.001 + self.latency_ms / 1000.0)
        self.port.clearPort()

    def _refused(self, what: str, error: int) -> HardwareError:
        return HardwareError(f"dynamixel: {what}: {self.ph.getRxPacketError(error)}")

    def _transact(self, dxl_id: int, instruction: int, params: list[int], n_reply: int, what: str,
                  note_alert: bool = True, retries: int | None = None, probe: bool = False) -> bytes:
        last: HardwareError | None = None
        for attempt in range((self.retries if retries is None else retries) + 1):
            if attempt and not probe:
                self.counters["retries"] += 1
            try:
                self._tx(dxl_id, instruction, params)
                self.port.setPacketTimeout(11 + n_reply)
                data, error = self._rx(dxl_id, n_reply, what, count=not probe)
            except BusLost:
                raise
            except HardwareError as exc:
                last = exc
                self._after_failure()
                continue
            if error & 0x7F:
                raise self._refused(what, error)  # the servo answered and refused: retrying will not help
            if error & ALERT and note_alert and self.on_alert is not None:
                self.on_alert(dxl_id)
            return data
        raise last

    # ------------------------------------------------------------------ single servo
    @_guarded
    def write(self, dxl_id: int, addr: int, size: int, value: int, what: str) -> None:
        data = list(int(value & ((1 << (8 * size)) - 1)).to_bytes(size, "little"))
        self._transact(dxl_id, sdk.INST_WRITE, [addr & 0xFF, addr >> 8, *data], 0,
                       f"{self.joint(dxl_id)}: write {what} = {value}")

    @_guarded
    def write_block(self, dxl_id: int, addr: int, data: list[int], what: str) -> None:
        self._transact(dxl_id, sdk.INST_WRITE, [addr & 0xFF, addr >> 8, *data], 0,
                       f"{self.joint(dxl_id)}: write {what}")

    @_guarded
    def read_block(self, dxl_id: int, addr: int, size: int, what: str, note_alert: bool = True) -> bytes:
        return self._transact(dxl_id, sdk.INST_READ, [addr & 0xFF, addr >> 8, size & 0xFF, size >> 8], size,
                              f"{self.joint(dxl_id)}: read {what}", note_alert)

    def read(self, dxl_id: int, addr: int, size: int, what: str, signed: bool = False,
             note_alert: bool = True) -> int:
        return int.from_bytes(self.read_block(dxl_id, addr, size, what, note_alert), "little", signed=signed)

    @_guarded
    def ping(self, dxl_id: int) -> int | None:
        """Model number, or None when the servo does not answer (one retry)."""
        try:
            data = self._transact(dxl_id, sdk.INST_PING, [], 3, f"ping ID {dxl_id}", note_alert=False,
                                  retries=1, probe=True)
        except BusLost:
            raise
        except HardwareError:
            return None
        return data[0] | data[1] << 8

    @_guarded
    def reboot(self, dxl_id: int) -> None:
        """Send Reboot; its status may be lost (the servo resets), so failures are not errors."""
        try:
            self._transact(dxl_id, sdk.INST_REBOOT, [], 0, f"reboot ID {dxl_id}", note_alert=False, retries=0,
                           probe=True)
        except BusLost:
            raise
        except HardwareError:
            pass

    @_guarded
    def write1_no_reply(self, dxl_id: int, addr: int, value: int) -> None:
        """A write whose status is not awaited (e.g. Status Return Level of a silent servo)."""
        self._tx(dxl_id, sdk.INST_WRITE, [addr & 0xFF, addr >> 8, value & 0xFF])

    # ------------------------------------------------------------------ group
    @_guarded
    def sync_write(self, addr: int, size: int, values: list[tuple[int, int]], what: str) -> None:
        """One Sync Write (no reply) of ``size``-byte ``values`` [(id, value)]."""
        params = [addr & 0xFF, addr >> 8, size & 0xFF, size >> 8]
        for dxl_id, v in values:
            params += [dxl_id, *int(v & ((1 << (8 * size)) - 1)).to_bytes(size, "little")]
        try:
            self._tx(sdk.BROADCAST_ID, sdk.INST_SYNC_WRITE, params)
        except HardwareError as exc:
            raise HardwareError(f"dynamixel: sync write {what}: {exc}") from None

    @_guarded
    def sync_read(self, addr: int, size: int, ids: tuple[int, ...],
                  retry: bool = True) -> dict[int, tuple[bytes, int]]:
        """{id: (data, status error byte)} by one Sync Read (one retry at most, none if not
        ``retry``: this runs inside a control cycle, the driver's missed_reads bridges more).
        On failure ``failed_id`` names the servo whose reply was missing or bad."""
        last: HardwareError | None = None
        self.failed_id = None
        for attempt in range(min(self.retries, 1 if retry else 0) + 1):
            if attempt:
                self.counters["retries"] += 1
            self._tx(sdk.BROADCAST_ID, sdk.INST_SYNC_READ, [addr & 0xFF, addr >> 8, size & 0xFF, size >> 8, *ids])
            self.port.setPacketTimeout((11 + size) * len(ids))
            out = {}
            try:
                for dxl_id in ids:
                    what = f"{self.joint(dxl_id)} (ID {dxl_id}): sync read"
                    data, error = self._rx(dxl_id, size, what)
                    if error & 0x7F:
                        raise self._refused(what, error)
                    out[dxl_id] = (data, error)
            except BusLost:
                raise
            except HardwareError as exc:
                last = exc
                self.failed_id = dxl_id
                self._after_failure()
                continue
            return out
        raise last

    def read_cyclic(self, ids: tuple[int, ...], retry: bool = True) -> dict[int, Cyclic]:
        data = self.sync_read(ADDR_INDIRECT_DATA_1, CYCLIC_SIZE, ids, retry)
        return {i: decode_cyclic(d, e) for i, (d, e) in data.items()}

    @_guarded
    def clear(self) -> None:
        self.port.clearPort()
