"""Tracker adapters on rendered sequences with known ground truth: accuracy, loss, recovery."""

from __future__ import annotations

import numpy as np
import pytest

from vsd.config import load_config
from vsd.errors import ConfigError
from vsd.geometry.camera import project, transform_points
from vsd.geometry.se3 import hom, rpy_to_rot
from vsd.interfaces import CameraInfo, Frame
from vsd.sim_drivers import render
from vsd.sim_drivers.textures import target_texture
from vsd.vision.trackers import TRACKERS, build, tracker_class

W, H = 640, 480


def _cfg(kind: str, tracker: str = "esm", options: dict | None = None):
    return load_config(None, {"target": {"kind": kind}, "vision": {"tracker": tracker, "options": options or {}}})


def _scene(kind: str):
    cfg = _cfg(kind)
    tex = target_texture(kind, cfg.target.points, cfg.target.size_m, cfg.target.dot_radius_m)
    return cfg, render.PlanarTexture(tex.image, tex.px_per_m[0])


def _pose(t: float, dx: float = 0.0) -> np.ndarray:
    """A smooth camera path around the target: ~0.45 m away, rotating and translating."""
    R = rpy_to_rot(np.radians([12 * np.sin(t), 15 * np.sin(0.7 * t), 25 * t]))
    return hom(R, [0.05 * np.sin(t) + dx, 0.03 * np.cos(1.3 * t), 0.45 + 0.08 * np.sin(0.5 * t)])


def _frame(tex, K, c_T_o, seq, visible=True, gain=1.0, bias=0.0, noise=2.0):
    opts = render.RenderOptions(noise_sigma=noise, blur_sigma_px=0.7, gain=gain, bias=bias)
    img = render.render_planar(tex, K, c_T_o, W, H, opts, np.random.default_rng(seq), visible=visible)
    return Frame(img, seq, seq * 33_000_000)


def _truth(cfg, c_T_o):
    return project(cfg.camera.K, transform_points(c_T_o, cfg.target.points))


def _info(cfg):
    return CameraInfo(W, H, 30.0, cfg.camera.K)


def _run(tracker, cfg, tex, n, **kw):
    errs = []
    for k in range(n):
        c_T_o = _pose(k / 30.0)
        r = tracker.process(_frame(tex, cfg.camera.K, c_T_o, k, **kw))
        assert not r.lost, f"frame {k}: lost ({r.reason})"
        errs.append(np.abs(r.points_px - _truth(cfg, c_T_o)).max())
    return np.array(errs)


@pytest.mark.parametrize("name, kind, tol_px", [
    ("esm", "texture", 0.08), ("lk", "texture", 0.08), ("klt", "texture", 0.6),
    ("aruco", "aruco", 0.6)])
def test_tracker_follows_a_moving_target(name, kind, tol_px):
    cfg, tex = _scene(kind)
    trk = build(name, {}, _info(cfg), cfg.target)
    errs = _run(trk, cfg, tex, 24)
    assert errs.max() < tol_px, f"{name}: max point error {errs.max():.3f} px"


def test_esm_tracks_through_gain_and_bias_change():
    cfg, tex = _scene("texture")
    trk = build("esm", {}, _info(cfg), cfg.target)
    errs = []
    for k in range(16):
        c_T_o = _pose(k / 30.0)
        gain = 1.0 + 0.3 * np.sin(k / 3.0)  # the lighting changes from frame to frame
        r = trk.process(_frame(tex, cfg.camera.K, c_T_o, k, gain=gain, bias=-20.0 * np.sin(k / 4.0)))
        assert not r.lost
        errs.append(np.abs(r.points_px - _truth(cfg, c_T_o)).max())
    assert max(errs) < 0.1


def test_esm_template_from_first_frame_roi():
    cfg, tex = _scene("texture")
    half = cfg.target.size_m / 2
    square = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]])
    roi = project(cfg.camera.K, transform_points(_pose(0.0), square))
    trk = build("esm", {"template": "first-frame", "roi_px": roi.tolist()}, _info(cfg), cfg.target)
    errs = _run(trk, cfg, tex, 12)
    assert errs.max() < 0.15


@pytest.mark.parametrize("name, kind", [("esm", "texture"), ("lk", "texture"), ("klt", "texture"),
                                        ("aruco", "aruco")])
def test_loss_on_occlusion_and_recovery(name, kind):
    """Hidden target -> lost at once; visible again -> re-acquired (recovered) and accurate."""
    cfg, tex = _scene(kind)
    trk = build(name, {}, _info(cfg), cfg.target)
    K = cfg.camera.K
    for k in range(4):
        assert not trk.process(_frame(tex, K, _pose(k / 30.0), k)).lost
    for k in range(4, 7):
        r = trk.process(_frame(tex, K, _pose(k / 30.0), k, visible=False))
        assert r.lost and r.points_px is None and r.reason
    # the camera moved on while the target was hidden: the tracker must find it from scratch
    c_T_o = _pose(20 / 30.0)
    r = trk.process(_frame(tex, K, c_T_o, 7))
    assert not r.lost and r.recovered, r.reason
    tol = 0.1 if name in ("esm", "lk") else 0.6
    assert np.abs(r.points_px - _truth(cfg, c_T_o)).max() < tol
    r = trk.process(_frame(tex, K, _pose(21 / 30.0), 8))
    assert not r.lost and not r.recovered


@pytest.mark.parametrize("name, kind", [("esm", "texture"), ("klt", "texture"), ("aruco", "aruco")])
def test_loss_when_the_target_leaves_the_image(name, kind):
    cfg, tex = _scene(kind)
    trk = build(name, {}, _info(cfg), cfg.target)
    K = cfg.camera.K
    states = []
    for k in range(40):
        c_T_o = _pose(0.0, dx=0.012 * k)  # slides to the right, out of the image
        truth = _truth(cfg, c_T_o)
        r = trk.process(_frame(tex, K, c_T_o, k))
        inside = bool(np.all(truth[:, 0] < W - 1))
        if not r.lost:
            # never reports a point it cannot see, never reports a wrong position
            assert inside
            assert np.abs(r.points_px - truth).max() < 1.0
        states.append((inside, r.lost))
    assert states[0] == (True, False)
    assert states[-1] == (False, True)


def test_esm_partial_occlusion_is_detected_as_low_quality():
    cfg, tex = _scene("texture")
    trk = build("esm", {}, _info(cfg), cfg.target)
    K = cfg.camera.K
    f0 = _frame(tex, K, _pose(0.0), 0)
    q_clear = trk.process(f0).quality
    f1 = _frame(tex, K, _pose(1 / 30.0), 1)
    pts = _truth(cfg, _pose(1 / 30.0))
    x0, y0 = pts.min(axis=0).astype(int)
    x1, y1 = pts.max(axis=0).astype(int)
    img = f1.image.copy()
    img[y0 - 20:y1 + 20, x0 - 20:(x0 + x1) // 2 + 15] = 200  # a bright card over ~60 % of it
    r = trk.process(Frame(img, 1, 0))
    assert r.lost or r.quality < q_clear - 0.2


def test_options_are_validated_with_the_key_named():
    cfg, _ = _scene("texture")
    with pytest.raises(ConfigError, match="vision.options.bogus"):
        build("esm", {"bogus": 1}, _info(cfg), cfg.target)
    with pytest.raises(ConfigError, match="vision.options.roi_px"):
        build("esm", {"template": "first-frame"}, _info(cfg), cfg.target)
    with pytest.raises(ConfigError, match="vision.options.min_zncc"):
        build("lk", {"min_zncc": 3.0}, _info(cfg), cfg.target)
    with pytest.raises(ConfigError, match="vision.options.dictionary"):
        build("aruco", {"dictionary": "DICT_NOPE"}, _info(cfg), _scene("aruco")[0].target)
    with pytest.raises(ConfigError, match="vision.tracker"):
        tracker_class("nope")


def test_registry_entries_all_load():
    for name in TRACKERS:
        assert callable(tracker_class(name))


def test_processing_stage_runs_esm_from_config():
    """The lead's processing stage builds "esm" by name and gets a pose out of it."""
    from vsd.vision.processing import Processor

    cfg = _cfg("texture", "esm")
    _, tex = _scene("texture")
    proc = Processor(cfg, _info(cfg), 0)
    c_T_o = _pose(0.3)
    m = proc.process(_frame(tex, cfg.camera.K, c_T_o, 1))
    assert m.valid
    np.testing.assert_allclose(m.c_T_o[:3, 3], c_T_o[:3, 3], atol=2e-3)
    np.testing.assert_allclose(m.points_px, _truth(cfg, c_T_o), atol=0.1)


@pytest.mark.parametrize("name, kind", [("esm", "texture"), ("aruco", "aruco")])
def test_trackers_handle_lens_distortion(name, kind):
    """A distorted camera: frames rendered through k1/k2 distortion; the points the tracker
    reports must be the true distorted projections (what PnP with ``dist`` expects)."""
    import cv2

    cfg, tex = _scene(kind)
    K = cfg.camera.K
    dist = np.array([-0.3, 0.1, 0.0, 0.0, 0.0])
    u, v = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
    ideal = cv2.undistortPoints(np.stack([u.ravel(), v.ravel()], 1).reshape(-1, 1, 2), K, dist, P=K).reshape(H, W, 2)
    info = CameraInfo(W, H, 30.0, K, dist)
    trk = build(name, {}, info, cfg.target)
    for k in range(6):
        c_T_o = _pose(k / 30.0, dx=0.1)  # off-centre, where distortion is strong
        f = _frame(tex, K, c_T_o, k)
        img = cv2.remap(f.image, ideal[..., 0], ideal[..., 1], cv2.INTER_LINEAR)
        r = trk.process(Frame(img, k, 0))
        assert not r.lost, r.reason
        rvec, _ = cv2.Rodrigues(c_T_o[:3, :3])
        truth, _ = cv2.projectPoints(cfg.target.points, rvec, c_T_o[:3, 3], K, dist)
        assert np.abs(r.points_px - truth.reshape(-1, 2)).max() < (0.15 if name == "esm" else 0.6)


def test_esm_with_a_texture_image_file(tmp_path):
    """A real user's target: an image file printed target.size_m wide."""
    import cv2

    from vsd.sim_drivers.textures import natural_image

    img = natural_image(600, 400, seed=21)  # a 3:2 picture
    path = tmp_path / "poster.png"
    cv2.imwrite(str(path), img)
    cfg = _cfg("texture")
    w_m = cfg.target.size_m
    tex = render.PlanarTexture(img, img.shape[1] / w_m)
    trk = build("esm", {"texture_file": str(path)}, _info(cfg), cfg.target)
    errs = _run(trk, cfg, tex, 8)
    assert errs.max() < 0.1
    with pytest.raises(ConfigError, match="vision.options.texture_file"):
        build("esm", {"texture_file": str(tmp_path / "missing.png")}, _info(cfg), cfg.target)


def test_velocity_prediction_saves_iterations_on_fast_motion():
    cfg, tex = _scene("texture")
    its = {}
    for predict in ("none", "velocity"):
        trk = build("esm", {"predict": predict}, _info(cfg), cfg.target)
        total = 0
        for k in range(12):
            c_T_o = _pose(0.0, dx=-0.06 + 0.011 * k)  # ~15 px per frame, steady
            r = trk.process(_frame(tex, cfg.camera.K, c_T_o, k))
            assert not r.lost, r.reason
            assert np.abs(r.points_px - _truth(cfg, c_T_o)).max() < 0.1
            total += r.iterations if k > 2 else 0
        its[predict] = total
    assert its["velocity"] < its["none"]
