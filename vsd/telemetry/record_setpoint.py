"""The ``record`` setpoint (issue 12): start and stop the MCAP recording of a running daemon.

``vsd/<name>/setpoint/record`` with payload ``start`` (record.path, or the next free
stem.N.mcap, or a time-stamped name in record.dir), ``stop``, or a bare file name ending in
``.mcap`` (created in record.dir; never a path, never an existing file).  Validated in the bus
process like every setpoint; a rejection says why.  Every setpoint and its reply (this one and
those of vsd.telemetry.setpoints) is also handed to the recorder (topic /vsd/setpoints).
"""

from __future__ import annotations

import os
import re

from vsd.telemetry.setpoints import EMPTY, Rejected, _Plain, decode_payload, describe

_NAME_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.+\-]{0,120}\.mcap")
FIELD = "record"
HELP = ("record: start | stop | <file name>.mcap  (start or stop the MCAP recording; a name is "
        "created in record.dir and must not exist)")


def parse_record(value) -> tuple[str, str | None]:
    """('start', name or None) or ('stop', None); Rejected otherwise."""
    if isinstance(value, (str, _Plain)) and not isinstance(value, bool):
        text = str(value)
        if text in ("start", "stop"):
            return text, None
        if text.endswith(".mcap"):
            if os.sep in text or "/" in text or not _NAME_RE.fullmatch(text) or text.startswith(".."):
                raise Rejected(f"record: {describe(value)} is not a bare file name "
                               "(letters, digits, _ . + -; no directory)")
            return "start", text
    if value is EMPTY:
        raise Rejected("record needs start, stop or a file name ending in .mcap")
    raise Rejected(f"record takes start, stop or a file name ending in .mcap, got {describe(value)}")


class RecordingSetpoints:
    """Wraps a SetpointHandler: ``record`` is handled here against ``service``
    (vsd.record.service.RecordService, None: no recorder in this daemon); every reply is
    passed to ``service.on_setpoint``."""

    def __init__(self, inner, service):
        self.inner = inner
        self.service = service

    def handle(self, field: str, payload: bytes, via: str = "query") -> dict:
        if field == FIELD:
            reply = self._record(payload)
        else:
            reply = self.inner.handle(field, payload, via)
        if self.service is not None:
            try:
                self.service.on_setpoint(field if isinstance(field, str) else repr(field), payload, via, reply)
            except Exception:
                pass
        return reply

    def _record(self, payload: bytes) -> dict:
        try:
            action, name = parse_record(decode_payload(payload))
            if self.service is None:
                raise Rejected("this daemon has no recorder (telemetry disabled)")
            if action == "stop":
                try:
                    files = self.service.stop_recording()
                except RuntimeError as exc:
                    raise Rejected(f"record stop: {exc}") from None
                return {"applied": True, "reason": f"recording stopped ({files[-1] if files else '-'})",
                        "field": FIELD, "value": files}
            if self.service.recorder.active:
                raise Rejected(f"record start: already recording to {self.service.recorder.current} (stop first)")
            path = self.service.default_path(name)
            if os.path.exists(path):
                raise Rejected(f"record start: {path} exists (never overwritten)")
            try:
                path = self.service.start_recording(name)
            except (OSError, RuntimeError) as exc:
                raise Rejected(f"record start: cannot open {path}: {' '.join(str(exc).split())[:160]}") from None
            return {"applied": True, "reason": f"recording to {path}", "field": FIELD, "value": path}
        except Rejected as exc:
            return {"applied": False, "reason": str(exc), "field": FIELD, "value": None}
        except Exception as exc:  # never crash the bus
            return {"applied": False, "reason": f"record: {type(exc).__name__}: {exc}", "field": FIELD, "value": None}
