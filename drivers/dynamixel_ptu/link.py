"""The serial link to the servo bus: opening and locking the adapter, turning every OS-level I/O
failure into one :class:`BusLost`, and reopening a lost bus with backoff off the control thread.

A lost bus (adapter unplugged, emulator killed, pty hung up) shows up in pyserial and the SDK as
``termios.error`` (tcflush, tcdrain), ``OSError`` (read, write, ioctl, select) or
``serial.SerialException``; none of these may leave the driver as such.
"""

from __future__ import annotations

import fcntl
import os
import select
import termios
import threading
import time
from typing import Callable

import dynamixel_sdk as sdk
import serial

from vsd.errors import HardwareError

#: what a lost bus raises inside pyserial and the SDK
IO_ERRORS = (OSError, termios.error, serial.SerialException)


class BusLost(HardwareError):
    """The serial bus is gone.  ``terminal``: True when the driver will not try to reopen it
    (``reconnect = false``); the run cannot continue on this robot."""

    def __init__(self, message: str, terminal: bool = False):
        super().__init__(message)
        self.terminal = terminal


def io_reason(exc: BaseException) -> str:
    """One line for an OS-level error: "Input/output error" rather than a tuple repr."""
    if isinstance(exc, termios.error) and len(exc.args) == 2:
        return str(exc.args[1])
    text = " ".join(str(getattr(exc, "strerror", None) or str(exc) or type(exc).__name__).split())
    if "returned no data" in text:  # pyserial's words for a hung-up tty
        return "device disconnected (readable, but no data)"
    return text


def bus_lost(port: str, exc: BaseException, terminal: bool = False) -> BusLost:
    return BusLost(f"dynamixel bus lost: {port}: {io_reason(exc)}", terminal)


class PortHandler(sdk.PortHandler):
    """The SDK's PortHandler with a monotonic clock, a configurable latency allowance and a
    blocking wait for reply bytes (no busy-polling of the ``timeout=0`` port)."""

    def __init__(self, port_name: str, latency_ms: float):
        super().__init__(port_name)
        self.latency_ms = latency_ms

    def getCurrentTime(self):  # noqa: N802 (SDK naming)
        return time.monotonic_ns() / 1e6

    def setPacketTimeout(self, packet_length):  # noqa: N802
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = self.tx_time_per_byte * packet_length + 2.0 * self.latency_ms + 2.0

    def readPort(self, length):  # noqa: N802
        ser = self.ser
        if ser.in_waiting == 0:
            remaining_ms = self.packet_timeout - (self.getCurrentTime() - self.packet_start_time)
            if remaining_ms > 0:
                select.select([ser.fileno()], [], [], min(remaining_ms, 50.0) / 1000.0)
        return ser.read(length)


def open_port(path: str, latency_ms: float) -> PortHandler:
    """Open and lock the adapter (an advisory lock: a second process cannot share the bus).
    Raises HardwareError with one line saying why."""
    if not os.path.exists(path):
        raise HardwareError(f"dynamixel: cannot open {path}: no such device")
    port = PortHandler(path, latency_ms)
    try:
        ok = port.openPort()
    except IO_ERRORS as exc:
        raise HardwareError(f"dynamixel: cannot open {path}: {io_reason(exc)}") from None
    if not ok:
        raise HardwareError(f"dynamixel: cannot open {path}")
    try:
        lock_port(port, path)
    except BaseException:
        close_quietly(port)
        raise
    return port


def lock_port(port: PortHandler, path: str) -> None:
    try:
        fcntl.flock(port.ser.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except IO_ERRORS:
        raise HardwareError(f"dynamixel: {path} is in use by another process") from None


def set_baud(port: PortHandler, path: str, baud: int) -> None:
    """Host baud rate (pyserial reopens nothing, but re-take the lock to be sure)."""
    try:
        ok = port.setBaudRate(baud)
    except IO_ERRORS as exc:
        raise bus_lost(path, exc) from None
    if not ok:
        raise HardwareError(f"dynamixel: the adapter refuses {baud} bps")
    lock_port(port, path)


def close_quietly(port: PortHandler | None) -> None:
    if port is None:
        return
    try:
        port.closePort()
    except Exception:  # closing a dead port: nothing left to do
        pass


class Reconnector:
    """A thread that calls ``attempt()`` until it returns without raising, waiting
    ``backoff_min_s``, doubling up to ``backoff_max_s`` between tries (:meth:`poke`: try now).
    ``on_failure(exc, wait_s)`` reports each failed try.  :meth:`stop` ends it (joins)."""

    def __init__(self, attempt: Callable[[], None], on_failure: Callable[[HardwareError, float], None],
                 backoff_min_s: float, backoff_max_s: float, name: str = "dynamixel-reconnect"):
        self._attempt = attempt
        self._on_failure = on_failure
        self._min_s, self._max_s = backoff_min_s, backoff_max_s
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def poke(self) -> None:
        """Try again now (an operator asked to re-enable): the backoff wait is cut short."""
        self._wake.set()

    def _run(self) -> None:
        wait_s = self._min_s
        while True:
            self._wake.wait(wait_s)
            self._wake.clear()
            if self._stop.is_set():
                return
            try:
                self._attempt()
                return
            except Exception as exc:  # noqa: BLE001 -- a reconnect thread must never die of a surprise
                err = exc if isinstance(exc, HardwareError) else HardwareError(f"{type(exc).__name__}: {exc}")
                wait_s = min(wait_s * 2.0, self._max_s)
                self._on_failure(err, wait_s)

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=timeout_s)
