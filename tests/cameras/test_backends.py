"""Camera backends on generated media: stamps, sequence numbers, drops, failures, errors."""

import os
import time

import cv2
import numpy as np
import pytest

from tests.contract.impl_cameras import FPS, H, W, _config, write_folder, write_video
from vsd.errors import ConfigError, HardwareError, Timeout
from vsd.registry import DriverContext, camera_driver_class

pytestmark = pytest.mark.timeout(30)


def make(kind, **options):
    ctx = DriverContext(section="camera.options", clock_ns=time.monotonic_ns, config=_config())
    return camera_driver_class(kind).from_config(options, ctx)


def read_until_end(cam, slow_s=0.0):
    frames = []
    while True:
        try:
            frames.append(cam.read(timeout_s=2.0))
        except HardwareError as exc:
            if "end of" in str(exc):
                return frames
            raise
        if slow_s:
            time.sleep(slow_s)


def check_sequence(frames, stats):
    seqs = [f.seq for f in frames]
    stamps = [f.stamp_ns for f in frames]
    assert all(b > a for a, b in zip(stamps, stamps[1:])), "stamps must increase"
    gaps = sum(b - a - 1 for a, b in zip(seqs, seqs[1:])) + seqs[0]
    assert gaps == stats["dropped"], (seqs, stats)


@pytest.fixture
def video(tmp_path):
    path = str(tmp_path / "clip.avi")
    write_video(path, n=30)
    return path


def test_file_paced_at_its_frame_rate_with_media_time_stamps(video):
    cam = make("opencv", source=video)
    cam.open()
    try:
        t0 = time.monotonic()
        frames = read_until_end(cam)
        elapsed = time.monotonic() - t0
    finally:
        cam.close()
    assert 0.8 < elapsed < 2.0  # 30 frames at 30 fps, played like a live camera
    assert len(frames) >= 28 and cam.stats()["failures"] == 0
    check_sequence(frames, cam.stats())
    for f in frames:  # the backend's own stamp: media time of frame seq
        assert f.device_stamp_ns == pytest.approx(f.seq * 1e9 / FPS, abs=1e6)
        assert f.image.shape == (H, W, 3) and f.image.dtype == np.uint8
    dt = np.diff([f.stamp_ns for f in frames]) / 1e9
    assert np.median(dt) == pytest.approx(1 / FPS, rel=0.3)


def test_slow_consumer_sees_gaps_equal_to_counted_drops(video):
    cam = make("opencv", source=video, realtime=False, grey=True)  # grabs as fast as it can
    cam.open()
    try:
        frames = read_until_end(cam, slow_s=0.01)
    finally:
        cam.close()
    st = cam.stats()
    assert st["dropped"] > 0 and st["frames"] == 30
    check_sequence(frames, st)
    assert frames[0].image.ndim == 2


def test_read_latest_never_blocks_and_honours_age(video):
    cam = make("opencv", source=video, loop=True)
    cam.open()
    try:
        f = cam.read(timeout_s=2.0)
        t = time.monotonic()
        latest = cam.read_latest(max_age_s=1.0)
        assert time.monotonic() - t < 0.01
        assert latest is not None and latest.seq >= f.seq
        assert cam.read_latest(max_age_s=0.0) is None  # nothing is younger than 0 s
    finally:
        cam.close()
    cam.close()


def _one_error_line(capfd, exc):
    msg = str(exc.value)
    assert "\n" not in msg and msg
    out, err = capfd.readouterr()
    assert "WARN" not in err and "WARN" not in out  # OpenCV's own noise is kept out
    return msg


def test_missing_file_and_device_give_one_clear_line(capfd, tmp_path):
    with pytest.raises(HardwareError) as exc:
        make("opencv", source=str(tmp_path / "missing.avi")).open()
    assert _one_error_line(capfd, exc) == f"camera: cannot open {tmp_path / 'missing.avi'}: no such file"
    with pytest.raises(HardwareError) as exc:
        make("opencv", source="/dev/video97", backend="v4l2").open()
    assert _one_error_line(capfd, exc) == "camera: cannot open /dev/video97: no such device"
    with pytest.raises(HardwareError) as exc:
        make("image-folder", path=str(tmp_path / "nope")).open()
    assert "no such folder" in _one_error_line(capfd, exc)
    with pytest.raises(HardwareError) as exc:
        make("opencv", source="videotestsrc ! videoconvert ! appsink").open()
    assert "GStreamer" in _one_error_line(capfd, exc) or "cannot open" in str(exc.value)


def test_not_a_video_and_wrong_size_are_refused(tmp_path):
    bogus = tmp_path / "bogus.avi"
    bogus.write_bytes(b"not a video at all" * 100)
    with pytest.raises(HardwareError, match="cannot open file"):
        make("opencv", source=str(bogus)).open()
    big = str(tmp_path / "big.avi")
    write_video(big, n=5, width=320, height=240)
    with pytest.raises(HardwareError, match="delivers 320x240, the config says 160x120"):
        make("opencv", source=big).open()


def test_config_errors_name_the_key():
    with pytest.raises(ConfigError, match="camera.options.source"):
        make("opencv")
    with pytest.raises(ConfigError, match="camera.options.exposure_value"):
        make("opencv", source="/dev/video0", exposure="manual")
    with pytest.raises(ConfigError, match="camera.options.fourcc"):
        make("opencv", source="/dev/video0", fourcc="MJPEG")
    with pytest.raises(ConfigError, match="camera.options.bogus"):
        make("image-folder", path="/tmp", bogus=1)


def test_image_folder_stamps_from_names_and_order(tmp_path):
    write_folder(str(tmp_path), n=12)
    cam = make("image-folder", path=str(tmp_path), realtime=False, name_stamp_unit="us")
    cam.open()
    try:
        frames = read_until_end(cam)
    finally:
        cam.close()
    check_sequence(frames, cam.stats())
    for f in frames:
        assert f.device_stamp_ns == (1000000 + f.seq * 33333) * 1000
        assert f.image.shape == (H, W, 3)


def test_image_folder_failures_are_counted_and_bounded(tmp_path):
    write_folder(str(tmp_path), n=6)
    files = sorted(os.listdir(tmp_path))
    (tmp_path / files[2]).write_bytes(b"garbage")  # one unreadable image: skipped, counted
    cv2.imwrite(str(tmp_path / files[4]), np.zeros((10, 10), np.uint8))  # wrong size
    cam = make("image-folder", path=str(tmp_path), realtime=False)
    cam.open()
    try:
        frames = read_until_end(cam)
    finally:
        cam.close()
    assert len(frames) <= 4 and cam.stats()["failures"] == 2
    check_sequence(frames, cam.stats())
    for f in files:
        (tmp_path / f).write_bytes(b"garbage")
    cam = make("image-folder", path=str(tmp_path), loop=True, realtime=False, max_consecutive_failures=10)
    cam.open()
    try:
        with pytest.raises(HardwareError, match="10 consecutive capture failures"):
            cam.read(timeout_s=2.0)
    finally:
        cam.close()


def test_read_times_out_and_read_before_open(tmp_path):
    write_folder(str(tmp_path), n=3)
    cam = make("image-folder", path=str(tmp_path))
    with pytest.raises(HardwareError, match="before open"):
        cam.read(0.1)
    cam.open()
    try:
        frames = [cam.read(2.0) for _ in range(3)]
        assert [f.seq for f in frames] == [0, 1, 2]
        with pytest.raises(HardwareError, match="end of"):
            cam.read(0.5)
    finally:
        cam.close()
    with pytest.raises(HardwareError, match="closed"):
        cam.read(0.1)
    ctx = DriverContext(section="camera.options", clock_ns=time.monotonic_ns, config=_config(fps=2.0))
    slow = camera_driver_class("image-folder").from_config({"path": str(tmp_path)}, ctx)
    slow.open()
    try:
        slow.read(2.0)
        with pytest.raises(Timeout, match="no frame within 0.05 s"):
            slow.read(0.05)  # the next image is due 0.5 s later
    finally:
        slow.close()


def test_v4l2_buffer_stamp_used_only_when_on_our_clock():
    from vsd.drivers.opencv_camera import v4l2_capture_ns

    now = 50_000_000_000
    assert v4l2_capture_ns(now - 20_000_000, now) == now - 20_000_000  # 20 ms ago: the capture time
    assert v4l2_capture_ns(now + 1_000_000, now) is None  # in the future: another clock
    assert v4l2_capture_ns(1_700_000_000_000_000_000, now) is None  # wall-clock stamps
