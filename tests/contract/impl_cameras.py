"""Camera backends for the camera contract suite, on generated media (no camera here):
the OpenCV backend on an MJPG video file (played paced at its frame rate, looped) and the
image-folder backend on a folder of PNGs.  A real V4L2 device runs when ``VSD_CAMERA_DEVICE``
names it (e.g. /dev/video0, at ``VSD_CAMERA_SIZE``, default 640x480)."""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from contextlib import contextmanager

from tests.contract.harness import CameraImpl
from vsd.config import load_config
from vsd.registry import DriverContext, camera_driver_class

W, H, FPS = 160, 120, 30.0


def _config(width=W, height=H, fps=FPS):
    # The focal length scales with the image (600 px at the default 640x480), so the embedded
    # goal view of the target stays inside the image (the config refuses a goal outside it).
    f = 600.0 * width / 640.0
    return load_config(None, {"camera": {"width": width, "height": height, "fps": fps, "fx": f, "fy": f,
                                         "cx": (width - 1) / 2, "cy": (height - 1) / 2}})


def write_video(path: str, n: int = 30, width: int = W, height: int = H, fps: float = FPS) -> None:
    """An MJPG .avi whose frame k shows k as a moving bar (seeded content, deterministic)."""
    import cv2
    import numpy as np

    w = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), fps, (width, height))
    try:
        for k in range(n):
            im = np.full((height, width, 3), 40, np.uint8)
            x = (k * 5) % width
            im[:, x:x + 4] = 230
            w.write(im)
    finally:
        w.release()


def write_folder(folder: str, n: int = 20, width: int = W, height: int = H) -> None:
    import cv2
    import numpy as np

    for k in range(n):
        im = np.full((height, width), 30 + 10 * (k % 20), np.uint8)
        cv2.imwrite(os.path.join(folder, f"frame_{1000000 + k * 33333:09d}.png"), im)


@contextmanager
def make_opencv_file():
    d = tempfile.mkdtemp(prefix="vsd-cam-")
    try:
        path = os.path.join(d, "clip.avi")
        write_video(path)
        cfg = _config()
        ctx = DriverContext(section="camera.options", clock_ns=time.monotonic_ns, config=cfg)
        yield camera_driver_class("opencv").from_config({"source": path, "loop": True}, ctx), time.sleep
    finally:
        shutil.rmtree(d, ignore_errors=True)


@contextmanager
def make_image_folder():
    d = tempfile.mkdtemp(prefix="vsd-cam-")
    try:
        write_folder(d)
        cfg = _config()
        ctx = DriverContext(section="camera.options", clock_ns=time.monotonic_ns, config=cfg)
        yield camera_driver_class("image-folder").from_config(
            {"path": d, "loop": True, "name_stamp_unit": "us"}, ctx), time.sleep
    finally:
        shutil.rmtree(d, ignore_errors=True)


@contextmanager
def make_v4l2():
    w, h = (int(x) for x in os.environ.get("VSD_CAMERA_SIZE", "640x480").split("x"))
    cfg = _config(w, h, 30.0)
    ctx = DriverContext(section="camera.options", clock_ns=time.monotonic_ns, config=cfg)
    yield camera_driver_class("opencv").from_config(
        {"source": os.environ["VSD_CAMERA_DEVICE"], "backend": "v4l2"}, ctx), time.sleep


CAMERA_IMPLEMENTATIONS = [
    CameraImpl(name="opencv-file", make=make_opencv_file),
    CameraImpl(name="image-folder", make=make_image_folder),
    CameraImpl(name="opencv-v4l2", make=make_v4l2,
               skip_reason=None if os.environ.get("VSD_CAMERA_DEVICE") else
               "set VSD_CAMERA_DEVICE=/dev/video0 to run on a real camera"),
]
