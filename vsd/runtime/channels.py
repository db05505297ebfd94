"""Shared-memory channels between the control process and the bus process.

None of them ever makes a reader or a writer wait for the other side (no locks shared across
processes, no blocking calls):

* :class:`ShmRing` -- a bounded single-producer/single-consumer ring of byte records.  A full
  ring refuses the record (``push`` returns False): the producer decides to drop and count it
  (events out: the bus process may fall behind) or to reject it (setpoints in: the reply says
  "busy", so nothing answered ``applied`` is ever dropped later).
* :class:`RequestCounters` -- stop / disable / enable requests as monotonically increasing
  sequence numbers.  The control thread compares them every cycle; a flood of other setpoints
  cannot overwrite or delay a counter, and the order of the last request of each kind is kept.
* :class:`ShmBytesSlot` -- a seqlock latest-value slot of bytes (the low-rate status record).
* :class:`ShmCounter` -- one increasing counter ("a fresh status record, please").

Ordering: the producer writes a record, then publishes it by storing the new write index (an
aligned 8-byte store); each record also carries its own sequence number, checked before and
after the copy, so a reader never takes a half-written record for a whole one.
"""

from __future__ import annotations


import numpy as np

from vsd.runtime.slots import SharedBlock

_HEADER = 4  # uint64 words: write index, read index, dropped (producer-owned), spare
_REC_HEADER = 16  # per record: seq (uint64), length (uint64)


_Shm = SharedBlock  # the one create/attach/release of a named block (vsd.runtime.slots)


class ShmRing(_Shm):
    """``capacity`` records of at most ``record_bytes`` bytes each.  One producer process and
    one consumer process (either may be a different process each run: a restarted bus process
    attaches to the same ring and continues where the last one stopped)."""

    def __init__(self, capacity: int, record_bytes: int, name: str | None = None):
        self.capacity = int(capacity)
        self.record_bytes = int(record_bytes)
        self._stride = _REC_HEADER + ((self.record_bytes + 7) // 8) * 8
        super().__init__(8 * _HEADER + self.capacity * self._stride, name)
        self._hdr = np.ndarray((_HEADER,), dtype=np.uint64, buffer=self._shm.buf)
        self._bytes = np.ndarray((self.capacity * self._stride,), dtype=np.uint8, buffer=self._shm.buf,
                                 offset=8 * _HEADER)
        self._words = np.ndarray((self.capacity * self._stride // 8,), dtype=np.uint64,
                                 buffer=self._shm.buf, offset=8 * _HEADER)
        if self._owner:
            self._hdr[:] = 0
            self._words[:] = 0

    # -- producer -----------------------------------------------------------------------------
    def push(self, data: bytes) -> bool:
        """Append one record (``len(data) <= record_bytes``); False when the ring is full."""
        n = len(data)
        if n > self.record_bytes:
            raise ValueError(f"record of {n} bytes exceeds {self.record_bytes}")
        w = int(self._hdr[0])
        if w - int(self._hdr[1]) >= self.capacity:
            return False
        off = (w % self.capacity) * self._stride
        word = off // 8
        self._words[word] = 0  # invalid while written
        self._words[word + 1] = n
        self._bytes[off + _REC_HEADER: off + _REC_HEADER + n] = np.frombuffer(data, dtype=np.uint8)
        self._words[word] = w + 1
        self._hdr[0] = w + 1  # publish
        return True

    def count_drop(self) -> None:
        """Producer side: one record was dropped because the ring was full."""
        self._hdr[2] += 1

    @property
    def dropped(self) -> int:
        return int(self._hdr[2])

    @property
    def pushed(self) -> int:
        return int(self._hdr[0])

    # -- consumer -----------------------------------------------------------------------------
    def __len__(self) -> int:
        return int(self._hdr[0]) - int(self._hdr[1])

    def pop(self) -> bytes | None:
        """The oldest record, or None when the ring is empty (never waits)."""
        r = int(self._hdr[1])
        if int(self._hdr[0]) <= r:
            return None
        off = (r % self.capacity) * self._stride
        word = off // 8
        if int(self._words[word]) != r + 1:
            return None  # published index seen before the record itself: take it next time
        n = int(self._words[word + 1])
        data = self._bytes[off + _REC_HEADER: off + _REC_HEADER + min(n, self.record_bytes)].tobytes()
        if int(self._words[word]) != r + 1:
            return None
        self._hdr[1] = r + 1
        return data

    def close(self) -> None:
        self._hdr = self._bytes = self._words = None  # type: ignore[assignment]
        self._release()


class RequestCounters(_Shm):
    """Stop, disable and enable requests that no flood can lose or delay.

    Layout (uint64): ``[seq, stop, disable, enable]``; ``request(kind)`` increments ``seq`` and
    stores it in the kind's word.  One writer (the bus process, under its setpoint lock).  The
    reader (control thread) remembers the last values it saw; :meth:`new_requests` returns the
    kinds requested since, oldest last-request first, so "stop then enable" ends enabled and
    "enable then stop" ends stopped however many other setpoints came in between.
    """

    KINDS = ("stop", "disable", "enable")

    def __init__(self, name: str | None = None):
        super().__init__(8 * 4, name)
        self._w = np.ndarray((4,), dtype=np.uint64, buffer=self._shm.buf)
        if self._owner:
            self._w[:] = 0
        self._seen = [int(v) for v in self._w[1:]]

    def request(self, kind: str) -> int:
        i = 1 + self.KINDS.index(kind)
        seq = int(self._w[0]) + 1
        self._w[0] = seq
        self._w[i] = seq
        return seq

    def new_requests(self) -> "list[str] | tuple[()]":
        """Kinds requested since the last call (the reader's side; never waits)."""
        w = self._w
        s, d, e = int(w[1]), int(w[2]), int(w[3])
        seen = self._seen
        if s == seen[0] and d == seen[1] and e == seen[2]:
            return ()
        out = []
        for k, (now, before) in enumerate(((s, seen[0]), (d, seen[1]), (e, seen[2]))):
            if now != before:
                out.append((now, self.KINDS[k]))
        self._seen = [s, d, e]
        out.sort()
        return [kind for _, kind in out]

    def close(self) -> None:
        self._w = None  # type: ignore[assignment]
        self._release()


class ShmBytesSlot(_Shm):
    """A seqlock latest-value slot of at most ``max_bytes`` bytes; one writer.

    Layout: ``[seq uint64, length uint64, bytes...]``; seq is odd while a write is in progress.
    The reader retries a few times and otherwise returns None (never waits for the writer).
    """

    def __init__(self, max_bytes: int, name: str | None = None):
        self.max_bytes = int(max_bytes)
        super().__init__(16 + self.max_bytes, name)
        self._w = np.ndarray((2,), dtype=np.uint64, buffer=self._shm.buf)
        self._b = np.ndarray((self.max_bytes,), dtype=np.uint8, buffer=self._shm.buf, offset=16)
        if self._owner:
            self._w[:] = 0

    @property
    def seq(self) -> int:
        return int(self._w[0])

    def write(self, data: bytes) -> None:
        n = len(data)
        if n > self.max_bytes:
            raise ValueError(f"record of {n} bytes exceeds {self.max_bytes}")
        seq = int(self._w[0])
        self._w[0] = seq + 1
        self._w[1] = n
        self._b[:n] = np.frombuffer(data, dtype=np.uint8)
        self._w[0] = seq + 2

    def read(self) -> tuple[int, bytes | None]:
        """``(seq, data)``; data None when nothing was written yet or no consistent copy."""
        for _ in range(3):
            s1 = int(self._w[0])
            if s1 == 0:
                return 0, None
            if s1 % 2 == 0:
                n = min(int(self._w[1]), self.max_bytes)
                data = self._b[:n].tobytes()
                if int(self._w[0]) == s1:
                    return s1, data
        return int(self._w[0]), None

    def close(self) -> None:
        self._w = self._b = None  # type: ignore[assignment]
        self._release()


class ShmCounter(_Shm):
    """One uint64 counter: the writer ``bump()``s it, the reader asks ``changed()`` (one writer,
    one reader; never waits)."""

    def __init__(self, name: str | None = None):
        super().__init__(8, name)
        self._w = np.ndarray((1,), dtype=np.uint64, buffer=self._shm.buf)
        if self._owner:
            self._w[0] = 0
        self._seen = int(self._w[0])

    def bump(self) -> None:
        self._w[0] = int(self._w[0]) + 1

    def changed(self) -> bool:
        v = int(self._w[0])
        if v == self._seen:
            return False
        self._seen = v
        return True

    def close(self) -> None:
        self._w = None  # type: ignore[assignment]
        self._release()


class ShmFlag(_Shm):
    """A stop flag shared by processes, with ``threading.Event``'s ``is_set``/``set``/``wait``.

    A ``multiprocessing.Event`` takes a cross-process lock in ``set()``: a process that dies
    while holding it (killed inside ``wait()``) leaves every later ``set()`` waiting forever (a
    daemon was seen hung in shutdown that way).  This flag is one word in shared memory: setting
    it never waits, and ``wait`` polls (``poll_s``, default 20 ms), which is fine for a stop.
    """

    def __init__(self, name: str | None = None, poll_s: float = 0.02):
        super().__init__(8, name)
        self._w = np.ndarray((1,), dtype=np.uint64, buffer=self._shm.buf)
        if self._owner:
            self._w[0] = 0
        self.poll_s = poll_s

    def is_set(self) -> bool:
        w = self._w
        return w is None or bool(w[0])  # a closed flag reads as set: stop

    def set(self) -> None:
        if self._w is not None:
            self._w[0] = 1

    def wait(self, timeout: float | None = None) -> bool:
        import time

        end = None if timeout is None else time.monotonic() + timeout
        while not self.is_set():
            if end is not None and time.monotonic() >= end:
                return False
            time.sleep(self.poll_s if end is None else max(0.0, min(self.poll_s, end - time.monotonic())))
        return True

    def close(self) -> None:
        self._w = None  # type: ignore[assignment]
        self._release()
