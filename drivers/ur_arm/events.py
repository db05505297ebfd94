"""The UR driver's events (drained by the daemon through ``pop_events``), logged once each.

A condition that persists or recurs (a silent stream read every cycle, a reconnect refused
every backoff step) is reported once when it begins; the repeats are only counted, and one
summary event says how often and how long when it ends (``clear``).
"""

from __future__ import annotations

import collections
import logging
import time

log = logging.getLogger("vsd.drivers.ur")


class DriverEvents:
    def __init__(self, host: str, maxlen: int = 100):
        self.host = host
        self._queue: collections.deque = collections.deque(maxlen=maxlen)
        # condition key -> [first monotonic s, repeats not reported, last reason reported]
        self._ongoing: dict[str, list] = {}

    def emit(self, event: str, reason: str, level: int = logging.WARNING) -> None:
        """Record one event and log it."""
        self._queue.append({"event": event, "reason": reason, "host": self.host})
        log.log(level, "ur %s: %s: %s", self.host, event, reason)

    def condition(self, key: str, event: str, reason: str, level: int = logging.WARNING,
                  new_reason_reports: bool = True) -> bool:
        """Condition ``key`` holds now: an event the first time, or when ``reason`` changed and
        ``new_reason_reports`` (True); only a count otherwise (False)."""
        entry = self._ongoing.get(key)
        if entry is None or (new_reason_reports and entry[2] != reason):
            first = time.monotonic() if entry is None else entry[0]
            repeats = 0 if entry is None else entry[1]
            self._ongoing[key] = [first, repeats, reason]
            self.emit(event, reason, level)
            return True
        entry[1] += 1
        return False

    def ongoing(self, key: str) -> bool:
        return key in self._ongoing

    def clear(self, key: str, event: str, reason: str, level: int = logging.INFO) -> None:
        """Condition ``key`` has ended: one summary event (nothing if it was not ongoing)."""
        entry = self._ongoing.pop(key, None)
        if entry is None:
            return
        t0, repeats, _ = entry
        self.emit(event, f"{reason} (after {time.monotonic() - t0:.2f} s; {repeats} repeats not reported)", level)

    def pop(self) -> list[dict]:
        out = []
        while self._queue:
            out.append(self._queue.popleft())
        return out
