"""Camera frames out of the vision process for recording and viewing (issue 12).

The vision process offers each processed frame, with the measurement it gave, to a
shared-memory ring (vsd.runtime.channels.ShmRing) that the bus process drains.  Frames are
offered only while the bus process wants them (a shared-memory flag); a full ring drops the
frame and counts it (the vision loop never waits for the recorder).

Record: float64 header ``[seq, capture_s, height, width, channels, meas_n]``, then the encoded
measurement (``meas_n`` floats, vision.measurement.encode), then the pixels (uint8, row major,
BGR when 3 channels).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FRAME_HEADER = 6
FRAMES_CAPACITY = 12  # ~11 MB of 640x480 BGR: 0.4 s at 30 fps of slack for a recorder falling behind
FRAMES_MAX_BYTES = 64 << 20  # larger images get fewer slots (at least 2)


def frames_capacity(record_bytes: int) -> int:
    """Slots of the frame ring for records of ``record_bytes``: FRAMES_CAPACITY, fewer for big images."""
    return max(2, min(FRAMES_CAPACITY, FRAMES_MAX_BYTES // max(1, record_bytes)))


def frame_record_bytes(width: int, height: int, meas_n: int, channels: int = 3) -> int:
    return 8 * (FRAME_HEADER + meas_n) + width * height * channels


@dataclass
class RecordedFrame:
    """A frame as the bus process gets it: ``image`` (H,W) or (H,W,3) uint8, ``meas`` the
    encoded measurement record of this frame (float64, meas_n)."""

    seq: int
    capture_s: float
    image: np.ndarray
    meas: np.ndarray


class FrameOffer:
    """The vision process's end: ``offer(frame, meas_record, t0_ns)`` per processed frame."""

    def __init__(self, ring, wanted):
        self.ring = ring
        self.wanted = wanted
        self.offered = 0
        self._last_s = -1e9
        self._buf = np.zeros(ring.record_bytes, dtype=np.uint8)  # the record is assembled here
        self._head = self._buf[:8 * FRAME_HEADER].view(np.float64)

    def offer(self, image: np.ndarray, seq: int, capture_s: float, meas_record: np.ndarray) -> bool:
        if not self.wanted.is_set():
            return False
        interval = self.wanted.frame_interval_s
        if interval > 0.0 and capture_s - self._last_s < 0.999 * interval:
            return False  # the consumer wants fewer frames (a live view alone): not sent, not a drop
        self._last_s = capture_s
        if len(self.ring) >= self.ring.capacity:  # full: drop before copying anything
            self.ring.count_drop()
            return False
        img = np.ascontiguousarray(image, dtype=np.uint8)
        ch = 1 if img.ndim == 2 else img.shape[2]
        o = 8 * (FRAME_HEADER + meas_record.size)
        n = o + img.size
        if n > self._buf.size:
            self.ring.count_drop()  # an image larger than configured: counted, not sent
            return False
        self._head[:] = (seq, capture_s, img.shape[0], img.shape[1], ch, meas_record.size)
        self._buf[8 * FRAME_HEADER:o] = np.asarray(meas_record, dtype=np.float64).view(np.uint8)
        self._buf[o:n] = img.reshape(-1)
        self.offered += 1
        if not self.ring.push(self._buf[:n]):
            self.ring.count_drop()
            return False
        return True


def decode_frame(data: bytes) -> RecordedFrame:
    head = np.frombuffer(data, dtype=np.float64, count=FRAME_HEADER)
    seq, capture_s, h, w, ch, meas_n = (float(x) for x in head)
    h, w, ch, meas_n = int(h), int(w), int(ch), int(meas_n)
    meas = np.frombuffer(data, dtype=np.float64, count=meas_n, offset=8 * FRAME_HEADER).copy()
    off = 8 * (FRAME_HEADER + meas_n)
    px = np.frombuffer(data, dtype=np.uint8, count=h * w * ch, offset=off)
    image = px.reshape((h, w) if ch == 1 else (h, w, ch))
    return RecordedFrame(seq=int(seq), capture_s=capture_s, image=image, meas=meas)
