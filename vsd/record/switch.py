"""A shared-memory on/off word: the bus process says whether it wants per-cycle records and
frames (a recorder or a live view is active); the producers test it and never wait."""

from __future__ import annotations

import numpy as np

from vsd.runtime.slots import SharedBlock


class ShmSwitch(SharedBlock):
    def __init__(self, name: str | None = None):
        super().__init__(8, name)
        self._w = np.ndarray((1,), dtype=np.uint64, buffer=self._shm.buf)
        if self._owner:
            self._w[0] = 0

    def is_set(self) -> bool:
        w = self._w
        return w is not None and bool(w[0])  # a closed switch reads as off

    def set(self, on: bool = True) -> None:
        if self._w is not None:
            self._w[0] = 1 if on else 0

    def close(self) -> None:
        self._w = None  # type: ignore[assignment]
        self._release()
