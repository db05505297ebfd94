"""The processing stage: frame -> target points -> pose and depth -> Measurement.

Trackers are looked up by name (``vision.tracker``): the built-in "dots" tracker here, and
the trackers of :mod:`vsd.vision.trackers` (ESM, LK, ArUco, KLT) when that package provides
them.  A tracker turns a Frame into a TrackResult (points in target order, quality, lost);
this stage adds PnP (IPPE) for the pose and the per-point depth the laws need.
"""

from __future__ import annotations

import importlib
import time
from dataclasses import dataclass

import numpy as np

from vsd.config_reader import Section
from vsd.errors import ConfigError
from vsd.geometry.camera import project, transform_points
from vsd.interfaces import CameraInfo, Frame
from vsd.vision.blobs import detect_dots, order_dots, polygon_winding
from vsd.vision.measurement import Measurement
from vsd.vision.pose import point_depths, pose_from_points


@dataclass
class DotsResult:
    points_px: np.ndarray | None
    quality: float
    lost: bool
    H: np.ndarray | None = None
    iterations: int = 0


class DotsTracker:
    """Detects the target's dots in every frame (no temporal state, so it recovers at once).

    Options (``[vision.options]``): ``min_area_px`` (int, default 6).
    """

    def __init__(self, options: dict, camera_info: CameraInfo, target, goal_px: np.ndarray):
        s = Section(options, "vision.options")
        self.min_area_px = s.int("min_area_px", 6, lo=1, hi=100000)
        s.finish()
        self.n = target.points.shape[0]
        self.winding = polygon_winding(goal_px)

    def process(self, frame: Frame) -> DotsResult:
        img = frame.image if frame.image.ndim == 2 else frame.image[..., 1]
        cents, areas = detect_dots(img, min_area_px=self.min_area_px)
        pts = order_dots(cents, areas, self.n, self.winding)
        if pts is None:
            return DotsResult(None, 0.0, True)
        return DotsResult(pts, 1.0, False)


def goal_pixels(cfg) -> np.ndarray:
    """(N,2) desired pixels of the target points from ``goal.cd_T_o``."""
    return project(cfg.camera.K, transform_points(cfg.goal.cd_T_o, cfg.target.points))


def build_tracker(cfg, camera_info: CameraInfo):
    name = cfg.vision.tracker
    if name == "dots":
        return DotsTracker(cfg.vision.options, camera_info, cfg.target, goal_pixels(cfg))
    try:
        registry = importlib.import_module("vsd.vision.trackers").TRACKERS
    except ImportError:
        registry = {}
    if name not in registry:
        known = ", ".join(sorted({"dots", *registry}))
        raise ConfigError("vision.tracker", f"unknown tracker {name!r} (known: {known})")
    module_name, _, attr = registry[name].partition(":")
    cls = getattr(importlib.import_module(module_name), attr)
    return cls(cfg.vision.options, camera_info, cfg.target)


class Processor:
    """One processing step per frame.  ``t0_ns``: the daemon's time origin for the stamps."""

    def __init__(self, cfg, camera_info: CameraInfo, t0_ns: int, tracker=None):
        self.cfg = cfg
        self.K = camera_info.K
        self.dist = camera_info.dist
        self.points_o = cfg.target.points
        self.t0_ns = t0_ns
        self.tracker = tracker if tracker is not None else build_tracker(cfg, camera_info)
        self.frames_processed = 0

    def process(self, frame: Frame, frames: int = 0, dropped: int = 0) -> Measurement:
        t_start = time.perf_counter()
        res = self.tracker.process(frame)
        self.frames_processed += 1
        capture_s = (frame.stamp_ns - self.t0_ns) * 1e-9
        n = self.points_o.shape[0]
        pose = None
        if res is not None and not res.lost and res.points_px is not None:
            pose = pose_from_points(self.points_o, res.points_px, self.K, self.dist)
        done_s = (time.monotonic_ns() - self.t0_ns) * 1e-9
        proc_s = time.perf_counter() - t_start
        if pose is None:
            return Measurement(valid=False, seq=frame.seq, capture_s=capture_s, done_s=done_s,
                               points_px=np.zeros((n, 2)), Z=np.zeros(n), c_T_o=None,
                               processing_s=proc_s, frames=frames, frames_dropped=dropped,
                               frames_processed=self.frames_processed)
        c_T_o, rms = pose
        Z = point_depths(c_T_o, self.points_o)
        if np.any(Z <= 0):
            return Measurement(valid=False, seq=frame.seq, capture_s=capture_s, done_s=done_s,
                               points_px=np.zeros((n, 2)), Z=np.zeros(n), c_T_o=None,
                               processing_s=proc_s, frames=frames, frames_dropped=dropped,
                               frames_processed=self.frames_processed)
        quality = float(res.quality) * float(np.exp(-rms / 2.0))
        return Measurement(valid=True, seq=frame.seq, capture_s=capture_s, done_s=done_s,
                           points_px=np.asarray(res.points_px, float), Z=Z, c_T_o=c_T_o,
                           quality=quality, processing_s=proc_s, frames=frames,
                           frames_dropped=dropped, frames_processed=self.frames_processed,
                           iterations=int(getattr(res, "iterations", 0)))
