"""Journald-friendly logging to stdout/stderr, never blocking the caller.

Under systemd, stderr is a stream to journald (``$JOURNAL_STREAM`` names its device:inode).
Then each line is written as ``<P>logger: message`` where ``<P>`` is the syslog priority that
journald parses (sd-daemon(3)), with no timestamp (the journal adds its own), and every line
of a multi-line record (a traceback) carries the prefix so it keeps its priority.  On a
terminal or a file the format is ``2026-01-01 12:00:00.123 WARNING vsd.loop: message``.

Records go through a bounded queue to one writer thread, so a logging call (even from the
control thread) never waits for I/O; when the queue is full the record is dropped and counted.

Repeated lines are summarised (:class:`RepeatFilter`): the first few records of a kind (same
logger, level and message template) in a window pass, the others are counted, and one
"N more lines of the form '<template>' in T s; the last: <message>" line follows when the
window ends.  A flood of
setpoints or a device timing out every cycle writes a few lines, not thousands; a state that
changes back and forth a few times (stalled / healthy again) is still logged every time.
"""

from __future__ import annotations

import logging
import logging.handlers
import os
import queue
import sys
import threading
import time
from typing import IO, Callable, Mapping

# syslog priorities (sd-daemon.h SD_ERR etc.)
_PRIORITY = {logging.CRITICAL: 2, logging.ERROR: 3, logging.WARNING: 4, logging.INFO: 6, logging.DEBUG: 7}
LEVELS = {"debug": logging.DEBUG, "info": logging.INFO, "warning": logging.WARNING, "error": logging.ERROR}


def priority(levelno: int) -> int:
    """The syslog priority of a logging level (levels between two use the more severe one)."""
    for lvl in sorted(_PRIORITY, reverse=True):
        if levelno >= lvl:
            return _PRIORITY[lvl]
    return 7


def stream_is_journal(stream: IO, env: Mapping[str, str] | None = None) -> bool:
    """True when ``stream`` is the journald stream systemd connected (JOURNAL_STREAM=dev:ino)."""
    e = os.environ if env is None else env
    value = e.get("JOURNAL_STREAM", "")
    try:
        dev, ino = (int(x) for x in value.split(":"))
        st = os.fstat(stream.fileno())
    except (ValueError, OSError, AttributeError):
        return False
    return st.st_dev == dev and st.st_ino == ino


class JournalFormatter(logging.Formatter):
    """``<priority>name: message`` on every line of the record."""

    def format(self, record: logging.LogRecord) -> str:
        text = super().format(record)
        prefix = f"<{priority(record.levelno)}>{record.name}: "
        return "\n".join(prefix + line for line in text.splitlines() or [""])


class ConsoleFormatter(logging.Formatter):
    def __init__(self) -> None:
        super().__init__("%(asctime)s.%(msecs)03d %(levelname)s %(name)s: %(message)s", "%Y-%m-%d %H:%M:%S")


class DroppingQueueHandler(logging.handlers.QueueHandler):
    """A QueueHandler on a bounded queue that drops (and counts) instead of blocking."""

    def __init__(self, q: queue.Queue):
        super().__init__(q)
        self.dropped = 0

    def enqueue(self, record: logging.LogRecord) -> None:
        try:
            self.queue.put_nowait(record)
        except queue.Full:
            self.dropped += 1


class RepeatFilter(logging.Filter):
    """Lets the first ``burst`` records of each kind through per ``window_s`` and summarises
    the rest.

    A kind is (logger name, level, message template): ``"no RTDE data for %.2f s"`` repeats as
    one kind whatever the number.  When a window with suppressed records ends (noticed at the
    next record of any kind, or at :meth:`flush`), one record "N more lines of the form
    '<template>' in T s; the last: <message>" is emitted through ``emit`` (the handler the filter guards).
    Thread-safe; holds its lock only for a dict lookup.
    """

    def __init__(self, window_s: float = 10.0, clock: Callable[[], float] = time.monotonic,
                 max_kinds: int = 1024, burst: int = 5):
        super().__init__()
        self.window_s = window_s
        self.burst = burst
        self.clock = clock
        self.max_kinds = max_kinds
        self.emit: Callable[[logging.LogRecord], None] | None = None
        self._lock = threading.Lock()
        self._kinds: dict[tuple, list] = {}  # kind -> [window start, suppressed, last record, passed]
        self.suppressed = 0

    def filter(self, record: logging.LogRecord) -> bool:
        if getattr(record, "_vsd_summary", False):
            return True
        now = self.clock()
        key = (record.name, record.levelno, record.msg if isinstance(record.msg, str) else repr(record.msg))
        with self._lock:
            due = self._take_due(now)
            entry = self._kinds.get(key)
            if entry is not None and now - entry[0] < self.window_s:
                if entry[3] < self.burst:
                    entry[3] += 1
                    passed = True
                else:
                    entry[1] += 1
                    entry[2] = record
                    self.suppressed += 1
                    passed = False
            else:
                if entry is not None and entry[1]:
                    due.append((entry[1], now - entry[0], entry[2]))
                if len(self._kinds) >= self.max_kinds:
                    self._kinds.clear()  # bounded memory: forget old kinds
                self._kinds[key] = [now, 0, None, 1]
                passed = True
        for n, span, last in due:
            self._emit_summary(n, span, last)
        return passed

    def _take_due(self, now: float) -> list:
        due = []
        for entry in self._kinds.values():
            if entry[1] and now - entry[0] >= self.window_s:
                due.append((entry[1], now - entry[0], entry[2]))
                entry[0], entry[1], entry[2], entry[3] = now, 0, None, 0
        return due

    def flush(self) -> None:
        """Emit the summaries of every window that suppressed something."""
        with self._lock:
            due = [(e[1], self.clock() - e[0], e[2]) for e in self._kinds.values() if e[1]]
            self._kinds.clear()
        for n, span, last in due:
            self._emit_summary(n, span, last)

    def _emit_summary(self, n: int, span_s: float, last: logging.LogRecord) -> None:
        if self.emit is None or last is None:
            return
        rec = logging.makeLogRecord({
            "name": last.name, "levelno": last.levelno, "levelname": last.levelname,
            # Records of one kind share a template, not necessarily their arguments (a flood of
            # different setpoints is one kind): say so, and show the template and the last one.
            "msg": "%d more lines of the form %r in %.1f s; the last: %s",
            "args": (n, last.msg if isinstance(last.msg, str) else repr(last.msg), span_s,
                     last.getMessage()), "_vsd_summary": True})
        self.emit(rec)


def format_event(ev: Mapping) -> str:
    """One readable line for an event dict: ``fault (robot): reason [key=value ...]``."""
    kind = ev.get("event", "event")
    source = ev.get("source")
    head = f"{kind} ({source})" if source else str(kind)
    reason = ev.get("reason")
    rest = [f"{k}={v}" for k, v in ev.items() if k not in ("event", "source", "reason", "t_s")
            and not str(k).startswith("_")]
    text = head + (f": {reason}" if reason else "")
    return text + (f" [{' '.join(rest)}]" if rest else "")


class _Listener(logging.handlers.QueueListener):
    def start(self) -> None:
        super().start()
        # named, so the daemon can raise it with its other helpers (vsd.runtime.realtime)
        if getattr(self, "_thread", None) is not None:
            self._thread.name = "vsd-journal"

    def enqueue_sentinel(self) -> None:
        # The queue may be full (records are being dropped): wait for room instead of failing.
        try:
            self.queue.put(self._sentinel, timeout=5.0)
        except queue.Full:
            pass


class LoggingHandle:
    """What :func:`setup_logging` installed; ``close()`` flushes and removes it."""

    def __init__(self, handler: logging.Handler, listener: logging.handlers.QueueListener | None,
                 journal: bool, repeats: RepeatFilter | None = None):
        self.handler = handler
        self.listener = listener
        self.journal = journal
        self.repeats = repeats

    @property
    def dropped(self) -> int:
        return getattr(self.handler, "dropped", 0)

    def close(self) -> None:
        root = logging.getLogger()
        if self.repeats is not None:
            self.repeats.flush()
        root.removeHandler(self.handler)
        if self.listener is not None:
            self.listener.stop()  # drains what is queued
            for h in self.listener.handlers:
                h.flush()
        self.handler.close()


def setup_logging(level: str | int = "info", stream: IO | None = None, env: Mapping[str, str] | None = None,
                  journal: bool | None = None, queue_size: int = 10000, queued: bool = True,
                  repeat_window_s: float | None = 10.0) -> LoggingHandle:
    """Install the root handler (replacing one installed earlier by this function).

    ``stream``: default sys.stderr.  ``journal``: force the journald format on/off (default:
    detected from JOURNAL_STREAM).  ``queued``: write from a helper thread (default) or inline.
    ``repeat_window_s``: summarise repeated lines over this window (None: log every line).
    """
    stream = sys.stderr if stream is None else stream
    lvl = LEVELS[level] if isinstance(level, str) else int(level)
    use_journal = stream_is_journal(stream, env) if journal is None else journal
    writer = logging.StreamHandler(stream)
    writer.setFormatter(JournalFormatter() if use_journal else ConsoleFormatter())
    root = logging.getLogger()
    for h in list(root.handlers):
        if getattr(h, "_vsd_installed", False):
            root.removeHandler(h)
            h.close()
    listener = None
    if queued:
        handler: logging.Handler = DroppingQueueHandler(queue.Queue(maxsize=queue_size))
        listener = _Listener(handler.queue, writer, respect_handler_level=False)
        listener.start()
    else:
        handler = writer
    repeats = None
    if repeat_window_s:
        repeats = RepeatFilter(repeat_window_s)
        repeats.emit = handler.handle
        handler.addFilter(repeats)
    handler._vsd_installed = True  # type: ignore[attr-defined]
    root.addHandler(handler)
    root.setLevel(lvl)
    return LoggingHandle(handler, listener, use_journal, repeats)
