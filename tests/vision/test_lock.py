"""Lock validation beyond ZNCC (vsd/vision/lock.py) and the refusal of untrackable templates."""

from __future__ import annotations

import numpy as np
import pytest

from vsd.errors import ConfigError
from vsd.sim_drivers.textures import natural_image
from vsd.vision import lock
from vsd.vision.esm import ESM
from vsd.vision.warp import homography_from_corners, template_corners, translation


def _noisy(img, sigma, rng):
    return np.clip(img.astype(np.float64) + rng.normal(0, sigma, img.shape), 0, 255).astype(np.uint8)


def test_noise_estimate_and_expected_zncc():
    rng = np.random.default_rng(0)
    img = natural_image(200, 200, seed=4)
    assert lock.noise_sigma(img) < 2.5  # texture leaks a little into the estimate
    assert lock.noise_sigma(_noisy(img, 4.0, rng)) == pytest.approx(4.0, abs=1.0)
    c = template_corners(100, 100) + 50
    assert lock.expected_zncc(img[50:150, 50:150], img, c) > 0.99
    assert lock.expected_zncc(img[50:150, 50:150], _noisy(img, 20.0, rng), c) < 0.97


def test_a_true_lock_passes_every_check():
    rng = np.random.default_rng(1)
    ref = natural_image(320, 240, seed=5)
    template = ref[70:170, 110:210].copy()
    frame = _noisy(ref, 2.0, rng)
    esm = ESM(template)
    r = esm.align(frame, translation(113.0, 67.0))
    assert lock.check(esm, frame, r) == ""


def test_a_wrong_place_that_correlates_is_refused():
    """A smooth template locked a few pixels off still scores a high ZNCC; it must not pass."""
    ref = natural_image(320, 240, seed=5)
    import cv2

    smooth = cv2.GaussianBlur(ref, (0, 0), 6.0)
    template = smooth[70:170, 110:210].copy()
    esm = ESM(template)
    r = esm.align(smooth, translation(110.0, 70.0), restarts=False)
    assert lock.check(esm, smooth, r) == ""
    # the same result moved by 6 px: ZNCC above the gate, yet refused
    G = translation(6.0, 0.0) @ r.G
    from dataclasses import replace

    off = replace(r, G=G, corners_px=r.corners_px + (6.0, 0.0))
    from vsd.vision.esm import zncc

    P = cv2.warpPerspective(smooth, G, (100, 100), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    off = replace(off, zncc=zncc(P, template))
    assert off.zncc > lock.MIN_ZNCC
    assert lock.check(esm, smooth, off) in ("low-zncc-for-noise", "unstable")


def test_untrackable_templates_are_named():
    x = np.arange(100)
    stripes = np.tile((128 + 60 * np.sin(x / 4.0)).astype(np.uint8), (100, 1))
    blob = np.full((100, 100), 120, np.uint8)
    blob[45:55, 45:55] = 200
    flat = np.full((100, 100), 120, np.uint8)
    assert lock.template_problem(stripes).startswith("aperture problem")
    assert lock.template_problem(blob).startswith("aperture problem")
    assert lock.template_problem(flat).startswith("too little texture")
    assert lock.template_problem(natural_image(128, 128, seed=0)) == ""


def test_the_planar_tracker_refuses_an_untrackable_texture(tmp_path):
    import cv2

    from vsd.config import load_config
    from vsd.vision.trackers.planar import ESMTracker

    x = np.arange(400)
    stripes = np.tile((128 + 60 * np.sin(x / 8.0)).astype(np.uint8), (400, 1))
    path = tmp_path / "stripes.png"
    cv2.imwrite(str(path), stripes)
    cfg = load_config(None, overrides={"target": {"kind": "texture"}, "vision": {"tracker": "esm"}})
    from vsd.interfaces import CameraInfo

    cam = CameraInfo(640, 480, 30.0, cfg.camera.K, np.zeros(5))
    with pytest.raises(ConfigError, match="texture_file.*aperture problem"):
        ESMTracker({"texture_file": str(path)}, cam, cfg.target)
    ESMTracker({}, cam, cfg.target)  # the procedural texture is fine
