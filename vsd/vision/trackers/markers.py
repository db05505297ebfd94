"""Fiducial-marker trackers: "aruco" and "apriltag" (OpenCV's ArucoDetector).

Every frame is a fresh detection (no temporal state: recovery is immediate once a marker is
seen again).  The detected corners of the configured markers give the plane -> image
homography (exact for one marker, RANSAC + least squares for a board); the target points are
mapped through it.  With the default layout the marker's own corners are the 4 target points.

Options (``[vision.options]``): ``dictionary`` ("DICT_4X4_50"; "DICT_APRILTAG_36h11" for
"apriltag"), ``marker_id`` (0), ``marker_size_m`` (default: the side of the square the 4
target points form), ``markers`` (a board instead: list of tables ``{id, size_m, centre_m =
[x, y]}``), ``refine`` ("subpix" | "contour" | "apriltag" | "none"), ``max_reproj_px`` (2.0).
"""

from __future__ import annotations

import cv2
import numpy as np

from vsd.config_reader import Section, check_float
from vsd.errors import ConfigError
from vsd.interfaces import CameraInfo, Frame
from vsd.vision.features import MarkerDetector, ransac_homography
from vsd.vision.trackers import TrackResult, Undistorter, lost, map_points


def marker_corners_m(size_m: float, centre_m=(0.0, 0.0)) -> np.ndarray:
    """(4,2) plane corners of a marker (OpenCV order TL, TR, BR, BL)."""
    h = size_m / 2.0
    cx, cy = centre_m
    return np.array([[cx - h, cy - h], [cx + h, cy - h], [cx + h, cy + h], [cx - h, cy + h]])


class ArucoTracker:
    default_dictionary = "DICT_4X4_50"

    def __init__(self, options: dict, camera_info: CameraInfo, target, template_source=None):
        s = Section(options, "vision.options")
        dictionary = s.str("dictionary", self.default_dictionary)
        marker_id = s.int("marker_id", 0, lo=0)
        size = s.raw("marker_size_m", None)
        layout = s.raw("markers", None)
        refine = s.str("refine", "subpix", choices=("subpix", "contour", "apriltag", "none"))
        self.max_reproj_px = s.float("max_reproj_px", 2.0, lo=0.01, hi=100.0)
        s.finish()
        try:
            self.detector = MarkerDetector(dictionary, refine)
        except ValueError as exc:
            raise ConfigError("vision.options.dictionary", str(exc)) from None
        self.layout: dict[int, np.ndarray] = {}
        if layout is not None:
            if not isinstance(layout, list) or not layout:
                raise ConfigError("vision.options.markers", "must be a non-empty list of tables")
            for i, m in enumerate(layout):
                ms = Section(m, f"vision.options.markers[{i}]")
                mid = ms.int("id", lo=0)
                side = ms.float("size_m", lo=0.0, lo_open=True, hi=10.0)
                ctr = ms.array("centre_m", (2,), [0.0, 0.0])
                ms.finish()
                self.layout[mid] = marker_corners_m(side, ctr)
        else:
            if size is None:
                from vsd.sim_drivers.textures import target_marker_side_m
                try:
                    side = target_marker_side_m(target.points)
                except ValueError as exc:
                    raise ConfigError("vision.options.marker_size_m",
                                      f"is required when the target points are not the marker corners ({exc})") from None
            else:
                side = check_float(size, "vision.options.marker_size_m", lo=0.0, lo_open=True, hi=10.0)
            self.layout[marker_id] = marker_corners_m(side)
        self.points_o = np.asarray(target.points, float)
        self.W, self.H = camera_info.width, camera_info.height
        self.undistort = Undistorter(camera_info)
        self.was_lost = True

    def process(self, frame: Frame) -> TrackResult:
        found = self.detector.detect(frame.image)
        src, dst = [], []
        for mid, corners_m in self.layout.items():
            if mid in found:
                src.append(corners_m)
                dst.append(self.undistort.to_ideal(found[mid]))  # the homography needs pinhole pixels
        if not src:
            self.was_lost = True
            return lost("not-detected")
        src = np.vstack(src)
        dst = np.vstack(dst)
        if len(src) == 4:
            H = cv2.getPerspectiveTransform(src.astype(np.float32), dst.astype(np.float32)).astype(float)
            rms = 0.0
        else:
            fit = ransac_homography(src, dst, self.max_reproj_px)
            if fit is None or fit.n_inliers < 4:
                self.was_lost = True
                return lost("inconsistent-markers")
            H, rms = fit.H, fit.rms_px
            if rms > self.max_reproj_px:
                self.was_lost = True
                return lost("inconsistent-markers")
        H = H / H[2, 2]
        pts = map_points(H, self.points_o)
        if np.any((pts[:, 0] < 0) | (pts[:, 0] > self.W - 1) | (pts[:, 1] < 0) | (pts[:, 1] > self.H - 1)):
            self.was_lost = True
            return lost("left-image")
        recovered, self.was_lost = self.was_lost, False
        quality = float(np.exp(-rms))
        return TrackResult(self.undistort.to_camera(pts), quality, False, H, 0, "", recovered)


class AprilTagTracker(ArucoTracker):
    """Same as :class:`ArucoTracker` with an AprilTag 36h11 dictionary by default."""

    default_dictionary = "DICT_APRILTAG_36h11"

