"""The processing stage: frame -> target points -> pose and depth -> Measurement.

Trackers are looked up by name (``vision.tracker``) in the registry of
:mod:`vsd.vision.trackers` (dots, ESM, LK, ArUco, AprilTag, KLT).  A tracker turns a Frame into
a TrackResult (points in target order, quality, lost); this stage adds PnP (IPPE) for the pose and the per-point depth the laws need.
"""

from __future__ import annotations

import time
import numpy as np

from vsd.geometry.camera import project, transform_points
from vsd.interfaces import CameraInfo, Frame
from vsd.vision.measurement import Measurement
from vsd.vision.pose import point_depths, pose_from_points


def goal_pixels(cfg) -> np.ndarray:
    """(N,2) desired pixels of the target points from ``goal.cd_T_o``."""
    return project(cfg.camera.K, transform_points(cfg.goal.cd_T_o, cfg.target.points))


def build_tracker(cfg, camera_info: CameraInfo):
    """The tracker named by ``vision.tracker`` (ConfigError naming the key when unknown)."""
    from vsd.vision.trackers import tracker_class

    name = cfg.vision.tracker
    cls = tracker_class(name)
    if name == "dots":  # orders its dots by the goal polygon's winding
        return cls(cfg.vision.options, camera_info, cfg.target, goal_px=goal_pixels(cfg))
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
