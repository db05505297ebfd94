"""The MCAP recorder (foxglove-sdk's writer): one file at a time, rotation by size and time,
chunks ended at least every ``flush_s`` so a killed process loses at most about that much.

Every file starts with the ``vsd`` and ``config`` metadata records and is readable alone
(the SDK writes the schema and channel records again in each new file).  Runs in the bus
process; :meth:`Recorder.tick` is called by the service thread a few times a second.
"""

from __future__ import annotations

import os
import time

from vsd.record.channels import ChannelSet


def numbered(path: str, index: int) -> str:
    """The ``index``-th file of a recording: ``path`` itself, then stem.1.mcap, stem.2.mcap..."""
    if index == 0:
        return path
    stem = path[:-len(".mcap")] if path.endswith(".mcap") else path
    return f"{stem}.{index}.mcap"


class Recorder:
    """``Recorder(rcfg, metadata)``; ``start(path)``, ``tick()``, ``stop()``.  ``metadata``:
    ``{name: {key: str}}`` written at the head of every file (``file_index`` added to ``vsd``)."""

    def __init__(self, rcfg, metadata: dict[str, dict[str, str]]):
        import foxglove

        self.rcfg = rcfg
        self.metadata = metadata
        self.ctx = foxglove.Context()
        self.channels = ChannelSet(self.ctx, rcfg.images, snapshots=True)
        self.writer = None
        self.path: str | None = None  # the first file of the current recording
        self.current: str | None = None  # the file being written
        self.index = 0
        self.files: list[str] = []
        self.opened_at = 0.0
        self.flushed_at = 0.0
        self.new_file = False  # set on open: the next frame sends the calibration again
        self.snapshot_wanted = False  # set on open: ask the control thread for its state

    @property
    def active(self) -> bool:
        return self.writer is not None

    def start(self, path: str) -> str:
        """Open ``path`` (must not exist); returns the path.  Raises OSError/RuntimeError."""
        if self.writer is not None:
            raise RuntimeError(f"already recording to {self.current}")
        self.path, self.index = path, 0
        self._open(path)
        return path

    def _open(self, path: str) -> None:
        import foxglove
        from foxglove.mcap import MCAPCompression, MCAPWriteOptions

        if os.path.exists(path):
            raise FileExistsError(f"{path} exists")
        compression = {"zstd": MCAPCompression.Zstd, "lz4": MCAPCompression.Lz4,
                       "none": None}[self.rcfg.compression]
        opts = MCAPWriteOptions(chunk_size=self.rcfg.chunk_kb * 1024, compression=compression,
                                compression_threads=0)
        w = foxglove.open_mcap(path, context=self.ctx, writer_options=opts)
        for name, md in self.metadata.items():
            md = dict(md, file_index=str(self.index)) if name == "vsd" else md
            w.write_metadata(name, md)
        self.writer, self.current = w, path
        self.files.append(path)
        self.opened_at = self.flushed_at = time.monotonic()
        self.new_file = self.snapshot_wanted = True

    def tick(self) -> None:
        """Flush (end the chunk) every ``flush_s``; rotate past ``rotate_mb`` or ``rotate_s``."""
        w = self.writer
        if w is None:
            return
        now = time.monotonic()
        r = self.rcfg
        if now - self.flushed_at >= r.flush_s:
            w.flush()
            self.flushed_at = now
        too_big = r.rotate_mb > 0 and self._size() >= r.rotate_mb * 1e6
        too_old = r.rotate_s > 0 and now - self.opened_at >= r.rotate_s
        if too_big or too_old:
            self.writer = None
            w.close()
            self.index += 1
            self._open(self._free(numbered(self.path, self.index)))

    def _free(self, path: str) -> str:
        while os.path.exists(path):  # never overwrite: skip to the next free number
            self.index += 1
            path = numbered(self.path, self.index)
        return path

    def _size(self) -> int:
        try:
            return os.path.getsize(self.current)
        except OSError:
            return 0

    def stop(self) -> list[str]:
        """Close the current file (summary and footer written); returns the files of this recording."""
        w, self.writer = self.writer, None
        if w is not None:
            w.close()
        files = [f for f in self.files]
        return files

    def status(self) -> dict:
        return {"recording": self.active, "file": self.current, "files": list(self.files),
                "bytes": self._size() if self.active else None}

    def close(self) -> None:
        self.stop()
        self.channels.close()
