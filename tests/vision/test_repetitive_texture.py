"""Re-detection on a repetitive texture (a brick wall): after a loss the tracker re-acquires the
same brick, not a neighbouring one, and a loss is not permanent."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vsd.config import load_config
from vsd.interfaces import CameraInfo, Frame
from vsd.vision.trackers.planar import ESMTracker
from vsd.vision.warp import homography_from_corners


def brick_wall(width: int, height: int, seed: int = 0) -> np.ndarray:
    """Grey bricks 48x22 px in running bond, 3 px mortar, per-brick shade and fine texture."""
    rng = np.random.default_rng(seed)
    img = np.full((height, width), 200.0)
    bw, bh, m = 48, 22, 3
    for row in range(height // bh + 1):
        off = (bw // 2) * (row % 2)
        for col in range(-1, width // bw + 2):
            x0, y0 = col * bw + off + m, row * bh + m
            img[y0:y0 + bh - m, max(0, x0):max(0, x0 + bw - m)] = rng.uniform(70, 140)
    img += rng.normal(0, 6.0, img.shape)
    return np.clip(cv2.GaussianBlur(img, (0, 0), 0.8), 0, 255).astype(np.uint8)


def _frame(i, img):
    return Frame(seq=i, stamp_ns=i * 33_000_000, image=img)


@pytest.mark.timeout(120)
def test_a_loss_on_bricks_is_recovered_on_the_same_brick():
    W, H = 640, 480
    wall = brick_wall(1400, 900)
    cfg = load_config(None, overrides={"target": {"kind": "texture"}, "vision": {"tracker": "esm"}})
    cam = CameraInfo(W, H, 30.0, cfg.camera.K, np.zeros(5))
    x0, y0 = 240.0, 160.0
    roi = np.array([[x0, y0], [x0 + 160, y0], [x0 + 160, y0 + 160], [x0, y0 + 160]])
    tracker = ESMTracker({"template": "first-frame", "roi_px": roi.tolist()}, cam, cfg.target)
    half = cfg.target.size_m / 2.0
    plane_to_frame0 = homography_from_corners(np.array([[-half, -half], [half, -half], [half, half], [-half, half]]), roi)
    pts_o = np.asarray(cfg.target.points, float)[:, :2]
    occluded = set(range(20, 24))
    errors, lost = [], []
    for i in range(60):
        d = 8.0 * (15 - abs((i % 30) - 15))  # 8 px/frame, back and forth
        t = np.array([-200.0 + d * np.cos(0.3), -150.0 + d * np.sin(0.3)])
        M = np.array([[1, 0, t[0]], [0, 1, t[1]], [0, 0, 1.0]])  # wall px -> frame px (offset)
        img = cv2.warpAffine(wall, M[:2], (W, H), flags=cv2.INTER_LINEAR)
        if i in occluded:
            img = np.full((H, W), 128, np.uint8)
        r = tracker.process(_frame(i, img))
        # frame 0 is the wall at offset t0; frame i moves it by t_i - t_0
        t0 = np.array([-200.0, -150.0])
        truth = cv2.perspectiveTransform(pts_o[None], plane_to_frame0)[0] + (t - t0)
        if r.lost:
            lost.append(i)
        else:
            errors.append(float(np.abs(np.asarray(r.points_px) - truth).max()))
    assert set(range(20, 24)) <= set(lost)  # the occlusion is seen
    assert not [i for i in lost if i >= 27], lost  # re-acquired within 3 frames, never lost again
    assert max(errors) < 2.0, max(errors)  # every tracked frame on the right brick
