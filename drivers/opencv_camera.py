"""Camera backend on OpenCV ``VideoCapture``: V4L2 devices, GStreamer pipelines, video files.

A capture thread grabs frames as the device produces them and keeps only the newest one
(a latest-value slot: a slow consumer never builds a queue, and the frames it misses are counted
as drops).  Every frame carries:
  * ``stamp_ns``: the capture time on the context's monotonic clock: for V4L2 the kernel buffer
    timestamp when it is on that clock (checked per frame), else the instant ``grab()`` returned;
  * ``device_stamp_ns``: the backend's own stamp, ``CAP_PROP_POS_MSEC`` (V4L2: the kernel buffer
    timestamp; GStreamer: the buffer PTS; files: the media time), None where the backend has none;
  * ``seq``: +1 per frame the device delivered, so a gap of k in what ``read`` returns means
    k-1 frames were dropped by this driver (``stats()["dropped"]`` counts them).
Failures (``grab``/``retrieve`` returning False) are counted; ``max_consecutive_failures`` in a
row end the capture and ``read`` raises HardwareError saying so.  Video files can be played
paced at their frame rate (``realtime``, the default, so a file behaves like a live camera) and
looped.

Options (``[camera.options]``): ``source`` (device path such as "/dev/video0", a device index,
a video file, or a GStreamer pipeline ending in "appsink"), ``backend`` ("auto", "v4l2",
"gstreamer", "ffmpeg"), ``fourcc`` (e.g. "MJPG"), ``exposure`` ("auto" | "manual" | "keep"),
``exposure_value`` (device units, manual only), ``gain``, ``buffer_size``, ``grey``,
``realtime``, ``loop``, ``max_consecutive_failures``.  The resolution and frame rate come from
``[camera]`` (width, height, fps) and are requested from the device; a device that delivers
another size is refused at open (the intrinsics K are for the configured size).
"""

from __future__ import annotations

import os
import threading
import time

import cv2
import numpy as np

from vsd.config_reader import Section
from vsd.errors import ConfigError, HardwareError, Timeout
from vsd.interfaces import CameraInfo, Frame

_BACKENDS = {"auto": cv2.CAP_ANY, "v4l2": cv2.CAP_V4L2, "gstreamer": cv2.CAP_GSTREAMER, "ffmpeg": cv2.CAP_FFMPEG}


class EndOfStream(Exception):
    """The source has no more frames (end of a file or folder without ``loop``)."""


class CaptureCamera:
    """The capture thread and latest-frame slot shared by the file/device backends.

    Subclasses implement ``_start()`` (open the device, raise HardwareError), ``_grab()`` ->
    ``(image, device_stamp_ns, capture_ns or None)`` or None on a failed grab (raise EndOfStream
    at the end), and ``_stop()``.  ``capture_ns`` replaces the grab-return stamp when the backend
    knows better (a V4L2 buffer timestamp on the monotonic clock).  ``_pace_s`` (> 0) paces grabs at that period (files played as a live camera).
    """

    def __init__(self, info: CameraInfo, name: str, clock_ns=time.monotonic_ns, max_consecutive_failures: int = 30):
        self.info = info
        self.name = name
        self._clock_ns = clock_ns
        self._max_failures = max_consecutive_failures
        self._cond = threading.Condition()
        self._latest: Frame | None = None
        self._delivered_seq = -1
        self._thread: threading.Thread | None = None
        self._running = False
        self._error: str | None = None
        self._pace_s = 0.0
        self._closed = False
        self._counts = {"frames": 0, "dropped": 0, "failures": 0, "consecutive_failures": 0}

    # -- subclass hooks -------------------------------------------------------------------
    def _start(self) -> None:
        raise NotImplementedError

    def _grab(self):
        raise NotImplementedError

    def _stop(self) -> None:
        pass

    # -- interface ------------------------------------------------------------------------
    def open(self) -> None:
        if self._running:
            return
        self._error = None
        self._closed = False
        self._latest = None
        self._delivered_seq = -1
        self._start()
        self._running = True
        self._thread = threading.Thread(target=self._run, name=f"camera-{self.name}", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._closed = self._closed or self._thread is not None
        self._running = False
        t, self._thread = self._thread, None
        if t is not None:
            t.join(timeout=5.0)
        try:
            self._stop()
        except Exception:
            pass
        with self._cond:
            self._cond.notify_all()

    def read(self, timeout_s: float) -> Frame:
        """The newest frame not yet delivered; blocks up to ``timeout_s`` (Timeout)."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                if self._closed:
                    raise HardwareError(f"camera {self.name}: closed")
                f = self._latest
                if f is not None and f.seq > self._delivered_seq:
                    return self._deliver(f)
                if self._error is not None:
                    raise HardwareError(self._error)
                if not self._running:
                    raise HardwareError(f"camera {self.name}: {'closed' if self._closed else 'read before open()'}")
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise Timeout(f"camera {self.name}: no frame within {timeout_s:g} s")
                self._cond.wait(remaining)

    def read_latest(self, max_age_s: float) -> Frame | None:
        """The newest frame if younger than ``max_age_s`` (on the stamp clock), else None."""
        with self._cond:
            f = self._latest
            if f is None or (self._clock_ns() - f.stamp_ns) > max_age_s * 1e9:
                return None
            if f.seq > self._delivered_seq:
                self._deliver(f)
            return f

    def stats(self) -> dict:
        """Counters: frames grabbed, dropped (never delivered), failures (total, in a row)."""
        with self._cond:
            return dict(self._counts, delivered_seq=self._delivered_seq, error=self._error)

    def _deliver(self, f: Frame) -> Frame:
        if self._delivered_seq >= 0:
            self._counts["dropped"] += f.seq - self._delivered_seq - 1
        else:
            self._counts["dropped"] += f.seq  # frames before the first read
        self._delivered_seq = f.seq
        return f

    # -- capture thread ---------------------------------------------------------------------
    def _run(self) -> None:
        seq = 0
        next_t = time.monotonic()
        try:
            while self._running:
                if self._pace_s > 0:
                    delay = next_t - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                    next_t = max(next_t + self._pace_s, time.monotonic() - self._pace_s)
                try:
                    got = self._grab()
                except EndOfStream as exc:
                    self._fail_fatal(f"camera {self.name}: {exc}")
                    return
                stamp = self._clock_ns()
                with self._cond:
                    if got is None:
                        self._counts["failures"] += 1
                        self._counts["consecutive_failures"] += 1
                        if self._counts["consecutive_failures"] >= self._max_failures:
                            self._error = (f"camera {self.name}: {self._counts['consecutive_failures']} "
                                           f"consecutive capture failures")
                            self._cond.notify_all()
                            return
                        continue
                    image, device_stamp_ns, capture_ns = got
                    if capture_ns is not None:
                        stamp = capture_ns
                    self._counts["consecutive_failures"] = 0
                    self._counts["frames"] += 1
                    last = self._latest
                    if last is not None and stamp <= last.stamp_ns:
                        stamp = last.stamp_ns + 1  # strictly increasing even on a coarse clock
                    self._latest = Frame(image=image, seq=seq, stamp_ns=stamp, device_stamp_ns=device_stamp_ns)
                    seq += 1
                    self._cond.notify_all()
                if self._pace_s <= 0:
                    time.sleep(0)  # let consumers take the GIL between back-to-back grabs
        except Exception as exc:  # a backend exception ends the capture with one clear line
            self._fail_fatal(f"camera {self.name}: capture failed: {type(exc).__name__}: {exc}")
        finally:
            self._running = False

    def _fail_fatal(self, message: str) -> None:
        with self._cond:
            self._error = message
            self._cond.notify_all()


def _looks_like_pipeline(source: str) -> bool:
    return "!" in source


class OpenCVCamera(CaptureCamera):
    """cv2.VideoCapture backend (see the module docstring for options)."""

    def __init__(self, info: CameraInfo, source, backend: str = "auto", fourcc: str = "", exposure: str = "keep",
                 exposure_value: float | None = None, gain: float | None = None, buffer_size: int = 0,
                 grey: bool = False, realtime: bool = True, loop: bool = False,
                 max_consecutive_failures: int = 30, clock_ns=time.monotonic_ns):
        super().__init__(info, str(source), clock_ns, max_consecutive_failures)
        self.source = source
        self.backend = backend
        self.fourcc = fourcc
        self.exposure = exposure
        self.exposure_value = exposure_value
        self.gain = gain
        self.buffer_size = buffer_size
        self.grey = grey
        self.realtime = realtime
        self.loop = loop
        self._cap = None
        self._is_file = False
        self._device_clock_monotonic = False
        self.applied: dict = {}

    @classmethod
    def from_config(cls, options: dict, context) -> "OpenCVCamera":
        s = Section(options, context.section)
        src = s.raw("source", None)
        if src is None:
            raise ConfigError(s.key("source"), "is required (a device like /dev/video0, an index, a file or a pipeline)")
        if isinstance(src, bool) or not isinstance(src, (str, int)) or (isinstance(src, int) and src < 0):
            raise ConfigError(s.key("source"), f"must be a device path, index, file or GStreamer pipeline, got {src!r}")
        backend = s.str("backend", "auto", choices=list(_BACKENDS))
        fourcc = s.str("fourcc", "")
        if fourcc and len(fourcc) != 4:
            raise ConfigError(s.key("fourcc"), f"must be 4 characters (e.g. MJPG), got {fourcc!r}")
        exposure = s.str("exposure", "keep", choices=("keep", "auto", "manual"))
        exposure_value = s.float("exposure_value", -1.0) if s.has("exposure_value") else None
        if exposure == "manual" and exposure_value is None:
            raise ConfigError(s.key("exposure_value"), "is required with exposure = \"manual\"")
        gain = s.float("gain", 0.0, lo=0.0) if s.has("gain") else None
        cam = cls(_camera_info(context), src, backend, fourcc, exposure, exposure_value, gain,
                  buffer_size=s.int("buffer_size", 0, lo=0, hi=64), grey=s.bool("grey", False),
                  realtime=s.bool("realtime", True), loop=s.bool("loop", False),
                  max_consecutive_failures=s.int("max_consecutive_failures", 30, lo=1, hi=100000),
                  clock_ns=context.clock_ns)
        s.finish()
        return cam

    # -- CaptureCamera hooks ----------------------------------------------------------------
    def _start(self) -> None:
        src = self.source
        api = _BACKENDS[self.backend]
        if isinstance(src, str) and src.isdigit():
            src = int(src)
        what = "device"
        if isinstance(src, str) and _looks_like_pipeline(src):
            what = "pipeline"
            if self.backend not in ("auto", "gstreamer"):
                raise HardwareError(f"camera {self.name}: a GStreamer pipeline needs backend gstreamer")
            api = cv2.CAP_GSTREAMER
            if not _gstreamer_available():
                raise HardwareError(f"camera: this OpenCV build cannot run GStreamer pipelines "
                                    f"(no GStreamer in cv2.getBuildInformation()): {self.name}")
        elif isinstance(src, str):
            if not os.path.exists(src):
                kind = "device" if src.startswith("/dev/") else "file"
                raise HardwareError(f"camera: cannot open {src}: no such {kind}")
            self._is_file = not src.startswith("/dev/")
            what = "file" if self._is_file else "device"
        cap = _quiet_open(src, api)
        if not cap.isOpened():
            cap.release()
            raise HardwareError(f"camera: cannot open {what} {self.name} with OpenCV backend {self.backend}")
        self._cap = cap
        try:
            self._configure(cap)
        except BaseException:
            cap.release()
            self._cap = None
            raise
        self._pace_s = 1.0 / self._file_fps() if self._is_file and self.realtime else 0.0
        # V4L2 buffer stamps (CAP_PROP_POS_MSEC) are CLOCK_MONOTONIC for UVC and most drivers: the
        # better capture time when plausible on our clock (v4l2_capture_ns checks it per frame)
        self._device_clock_monotonic = not self._is_file and cap.getBackendName() == "V4L2"

    def _file_fps(self) -> float:
        fps = self._cap.get(cv2.CAP_PROP_FPS)
        return fps if fps and np.isfinite(fps) and fps > 0 else self.info.fps

    def _configure(self, cap) -> None:
        info = self.info
        if not self._is_file:
            if self.fourcc:
                cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*self.fourcc))
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, info.width)
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, info.height)
            cap.set(cv2.CAP_PROP_FPS, info.fps)
            if self.buffer_size:
                cap.set(cv2.CAP_PROP_BUFFERSIZE, self.buffer_size)
            if self.exposure != "keep":
                # V4L2 through OpenCV takes the V4L2 menu values: 1 = manual, 3 = aperture priority
                cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, 1 if self.exposure == "manual" else 3)
                if self.exposure == "manual":
                    cap.set(cv2.CAP_PROP_EXPOSURE, float(self.exposure_value))
            if self.gain is not None:
                cap.set(cv2.CAP_PROP_GAIN, float(self.gain))
        w = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        h = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        self.applied = {"width": w, "height": h, "fps": cap.get(cv2.CAP_PROP_FPS),
                        "auto_exposure": cap.get(cv2.CAP_PROP_AUTO_EXPOSURE),
                        "exposure": cap.get(cv2.CAP_PROP_EXPOSURE), "backend": cap.getBackendName()}
        if (w, h) != (0, 0) and (w, h) != (info.width, info.height):
            raise HardwareError(f"camera {self.name} delivers {w}x{h}, the config says "
                                f"{info.width}x{info.height} (camera.width/height and the intrinsics)")

    def _grab(self):
        cap = self._cap
        if not cap.grab():
            if self._is_file:
                if self.loop and cap.get(cv2.CAP_PROP_FRAME_COUNT) > 0:
                    cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                    if cap.grab():
                        return self._retrieve(cap)
                raise EndOfStream(f"end of {self.name} after {self._counts['frames']} frames")
            return None
        return self._retrieve(cap)

    def _retrieve(self, cap):
        device_ms = cap.get(cv2.CAP_PROP_POS_MSEC)
        ok, image = cap.retrieve()
        if not ok or image is None:
            return None
        if self.grey and image.ndim == 3:
            image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        if image.shape[0] != self.info.height or image.shape[1] != self.info.width:
            return None  # a frame of the wrong size is a failed frame, never passed on
        device_ns = int(round(device_ms * 1e6)) if device_ms and np.isfinite(device_ms) and device_ms > 0 else (
            0 if self._is_file and device_ms == 0 else None)
        capture_ns = None
        if self._device_clock_monotonic and device_ns is not None:
            capture_ns = v4l2_capture_ns(device_ns, self._clock_ns())
        return image, device_ns, capture_ns

    def _stop(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


def v4l2_capture_ns(device_ns: int, now_ns: int, window_ns: int = 1_000_000_000) -> int | None:
    """The V4L2 buffer stamp as the capture time if it is plausible on our monotonic clock
    (not in the future, at most ``window_ns`` old); None otherwise (a driver on another clock)."""
    age = now_ns - device_ns
    return device_ns if 0 <= age <= window_ns else None


def _camera_info(context) -> CameraInfo:
    cfg = getattr(context, "config", None)
    if cfg is None:
        raise ConfigError("camera", "the camera driver needs the [camera] section (width, height, fps, K)")
    c = cfg.camera
    return CameraInfo(width=c.width, height=c.height, fps=c.fps, K=c.K, dist=c.dist)


def _gstreamer_available() -> bool:
    for line in cv2.getBuildInformation().splitlines():
        if "GStreamer" in line:
            return "YES" in line.upper()
    return False


def _quiet_open(src, api):
    """VideoCapture without OpenCV's own WARN lines (our error is the one line the user sees)."""
    try:
        old = cv2.utils.logging.getLogLevel()
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    except AttributeError:
        old = None
    try:
        return cv2.VideoCapture(src, api)
    finally:
        if old is not None:
            cv2.utils.logging.setLogLevel(old)
