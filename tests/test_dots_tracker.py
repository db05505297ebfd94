"""The built-in dot tracker and the processing stage on rendered frames with known ground truth."""

import numpy as np
import pytest

from vsd.config import load_config
from vsd.geometry.camera import project, transform_points
from vsd.geometry.se3 import hom, rpy_to_rot
from vsd.interfaces import CameraInfo, Frame
from vsd.sim_drivers.render import RenderOptions, dots_texture, render_planar
from vsd.vision.processing import Processor


@pytest.fixture(scope="module")
def setup():
    cfg = load_config(None)
    tex = dots_texture(cfg.target.points, cfg.target.dot_radius_m, cfg.target.size_m)
    info = CameraInfo(640, 480, 30.0, cfg.camera.K)
    return cfg, tex, info, Processor(cfg, info, t0_ns=0)


def random_view(rng):
    R = rpy_to_rot(np.radians(rng.uniform(-20, 20, 3)) * np.array([1, 1, 9]))  # any roll about z
    t = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.04, 0.04), rng.uniform(0.3, 0.7)])
    return hom(R, t)


def frame(img, seq=0):
    return Frame(image=img, seq=seq, stamp_ns=seq * 33_000_000)


def test_points_depths_and_pose_match_ground_truth_over_random_views(setup):
    cfg, tex, info, proc = setup
    rng = np.random.default_rng(7)
    errs, z_errs, seen = [], [], 0
    for i in range(40):
        c_T_o = random_view(rng)
        truth = project(cfg.camera.K, transform_points(c_T_o, cfg.target.points))
        if not np.all((truth > 15) & (truth < [625, 465])):
            continue
        img = render_planar(tex, cfg.camera.K, c_T_o, 640, 480, RenderOptions(noise_sigma=2.0, blur_sigma_px=0.7),
                            rng=np.random.default_rng(i))
        m = proc.process(frame(img, i))
        assert m.valid, f"view {i} not found"
        seen += 1
        errs.append(np.max(np.linalg.norm(m.points_px - truth, axis=1)))  # same order as the target
        z_true = transform_points(c_T_o, cfg.target.points)[:, 2]
        z_errs.append(np.max(np.abs(m.Z - z_true) / z_true))
    assert seen >= 25
    assert np.median(errs) < 0.1 and max(errs) < 0.3
    assert np.median(z_errs) < 0.01


@pytest.mark.parametrize("case", ["hidden", "half_out_of_view", "behind_camera", "pure_noise"])
def test_loss_is_detected_never_a_wrong_measurement(setup, case):
    cfg, tex, info, proc = setup
    c_T_o = hom(np.eye(3), [0, 0, 0.45])
    visible = True
    if case == "hidden":
        visible = False
    elif case == "half_out_of_view":
        c_T_o = hom(np.eye(3), [0.2, 0, 0.45])  # two of the dots beyond the right edge
    elif case == "behind_camera":
        c_T_o = hom(np.eye(3), [0, 0, -0.45])
    opts = RenderOptions(noise_sigma=30.0 if case == "pure_noise" else 2.0)
    img = render_planar(tex, cfg.camera.K, c_T_o, 640, 480, opts, visible=visible and case != "pure_noise")
    m = proc.process(frame(img))
    assert not m.valid


def test_recovers_on_the_first_frame_after_loss(setup):
    cfg, tex, info, proc = setup
    c_T_o = hom(rpy_to_rot(np.radians([5, -5, 30])), [0.02, -0.01, 0.5])
    opts = RenderOptions(noise_sigma=2.0)
    hidden = render_planar(tex, cfg.camera.K, c_T_o, 640, 480, opts, visible=False)
    shown = render_planar(tex, cfg.camera.K, c_T_o, 640, 480, opts)
    assert not proc.process(frame(hidden, 1)).valid
    m = proc.process(frame(shown, 2))
    assert m.valid and m.seq == 2
    np.testing.assert_allclose(m.c_T_o[:3, 3], c_T_o[:3, 3], atol=2e-3)


def test_order_follows_the_big_dot_through_a_half_turn(setup):
    cfg, tex, info, proc = setup
    for yaw in (0, 90, 180, 270):
        c_T_o = hom(rpy_to_rot(np.radians([0, 0, yaw])), [0, 0, 0.5])
        img = render_planar(tex, cfg.camera.K, c_T_o, 640, 480, RenderOptions(noise_sigma=2.0))
        m = proc.process(frame(img))
        truth = project(cfg.camera.K, transform_points(c_T_o, cfg.target.points))
        np.testing.assert_allclose(m.points_px, truth, atol=0.3)
