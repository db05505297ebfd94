"""Hand-offs between threads and processes: latest-value slots, never unbounded queues.

* :class:`LatestSlot` -- in-process, newest value wins, counts values overwritten unread.
* :class:`SharedArraySlot` -- a fixed-size float64 record in shared memory guarded by a
  seqlock, for the vision process -> control process measurement and the control -> vision
  robot pose.  The reader never waits for the writer: it retries once and otherwise keeps its
  last good copy (a FIFO reader spinning on a preempted writer could starve it).
* :class:`Ring` -- a bounded ring of snapshots (telemetry); the producer never blocks and
  overwrites the oldest entry, counting what it dropped.
"""

from __future__ import annotations

import threading
from collections import deque
from multiprocessing import shared_memory
from typing import Any, Generic, TypeVar

import numpy as np

T = TypeVar("T")


class LatestSlot(Generic[T]):
    """Newest-wins single-value slot.  ``put`` never blocks; ``take`` returns the value once."""

    def __init__(self) -> None:
        self._cv = threading.Condition()
        self._value: T | None = None
        self._fresh = False
        self.puts = 0
        self.dropped = 0  # values overwritten before anyone took them

    def put(self, value: T) -> None:
        with self._cv:
            if self._fresh:
                self.dropped += 1
            self._value = value
            self._fresh = True
            self.puts += 1
            self._cv.notify()

    def take(self, timeout_s: float | None = None) -> T | None:
        """The newest unconsumed value, waiting up to ``timeout_s`` (None: forever); None on timeout."""
        with self._cv:
            if not self._fresh:
                self._cv.wait_for(lambda: self._fresh, timeout=timeout_s)
            if not self._fresh:
                return None
            self._fresh = False
            return self._value

    def peek(self) -> T | None:
        """The newest value, consumed or not (never blocks)."""
        return self._value


class SharedBlock:
    """A named shared-memory block created here (owner) or attached to by name; the base of
    every shared-memory hand-off (here and in :mod:`vsd.runtime.channels`).  ``_release()``
    closes the mapping (after the subclass dropped its numpy views) and, in the owner, unlinks
    the name."""

    def __init__(self, size: int, name: str | None):
        if name is None:
            self._shm = shared_memory.SharedMemory(create=True, size=size)
            self._owner = True
        else:
            self._shm = shared_memory.SharedMemory(name=name)
            self._owner = False

    @property
    def name(self) -> str:
        return self._shm.name

    def _release(self) -> None:
        try:
            self._shm.close()
        except BufferError:
            pass
        if self._owner:
            try:
                self._shm.unlink()
            except FileNotFoundError:
                pass


class SharedArraySlot(SharedBlock):
    """A seqlock-protected float64 record of ``n`` values in a named shared-memory block.

    Layout: ``[seq, v0 .. v{n-1}]``; seq is odd while a write is in progress.  One writer.
    Create with ``SharedArraySlot(n)`` in the owner, attach with ``SharedArraySlot(n, name=...)``.
    """

    def __init__(self, n: int, name: str | None = None):
        self.n = n
        super().__init__(8 * (n + 1), name)
        self._buf = np.ndarray((n + 1,), dtype=np.float64, buffer=self._shm.buf)
        if self._owner:
            self._buf[:] = 0.0
        self._last = np.zeros(n)
        self._scratch = np.zeros(n)
        self._last_seq = 0.0
        self.torn_reads = 0

    def write(self, values: np.ndarray) -> None:
        buf = self._buf
        seq = buf[0]
        buf[0] = seq + 1.0  # odd: writing
        buf[1:] = values
        buf[0] = seq + 2.0  # even: consistent

    def read(self) -> tuple[bool, np.ndarray]:
        """``(new, values)``: new is True when a newer consistent record than the last read
        was obtained.  ``values`` is the reader's own copy (stable until the next read)."""
        buf = self._buf
        if buf[0] == self._last_seq:  # nothing written since (per cycle: no copy of the record)
            return False, self._last
        for _ in range(2):
            s1 = buf[0]
            if s1 % 2.0 == 0.0:
                np.copyto(self._scratch, buf[1:])
                if buf[0] == s1:
                    if s1 != self._last_seq:
                        self._last_seq = s1
                        self._last[:] = self._scratch
                        return True, self._last
                    return False, self._last
        self.torn_reads += 1
        return False, self._last

    def close(self) -> None:
        # Drop our numpy views before closing the mapping.
        self._buf = None  # type: ignore[assignment]
        self._release()


class Ring(Generic[T]):
    """A bounded ring: ``push`` never blocks and drops the oldest entry when full."""

    def __init__(self, capacity: int):
        self._dq: deque[Any] = deque(maxlen=capacity)
        self.capacity = capacity
        self.pushed = 0
        self._popped = 0

    def push(self, item: T) -> None:
        self._dq.append(item)  # deque.append with maxlen is atomic under the GIL
        self.pushed += 1

    def pop_all(self) -> list[T]:
        out = []
        while True:
            try:
                out.append(self._dq.popleft())
            except IndexError:
                break
        self._popped += len(out)
        return out

    @property
    def dropped(self) -> int:
        return max(0, self.pushed - self._popped - len(self._dq))
