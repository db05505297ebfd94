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
