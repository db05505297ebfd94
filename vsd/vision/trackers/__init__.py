"""Tracker adapters the processing stage selects by name (``vision.tracker``).

Contract: a tracker class is built as
``Cls(options: dict, camera_info: CameraInfo, target: TargetConfig, template_source=None)``;
it validates ``options`` (the raw ``[vision.options]`` table) and raises
:class:`vsd.errors.ConfigError` naming ``vision.options.<key>``; then
``process(frame) -> TrackResult | None`` once per frame.  The processing stage does PnP and
depth from ``points_px``.  ``template_source`` (optional) is a planar texture of the target
(:class:`vsd.sim_drivers.textures.PlanarTexture`, the renderer's PlanarTexture, or a tuple
``(image, width_m, height_m)``) for trackers that need a template; without it they build the
target's texture from the config (:func:`vsd.sim_drivers.textures.target_texture`) or, with
``template = "first-frame"``, cut it from the first frame.

The registry maps names to ``"module:Class"`` and is imported lazily (like vsd/registry.py), so
a tracker's dependencies only matter to whoever selects it.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

import numpy as np

from vsd.errors import ConfigError

TRACKERS: dict[str, str] = {
    "dots": "vsd.vision.trackers.dots:DotsTracker",
    "esm": "vsd.vision.trackers.planar:ESMTracker",
    "lk": "vsd.vision.trackers.planar:LKTracker",
    "aruco": "vsd.vision.trackers.markers:ArucoTracker",
    "apriltag": "vsd.vision.trackers.markers:AprilTagTracker",
    "klt": "vsd.vision.trackers.klt:KLTTracker",
}


@dataclass
class TrackResult:
    """One frame's tracking outcome.

    ``points_px`` (N,2): the target points (``target.points`` order) in image pixels, or None
    when lost.  ``quality`` in [0, 1] (ZNCC for the intensity trackers, inlier share for KLT,
    1/0 for markers).  ``lost``: the target is not (reliably) in view; ``reason`` says why
    ("not-detected", "low-zncc", "left-image", "implausible-warp", ...).  ``H`` (3,3): the
    homography from the target plane (o-frame x, y in metres, z = 0) to image pixels, or None.
    With lens distortion (``camera_info.dist``) the points are in the camera's own (distorted)
    pixels and H maps to the ideal pinhole image with the same K (see :class:`Undistorter`).
    ``iterations``: optimiser iterations spent on this frame.  ``recovered``: this frame
    re-acquired the target after a loss (or acquired it for the first time).
    """

    points_px: np.ndarray | None
    quality: float
    lost: bool
    H: np.ndarray | None = None
    iterations: int = 0
    reason: str = ""
    recovered: bool = False


def tracker_class(name: str):
    """The tracker class registered as ``name`` (ConfigError naming ``vision.tracker``)."""
    try:
        target = TRACKERS[name]
    except KeyError:
        raise ConfigError("vision.tracker", f"unknown tracker {name!r} (known: {', '.join(sorted(TRACKERS))})") from None
    module_name, _, attr = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ConfigError("vision.tracker", f"tracker {name!r} cannot be loaded: {exc}") from exc
    return getattr(module, attr)


def build(name: str, options: dict, camera_info, target, template_source=None):
    """Build the tracker registered as ``name``."""
    return tracker_class(name)(options, camera_info, target, template_source)


def lost(reason: str, iterations: int = 0) -> TrackResult:
    return TrackResult(None, 0.0, True, None, iterations, reason)


def map_points(H: np.ndarray, points_o: np.ndarray) -> np.ndarray:
    """(3,3) plane -> image homography, (N,3) target points (z = 0) -> (N,2) pixels."""
    p = np.asarray(points_o, float)[:, :2]
    q = p @ H[:2, :2].T + H[:2, 2]
    w = p @ H[2, :2] + H[2, 2]
    return q / w[:, None]


class Undistorter:
    """Lens distortion at the tracker edge: the homography trackers need the pinhole model.

    With a non-zero ``camera_info.dist`` the image is remapped to the ideal pinhole camera
    with the same K (maps computed once), trackers work there, and their points are mapped
    back to the camera's distorted pixels (which is what the processing stage's PnP with
    ``dist`` expects).  With zero distortion everything is the identity at no cost.
    """

    def __init__(self, camera_info):
        import cv2

        self.K = np.asarray(camera_info.K, float)
        self.dist = np.asarray(camera_info.dist, float).reshape(-1)
        self.active = bool(np.any(self.dist != 0.0))
        self._maps = None
        if self.active:
            size = (int(camera_info.width), int(camera_info.height))
            self._maps = cv2.initUndistortRectifyMap(self.K, self.dist, None, self.K, size, cv2.CV_16SC2)

    def image(self, img: np.ndarray) -> np.ndarray:
        """The frame as the ideal pinhole camera would see it."""
        if not self.active:
            return img
        import cv2

        return cv2.remap(img, self._maps[0], self._maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)

    def to_ideal(self, px: np.ndarray) -> np.ndarray:
        """(N,2) distorted pixels -> ideal (undistorted) pixels."""
        if not self.active:
            return np.asarray(px, float)
        import cv2

        return cv2.undistortPoints(np.asarray(px, np.float64).reshape(-1, 1, 2), self.K, self.dist,
                                   P=self.K).reshape(-1, 2)

    def to_camera(self, px: np.ndarray) -> np.ndarray:
        """(N,2) ideal pixels -> the camera's distorted pixels."""
        if not self.active:
            return np.asarray(px, float)
        import cv2

        xy = (np.asarray(px, float) - self.K[:2, 2]) / np.diag(self.K)[:2]
        pts = np.column_stack([xy, np.ones(len(xy))])
        out, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), self.K, self.dist)
        return out.reshape(-1, 2)
