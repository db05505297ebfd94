"""A shared-memory on/off word: the bus process says whether it wants per-cycle records and
frames (a recorder or a live view is active); the producers test it and never wait."""

from __future__ import annotations

import numpy as np

from vsd.runtime.slots import SharedBlock


class ShmSwitch(SharedBlock):
    """Word 0: on/off; word 1: the shortest interval between frames the consumer wants (us;
    0: every frame), so a live view alone at 15 Hz does not have 30 frames/s copied to it;
    word 2: controller snapshots asked for (a counter the recorder bumps at each new file,
    vsd/record/snapshot.py; the control thread answers when it moved)."""

    def __init__(self, name: str | None = None):
        super().__init__(24, name)
        self._w = np.ndarray((3,), dtype=np.uint64, buffer=self._shm.buf)
        if self._owner:
            self._w[:] = 0

    def is_set(self) -> bool:
        w = self._w
        return w is not None and bool(w[0])  # a closed switch reads as off

    def set(self, on: bool = True, frame_interval_s: float = 0.0) -> None:
        if self._w is not None:
            self._w[1] = int(max(0.0, frame_interval_s) * 1e6)
            self._w[0] = 1 if on else 0

    def request_snapshot(self) -> None:
        if self._w is not None:
            self._w[2] += 1

    @property
    def snapshot_requests(self) -> int:
        w = self._w
        return 0 if w is None else int(w[2])

    @property
    def frame_interval_s(self) -> float:
        w = self._w
        return 0.0 if w is None else int(w[1]) * 1e-6

    def close(self) -> None:
        self._w = None  # type: ignore[assignment]
        self._release()
