"""KLT tracker: Shi-Tomasi corners on the target plane tracked with pyramidal Lucas-Kanade
(``cv2.calcOpticalFlowPyrLK``, forward-backward checked), plane -> image homography by RANSAC.

Each tracked corner keeps the target-plane coordinates it had when it was seeded, so the
homography is always fitted to the plane model (no frame-to-frame composition drift).  Corners
that fail the checks or are RANSAC outliers are dropped; when fewer than ``reseed_below``
remain, new corners are seeded inside the target's current outline.  Acquisition (first frame
and after a loss) is the same as the planar trackers': ORB + RANSAC against the target's
texture, or ``roi_px`` on the first frame.

Options (``[vision.options]``): ``template`` ("texture" | "first-frame"), ``texture_file``, ``texture_seed``,
``px_per_m``, ``roi_px`` (as for "esm"), ``max_corners`` (100), ``min_inliers`` (12),
``reseed_below`` (60), ``ransac_px`` (2.0), ``fb_max_px`` (1.0), ``win_px`` (21), ``levels`` (3),
``anchor`` (true: with a known texture, re-locate the corners every frame from a synthetic view
of the texture, which removes KLT's frame-to-frame drift).
"""

from __future__ import annotations

import cv2
import numpy as np

from vsd.config_reader import Section, check_array
from vsd.errors import ConfigError
from vsd.interfaces import CameraInfo, Frame
from vsd.vision.features import PlanarDetector, good_features, grey, klt_track, quad_mask, ransac_homography
from vsd.vision.trackers import TrackResult, Undistorter, lost, map_points
from vsd.vision.trackers.planar import configured_texture, texture_parts
from vsd.vision.warp import apply_homography, is_plausible_quad


class KLTTracker:
    def __init__(self, options: dict, camera_info: CameraInfo, target, template_source=None):
        s = Section(options, "vision.options")
        mode = s.str("template", "texture", choices=("texture", "first-frame"))
        seed = s.int("texture_seed", 0, lo=0)
        texture_file = s.raw("texture_file", None)
        px_per_m = s.float("px_per_m", 4000.0, lo=100.0, hi=1e6)
        roi = s.raw("roi_px", None)
        self.max_corners = s.int("max_corners", 100, lo=8, hi=5000)
        self.min_inliers = s.int("min_inliers", 12, lo=4, hi=5000)
        self.reseed_below = s.int("reseed_below", 60, lo=4, hi=5000)
        self.ransac_px = s.float("ransac_px", 2.0, lo=0.1, hi=50.0)
        self.fb_max_px = s.float("fb_max_px", 1.0, lo=0.05, hi=50.0)
        self.win_px = s.int("win_px", 21, lo=5, hi=101)
        self.levels = s.int("levels", 3, lo=0, hi=8)
        self.anchor = s.bool("anchor", True)
        s.finish()
        self.points_o = np.asarray(target.points, float)
        half = target.size_m / 2.0
        self.outline_o = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
        self.W, self.H = camera_info.width, camera_info.height
        self.undistort = Undistorter(camera_info)
        self.roi_H = None
        self.detector = None
        self.texture_small = None
        if mode == "first-frame":
            if roi is None:
                raise ConfigError("vision.options.roi_px", "is required with template = \"first-frame\"")
            roi = check_array(roi, "vision.options.roi_px", (4, 2))
            if not is_plausible_quad(roi):
                raise ConfigError("vision.options.roi_px", "must be a convex quad TL, TR, BR, BL (clockwise in the image)")
            self.roi_H = cv2.getPerspectiveTransform(self.outline_o.astype(np.float32), roi.astype(np.float32)).astype(float)
        else:
            if template_source is None:
                template_source = configured_texture(target, texture_file, px_per_m, seed)
            tex, plane_from_texel = texture_parts(template_source)
            tex = grey(np.asarray(tex, np.uint8))
            h, w = tex.shape
            f = min(1.0, 480.0 / max(w, h))
            small = cv2.resize(tex, (int(round(w * f)), int(round(h * f))), interpolation=cv2.INTER_AREA) if f < 1 else tex
            sh, sw = small.shape
            gx, gy = w / sw, h / sh
            texel_from_small = np.array([[gx, 0, 0.5 * gx - 0.5], [0, gy, 0.5 * gy - 0.5], [0, 0, 1]])
            self.plane_from_small = plane_from_texel @ texel_from_small
            self.detector = PlanarDetector(small)
            self.texture_small = small
        self.prev = None
        self.pts = np.zeros((0, 2))
        self.plane = np.zeros((0, 2))
        self.Hc = None  # current plane -> image homography

    def _acquire(self, img: np.ndarray) -> np.ndarray | None:
        if self.roi_H is not None:
            H, self.roi_H = self.roi_H, None  # the ROI is only valid on the first frame
            return H
        if self.detector is None:
            return None
        G = self.detector.detect(img)
        return None if G is None else G @ np.linalg.inv(self.plane_from_small)

    def _seed(self, img: np.ndarray, H: np.ndarray, keep_pts=None, keep_plane=None) -> np.ndarray | None:
        """Add corners inside the target's outline.  With a known texture the corners are found
        in a synthetic view of the texture through H (so their plane coordinates are exact) and
        located in the real image by LK from that view; this also refines H, which is returned
        (None when too few corners could be located)."""
        outline = apply_homography(H, self.outline_o)
        mask = quad_mask(img.shape, outline, shrink_px=4.0)
        if keep_pts is not None and len(keep_pts):
            for p in keep_pts:  # do not seed on top of corners still tracked
                cv2.circle(mask, (int(p[0]), int(p[1])), 6, 0, -1)
        n_new = self.max_corners - (0 if keep_pts is None else len(keep_pts))
        if n_new <= 0:
            return H
        if self.texture_small is not None:
            G = H @ self.plane_from_small  # texture px -> image px
            synth = cv2.warpPerspective(self.texture_small, G, (img.shape[1], img.shape[0]), flags=cv2.INTER_LINEAR)
            cand = good_features(synth, mask, n_new)
            if len(cand) == 0:
                return None
            cand_plane = apply_homography(np.linalg.inv(H), cand)
            located, ok = klt_track(synth, img, cand, self.win_px, self.levels, self.fb_max_px)
            new, new_plane = located[ok], cand_plane[ok]
        else:
            new = good_features(img, mask, n_new)
            new_plane = apply_homography(np.linalg.inv(H), new) if len(new) else np.zeros((0, 2))
        if keep_pts is not None and len(keep_pts):
            pts, plane = np.vstack([keep_pts, new]), np.vstack([keep_plane, new_plane])
        else:
            pts, plane = new, new_plane
        if len(pts) < self.min_inliers:
            return None
        fit = ransac_homography(plane, pts, self.ransac_px)
        if fit is None or fit.n_inliers < self.min_inliers:
            return None
        self.pts, self.plane = pts[fit.inliers], plane[fit.inliers]
        H2, _ = cv2.findHomography(self.plane, self.pts, 0)
        return fit.H if H2 is None else H2 / H2[2, 2]

    def _anchor(self, img: np.ndarray, H: np.ndarray) -> np.ndarray:
        """Remove the random-walk drift of frame-to-frame KLT: re-locate the corners by LK from
        a synthetic view of the texture through H (their plane coordinates are exact there)."""
        G = H @ self.plane_from_small
        synth = cv2.warpPerspective(self.texture_small, G, (img.shape[1], img.shape[0]), flags=cv2.INTER_LINEAR)
        start = apply_homography(H, self.plane)
        loc, ok = klt_track(synth, img, start, self.win_px, 1, self.fb_max_px)
        if ok.sum() < self.min_inliers:
            return H
        fit = ransac_homography(self.plane[ok], loc[ok], self.ransac_px)
        if fit is None or fit.n_inliers < self.min_inliers:
            return H
        idx = np.flatnonzero(ok)[fit.inliers]
        self.pts[idx] = loc[idx]
        H2, _ = cv2.findHomography(self.plane[idx], loc[idx], 0)
        return fit.H if H2 is None else H2 / H2[2, 2]

    def _lose(self, reason: str) -> TrackResult:
        self.Hc = None
        self.prev = None
        return lost(reason)

    def process(self, frame: Frame) -> TrackResult:
        img = self.undistort.image(grey(frame.image))
        recovered = False
        if self.Hc is None:
            H = self._acquire(img)
            if H is None:
                return lost("not-detected")
            H = self._seed(img, H)
            if H is None:
                return self._lose("too-few-corners")
            self.Hc, self.prev = H, img
            recovered = True
            quality = 1.0
        else:
            new, ok = klt_track(self.prev, img, self.pts, self.win_px, self.levels, self.fb_max_px)
            if ok.sum() < self.min_inliers:
                return self._lose("too-few-corners")
            fit = ransac_homography(self.plane[ok], new[ok], self.ransac_px)
            if fit is None or fit.n_inliers < self.min_inliers:
                return self._lose("inconsistent-motion")
            quality = fit.n_inliers / max(len(self.pts), 1)
            idx = np.flatnonzero(ok)[fit.inliers]
            H, _ = cv2.findHomography(self.plane[idx], new[idx], 0)
            H = fit.H if H is None else H / H[2, 2]
            self.pts, self.plane = new[idx], self.plane[idx]
            if self.anchor and self.texture_small is not None:
                H = self._anchor(img, H)
            self.Hc, self.prev = H, img
            if len(self.pts) < self.reseed_below:
                H2 = self._seed(img, H, self.pts, self.plane)
                if H2 is not None:
                    self.Hc = H2
        H = self.Hc
        if not is_plausible_quad(apply_homography(H, self.outline_o), min_area_px2=100.0):
            return self._lose("implausible-warp")
        pts = map_points(H, self.points_o)
        if np.any((pts[:, 0] < 0) | (pts[:, 0] > self.W - 1) | (pts[:, 1] < 0) | (pts[:, 1] > self.H - 1)):
            return self._lose("left-image")
        return TrackResult(self.undistort.to_camera(pts), float(np.clip(quality, 0.0, 1.0)), False, H, 0, "",
                           recovered)
