"""Clocks: the real monotonic clock and a fake one for tests and offline simulation.

Everything that waits or stamps takes a clock object, so simulated hardware and the scheduler
run deterministically under a :class:`FakeClock` (no module globals).
"""

from __future__ import annotations

import threading
import time


class MonotonicClock:
    """``time.monotonic_ns`` with ``sleep_until``; the daemon's clock."""

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep_until(self, t_ns: int) -> None:
        dt = (t_ns - time.monotonic_ns()) * 1e-9
        if dt > 0:
            time.sleep(dt)

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


class FakeClock:
    """A manually advanced clock.  ``sleep_until`` jumps time forward (single-threaded use)
    or, with ``blocking=True``, waits for another thread to ``advance`` past the deadline."""

    def __init__(self, start_ns: int = 1_000_000_000, blocking: bool = False):
        self._t = int(start_ns)
        self._blocking = blocking
        self._cv = threading.Condition()

    def now_ns(self) -> int:
        return self._t

    def advance(self, seconds: float) -> None:
        with self._cv:
            self._t += int(round(seconds * 1e9))
            self._cv.notify_all()

    def advance_ns(self, ns: int) -> None:
        with self._cv:
            self._t += int(ns)
            self._cv.notify_all()

    def sleep_until(self, t_ns: int) -> None:
        with self._cv:
            if not self._blocking:
                self._t = max(self._t, int(t_ns))
                self._cv.notify_all()
                return
            while self._t < t_ns:
                if not self._cv.wait(timeout=5.0):
                    raise TimeoutError("FakeClock: nobody advanced the clock for 5 s")

    def sleep(self, seconds: float) -> None:
        self.sleep_until(self._t + int(seconds * 1e9))
