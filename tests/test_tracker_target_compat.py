"""The tracker/target table of vsd/vision/trackers/compat.py, re-measured: every simulated
target kind is rendered (as the simulated camera draws it) at the default start and goal views
and every tracker runs on the frames.  A pair the table says "finds" must be found within 2 px
on most frames; every pair it refuses (``compat.mismatch``) must never be found."""

import itertools

import numpy as np
import pytest

from vsd.config import TargetConfig, load_config
from vsd.geometry.camera import project, transform_points
from vsd.geometry.se3 import inv
from vsd.interfaces import CameraInfo, Frame
from vsd.sim_drivers.render import RenderOptions, render_planar
from vsd.sim_drivers.sim_camera import target_render_texture
from vsd.sim_drivers.world import SimWorld
from vsd.vision.trackers import TRACKERS, build, tracker_class
from vsd.vision.trackers.compat import FINDS, mismatch

KINDS = ("dots", "texture", "aruco")
FRAMES = 4


def views(cfg):
    """(start, goal) c_T_o of the default scene."""
    world = SimWorld.from_config(cfg)
    start = inv(world.w_T_b @ cfg.sim.b_T_e0 @ cfg.robot.e_T_c) @ world.w_T_o(0.0)
    return start, cfg.goal.cd_T_o


def make_tracker(cfg, target, tracker, options, info):
    """As the processing stage builds it (the dots tracker orders by the goal's winding)."""
    if tracker == "dots":
        from vsd.vision.processing import goal_pixels
        from vsd.vision.trackers.dots import DotsTracker

        return DotsTracker(options, info, target, goal_px=goal_pixels(cfg))
    return build(tracker, options, info, target)


def found_share(cfg, target: TargetConfig, tracker: str, options: dict | None = None) -> float:
    """Share of frames (over both views) where ``tracker`` reports the target's points within
    2 px of the truth; a wrong 'found' counts as not found."""
    tex = target_render_texture(target)
    info = CameraInfo(cfg.camera.width, cfg.camera.height, cfg.camera.fps, cfg.camera.K, cfg.camera.dist)
    hits = total = 0
    for c_T_o in views(cfg):
        trk = make_tracker(cfg, target, tracker, options or {}, info)
        truth = project(cfg.camera.K, transform_points(c_T_o, target.points))
        for k in range(FRAMES):
            img = render_planar(tex, cfg.camera.K, c_T_o, cfg.camera.width, cfg.camera.height,
                                RenderOptions(70, 2.0, 0.7), rng=np.random.default_rng(k))
            r = trk.process(Frame(image=img, seq=k, stamp_ns=k * 33_000_000))
            total += 1
            if r is not None and not r.lost and np.abs(r.points_px - truth).max() < 2.0:
                hits += 1
    return hits / total


def test_the_table_covers_every_tracker():
    assert set(FINDS) == set(TRACKERS)


@pytest.mark.parametrize("kind, tracker", list(itertools.product(KINDS, sorted(FINDS))))
def test_table_matches_what_the_trackers_do_on_rendered_frames(kind, tracker):
    parses = kind if kind in FINDS else "esm"  # a tracker for this kind: a config that loads
    cfg = load_config(None, {"target": {"kind": kind}, "vision": {"tracker": parses}})
    share = found_share(cfg, cfg.target, tracker)
    default = getattr(tracker_class(tracker), "default_dictionary", None)
    problem = mismatch(tracker, {}, kind, cfg.target.dictionary, cfg.target.marker_id, default)
    if problem is None:
        assert share >= 0.75, f"{tracker} on {kind}: found on {share:.0%} of frames, compat says it finds it"
    else:
        assert share == 0.0, f"{tracker} on {kind}: found on {share:.0%} of frames, compat says: {problem}"


def test_marker_dictionary_decides_which_marker_tracker_finds_the_target():
    cfg = load_config(None, {"target": {"kind": "aruco", "dictionary": "DICT_APRILTAG_36h11"},
                             "vision": {"tracker": "apriltag"}})
    assert found_share(cfg, cfg.target, "apriltag") >= 0.75  # rendered as an AprilTag now
    assert found_share(cfg, cfg.target, "aruco") == 0.0  # 4x4_50 by default
    assert found_share(cfg, cfg.target, "aruco", {"dictionary": "DICT_APRILTAG_36h11"}) >= 0.75
    assert found_share(cfg, cfg.target, "esm") >= 0.75  # the template is the same AprilTag


def test_a_planar_tracker_started_from_a_first_frame_roi_tracks_the_dots():
    cfg = load_config(None)
    start, _ = views(cfg)
    h = cfg.target.size_m / 2
    square = np.array([[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]])
    roi = project(cfg.camera.K, transform_points(start, square)).tolist()
    info = CameraInfo(640, 480, 30.0, cfg.camera.K)
    trk = build("esm", {"template": "first-frame", "roi_px": roi}, info, cfg.target)
    tex = target_render_texture(cfg.target)
    truth = project(cfg.camera.K, transform_points(start, cfg.target.points))
    for k in range(FRAMES):
        img = render_planar(tex, cfg.camera.K, start, 640, 480, RenderOptions(70, 2.0, 0.7),
                            rng=np.random.default_rng(k))
        r = trk.process(Frame(image=img, seq=k, stamp_ns=k * 33_000_000))
        assert not r.lost and np.abs(r.points_px - truth).max() < 2.0
