"""The state publication's zenoh attachment: a sequence number and the publication time.

16 bytes, little-endian: ``seq`` (uint64, 1 for the bus process's first state message) and
``pub_ns`` (int64, wall-clock ns, time.time_ns()).  A subscriber on the same clock gets the
publication-to-subscriber latency and counts lost messages from the gaps in ``seq``; a generic
zenoh client ignores it (the payload is the same JSON).  A restarted bus process starts again
at 1.
"""

from __future__ import annotations

import struct

_FORMAT = struct.Struct("<Qq")
SIZE = _FORMAT.size


def pack(seq: int, pub_ns: int) -> bytes:
    return _FORMAT.pack(seq, pub_ns)


def unpack(data: bytes) -> tuple[int, int] | None:
    """(seq, pub_ns), or None when ``data`` is not such an attachment."""
    if data is None or len(data) != SIZE:
        return None
    return _FORMAT.unpack(data)
