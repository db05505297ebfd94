"""Camera backend on a folder of images (recorded sequences, calibration sets, CI).

Images matching ``pattern`` (default "*.png", also jpg/bmp/tif with a matching pattern) are
played in name order, paced at ``[camera].fps`` (``realtime``, default) or as fast as they are
read, optionally looped.  Same frame semantics as the OpenCV backend (capture thread,
newest-frame slot, drops counted, monotonic stamps, +1 ``seq`` per image in the folder).
``device_stamp_ns``: parsed from the last number in each file name when ``name_stamp_unit`` is
"ns", "us", "ms" or "s" (recordings named by their capture time), else None.  An unreadable or
wrongly sized image is a counted failure and is skipped (``seq`` numbers the images produced);
``max_consecutive_failures`` in a row end the capture with one clear error.
"""

from __future__ import annotations

import re
import time
from pathlib import Path

import cv2

from vsd.config_reader import Section
from vsd.errors import ConfigError, HardwareError
from vsd.drivers.opencv_camera import CaptureCamera, EndOfStream, _camera_info

_UNITS = {"ns": 1, "us": 1_000, "ms": 1_000_000, "s": 1_000_000_000}
_NUMBER = re.compile(r"(\d+(?:\.\d+)?)(?!.*\d)")


class ImageFolderCamera(CaptureCamera):
    def __init__(self, info, folder: str, pattern: str = "*.png", realtime: bool = True, loop: bool = False,
                 grey: bool = False, name_stamp_unit: str = "none", max_consecutive_failures: int = 30,
                 clock_ns=time.monotonic_ns):
        super().__init__(info, folder, clock_ns, max_consecutive_failures)
        self.folder = Path(folder)
        self.pattern = pattern
        self.realtime = realtime
        self.loop = loop
        self.grey = grey
        self.name_stamp_unit = name_stamp_unit
        self._files: list[Path] = []
        self._index = 0

    @classmethod
    def from_config(cls, options: dict, context) -> "ImageFolderCamera":
        s = Section(options, context.section)
        path = s.str("path")
        cam = cls(_camera_info(context), path, pattern=s.str("pattern", "*.png"),
                  realtime=s.bool("realtime", True), loop=s.bool("loop", False), grey=s.bool("grey", False),
                  name_stamp_unit=s.str("name_stamp_unit", "none", choices=("none", *_UNITS)),
                  max_consecutive_failures=s.int("max_consecutive_failures", 30, lo=1, hi=100000),
                  clock_ns=context.clock_ns)
        s.finish()
        if not path:
            raise ConfigError(f"{context.section}.path", "must name a folder of images")
        return cam

    def _start(self) -> None:
        if not self.folder.is_dir():
            raise HardwareError(f"camera: cannot open {self.folder}: no such folder")
        self._files = sorted(p for p in self.folder.glob(self.pattern) if p.is_file())
        if not self._files:
            raise HardwareError(f"camera: no images matching {self.pattern!r} in {self.folder}")
        self._index = 0
        self._pace_s = 1.0 / self.info.fps if self.realtime else 0.0

    def _grab(self):
        if self._index >= len(self._files):
            if not self.loop:
                raise EndOfStream(f"end of {self.folder} after {len(self._files)} images")
            self._index = 0
        path = self._files[self._index]
        self._index += 1
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE if self.grey else cv2.IMREAD_COLOR)
        if image is None or image.shape[:2] != (self.info.height, self.info.width):
            return None
        return image, self._name_stamp(path), None

    def _name_stamp(self, path: Path) -> int | None:
        if self.name_stamp_unit == "none":
            return None
        m = _NUMBER.search(path.stem)
        return int(round(float(m.group(1)) * _UNITS[self.name_stamp_unit])) if m else None
