"""The measurement the processing stage hands to the control thread, and its flat encoding.

Stamps in the record are seconds since the daemon's time origin ``t0`` (float64 keeps
nanosecond resolution for ~100 days and sub-microsecond for decades), so the record is a plain
float64 array that fits a shared-memory seqlock slot.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_HEADER = 12  # valid, seq, capture_s, done_s, quality, proc_s, frames, dropped, processed, iterations, lost_reason, n


@dataclass
class Measurement:
    """``points_px`` (N,2) pixels in target order; ``Z`` (N,) depths (m); ``c_T_o`` (4,4) or
    None; ``capture_s``/``done_s``: frame exposure and processing-done times (s since t0);
    ``valid``: False when the target was not found (then only the counters mean something)."""

    valid: bool
    seq: int
    capture_s: float
    done_s: float
    points_px: np.ndarray
    Z: np.ndarray
    c_T_o: np.ndarray | None
    quality: float = 0.0
    processing_s: float = 0.0
    frames: int = 0
    frames_dropped: int = 0
    frames_processed: int = 0
    iterations: int = 0


def record_size(n_points: int) -> int:
    return _HEADER + 3 * n_points + 16


def encode(m: Measurement, n_points: int, out: np.ndarray | None = None) -> np.ndarray:
    out = np.zeros(record_size(n_points)) if out is None else out
    out[:_HEADER] = (1.0 if m.valid else 0.0, m.seq, m.capture_s, m.done_s, m.quality, m.processing_s,
                     m.frames, m.frames_dropped, m.frames_processed, m.iterations, 0.0, n_points)
    if m.valid:
        out[_HEADER:_HEADER + 2 * n_points] = m.points_px.reshape(-1)
        out[_HEADER + 2 * n_points:_HEADER + 3 * n_points] = m.Z
        out[_HEADER + 3 * n_points:] = (m.c_T_o if m.c_T_o is not None else np.full((4, 4), np.nan)).reshape(-1)
    return out


def decode(rec: np.ndarray) -> Measurement:
    n = int(rec[11])
    valid = rec[0] > 0.5
    pts = rec[_HEADER:_HEADER + 2 * n].reshape(n, 2).copy()
    Z = rec[_HEADER + 2 * n:_HEADER + 3 * n].copy()
    T = rec[_HEADER + 3 * n:_HEADER + 3 * n + 16].reshape(4, 4).copy()
    return Measurement(valid=valid, seq=int(rec[1]), capture_s=float(rec[2]), done_s=float(rec[3]),
                       points_px=pts, Z=Z, c_T_o=None if np.isnan(T[0, 0]) else T,
                       quality=float(rec[4]), processing_s=float(rec[5]), frames=int(rec[6]),
                       frames_dropped=int(rec[7]), frames_processed=int(rec[8]), iterations=int(rec[9]))
