"""The "dots" tracker: the target's dots found in every frame (no temporal state).

Each frame is thresholded into blobs (:mod:`vsd.vision.blobs`), the N largest plausible blobs
are kept and ordered like ``target.points`` using the winding of the goal polygon in the image
(pixels), so the tracker recovers at once after an occlusion.  Output points are image pixels
(N,2) in target order.
"""

from __future__ import annotations

import numpy as np

from vsd.config_reader import Section
from vsd.interfaces import CameraInfo, Frame
from vsd.vision.blobs import detect_dots, order_dots, polygon_winding
from vsd.vision.trackers import TrackResult, lost


class DotsTracker:
    """Options (``[vision.options]``): ``min_area_px`` (int, default 6).

    ``goal_px`` (N,2): the desired image points (pixels); only their winding is used, to order
    the detected dots like the target's points.  Without it the winding of the target's own
    points (o-frame x, y) is used, which is the winding seen from the target's front side.
    """

    def __init__(self, options: dict, camera_info: CameraInfo, target, template_source=None,
                 goal_px: np.ndarray | None = None):
        s = Section(options, "vision.options")
        self.min_area_px = s.int("min_area_px", 6, lo=1, hi=100000)
        s.finish()
        self.n = target.points.shape[0]
        ref = goal_px if goal_px is not None else np.asarray(target.points, float)[:, :2]
        self.winding = polygon_winding(ref)

    def process(self, frame: Frame) -> TrackResult:
        img = frame.image if frame.image.ndim == 2 else frame.image[..., 1]
        cents, areas = detect_dots(img, min_area_px=self.min_area_px)
        pts = order_dots(cents, areas, self.n, self.winding)
        if pts is None:
            return lost("not-detected")
        return TrackResult(pts, 1.0, False)
