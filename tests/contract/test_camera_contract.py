"""The camera-driver contract, run against every implementation.

Every frame carries a monotonic capture stamp and a sequence number; stamps increase;
sequence numbers increase (gaps only for frames the driver dropped); the image matches
``info``; read_latest never blocks and honours max_age_s; close is idempotent.
"""

from __future__ import annotations

import numpy as np
import pytest

from vsd.interfaces import CameraDriver, CameraInfo
from tests.contract._discover import implementations

IMPLS = implementations("CAMERA_IMPLEMENTATIONS")


@pytest.fixture(params=IMPLS, ids=[i.name for i in IMPLS])
def impl(request):
    if request.param.skip_reason:
        pytest.skip(request.param.skip_reason)
    return request.param


def test_info_before_open(impl):
    with impl.make() as (cam, _):
        info = cam.info
        assert isinstance(info, CameraInfo) and isinstance(cam, CameraDriver)
        assert info.width > 0 and info.height > 0 and info.fps > 0
        assert info.K.shape == (3, 3) and np.all(np.isfinite(info.K))


def test_frames_are_stamped_numbered_and_sized(impl):
    with impl.make() as (cam, advance):
        cam.open()
        try:
            frames = [cam.read(timeout_s=2.0) for _ in range(8)]
        finally:
            cam.close()
            cam.close()
    for f in frames:
        assert f.image.shape[:2] == (cam.info.height, cam.info.width)
        assert f.image.dtype == np.uint8
    stamps = [f.stamp_ns for f in frames]
    seqs = [f.seq for f in frames]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    assert all(b > a for a, b in zip(seqs, seqs[1:]))


def test_read_latest_honours_max_age(impl):
    with impl.make() as (cam, advance):
        cam.open()
        try:
            f = cam.read(timeout_s=2.0)
            latest = cam.read_latest(max_age_s=10.0)
            assert latest is not None and latest.seq >= f.seq
            advance(3.0)
            assert cam.read_latest(max_age_s=0.5) is None or cam.read_latest(max_age_s=0.5).seq > f.seq
        finally:
            cam.close()
