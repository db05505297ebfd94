"""Journald-friendly logging to stdout/stderr, never blocking the caller.

Under systemd, stderr is a stream to journald (``$JOURNAL_STREAM`` names its device:inode).
Then each line is written as ``<P>logger: message`` where ``<P>`` is the syslog priority that
journald parses (sd-daemon(3)), with no timestamp (the journal adds its own), and every line
of a multi-line record (a traceback) carries the prefix so it keeps its priority.  On a
terminal or a file the format is ``2026-01-01 12:00:00.123 WARNING vsd.loop: message``.

Records go through a bounded queue to one writer thread, so a logging call (even from the
control thread) never waits for I/O; when the queue is full the record is dropped and counted.
"""

from __future__ import annotations

import logging
import logging.handlers
import os
import queue
import sys
from typing import IO, Mapping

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


class _Listener(logging.handlers.QueueListener):
    def enqueue_sentinel(self) -> None:
        # The queue may be full (records are being dropped): wait for room instead of failing.
        try:
            self.queue.put(self._sentinel, timeout=5.0)
        except queue.Full:
            pass


class LoggingHandle:
    """What :func:`setup_logging` installed; ``close()`` flushes and removes it."""

    def __init__(self, handler: logging.Handler, listener: logging.handlers.QueueListener | None,
                 journal: bool):
        self.handler = handler
        self.listener = listener
        self.journal = journal

    @property
    def dropped(self) -> int:
        return getattr(self.handler, "dropped", 0)

    def close(self) -> None:
        root = logging.getLogger()
        root.removeHandler(self.handler)
        if self.listener is not None:
            self.listener.stop()  # drains what is queued
            for h in self.listener.handlers:
                h.flush()
        self.handler.close()


def setup_logging(level: str | int = "info", stream: IO | None = None, env: Mapping[str, str] | None = None,
                  journal: bool | None = None, queue_size: int = 10000, queued: bool = True) -> LoggingHandle:
    """Install the root handler (replacing one installed earlier by this function).

    ``stream``: default sys.stderr.  ``journal``: force the journald format on/off (default:
    detected from JOURNAL_STREAM).  ``queued``: write from a helper thread (default) or inline.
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
    handler._vsd_installed = True  # type: ignore[attr-defined]
    root.addHandler(handler)
    root.setLevel(lvl)
    return LoggingHandle(handler, listener, use_journal)
