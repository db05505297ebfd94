"""Planar template trackers for the daemon: "esm" (ESM on SL(3)) and "lk" (IC Lucas-Kanade).

The template is the target's texture (or a region of the first frame); its corners are tracked
by homography from frame to frame and the target points are mapped through it.

Policy per frame:

1. Acquire (first frame, or after a loss): find the template from scratch with ORB features +
   RANSAC (:class:`vsd.vision.features.PlanarDetector`); ``template = "first-frame"`` acquires
   from ``roi_px`` on the first frame instead.
2. Track: align from the previous homography (optionally predicted with the last inter-frame
   motion), within the iteration budget.
3. Validate: ZNCC >= ``min_zncc``, at least ``min_visible`` of the template inside the image, a
   convex non-degenerate quad, an area change between frames within ``max_area_change``, and the
   target points inside the image.  A frame that fails is reported lost with the reason, and the
   tracker goes back to 1 (every ``redetect_every`` frames) -- the recovery policy; a frame that
   re-acquires is flagged ``recovered``.

Options (``[vision.options]``, all optional): ``template`` ("texture" | "first-frame"),
``texture_file`` (an image of the printed target, ``target.size_m`` wide; default: the
procedural texture of ``target.kind``), ``texture_seed`` (int, 0), ``px_per_m`` (texture
resolution, 4000), ``roi_px`` (4x2 image
corners, in the first frame, of the target square of side ``target.size_m`` centred on o, in the
order (-x,-y), (+x,-y), (+x,+y), (-x,+y) of o: required for "first-frame"; with "texture" it
replaces the first acquisition, e.g. when the start pose is known), ``template_px`` (template
width, 128), ``max_iterations`` (50), ``min_zncc`` (0.75), ``min_visible`` (0.5),
``max_area_change`` (1.6), ``photometric`` (true), ``predict`` ("none" | "velocity"),
``redetect_every`` (frames, 1), ``detect_features`` (ORB features for acquisition, 1500),
``search_px`` (48: after a loss, features are matched within this radius of the last good
pose, growing by a quarter per lost frame, so a repetitive texture is not re-acquired one
repeat away), ``lock_check`` ("full": also converged, a noise-aware ZNCC and a forward-backward restart,
vsd/vision/lock.py; "zncc": the ZNCC gate only).  A template that cannot be tracked (too little
texture, the aperture problem: :func:`vsd.vision.lock.template_problem`) is refused with the
reason: a config error for a texture, a lost frame ``untrackable-template`` for a first-frame
ROI (the next frame is tried).
"""

from __future__ import annotations

import numpy as np
import cv2

from vsd.config_reader import Section, check_array
from vsd.errors import ConfigError
from vsd.interfaces import CameraInfo, Frame
from vsd.vision import lock
from vsd.vision.esm import ESM
from vsd.vision.features import PlanarDetector, grey
from vsd.vision.lk import InverseCompositionalLK
from vsd.vision.trackers import TrackResult, Undistorter, lost, map_points
from vsd.vision.warp import apply_homography, homography_from_corners, is_plausible_quad, template_corners


def texture_parts(source) -> tuple[np.ndarray, np.ndarray]:
    """(image uint8, plane_from_texel (3,3)) from any supported template source."""
    if isinstance(source, tuple) and len(source) == 3:
        img, w_m, h_m = source
        img = np.asarray(img)
        h, w = img.shape[:2]
        return img, np.array([[w_m / w, 0, -w_m / 2 + 0.5 * w_m / w], [0, h_m / h, -h_m / 2 + 0.5 * h_m / h], [0, 0, 1]])
    img = np.asarray(source.image)
    if hasattr(source, "plane_from_px"):  # vsd.sim_drivers.textures.PlanarTexture
        return img, source.plane_from_px()
    if hasattr(source, "texel_to_object"):  # vsd.sim_drivers.render.PlanarTexture
        return img, np.asarray(source.texel_to_object(0), float)
    raise TypeError(f"unsupported template source {type(source).__name__}")


def configured_texture(target, texture_file, px_per_m: float, seed: int):
    """The target's texture: an image file (``vision.options.texture_file``: the printed
    target, width = ``target.size_m``, height from the aspect ratio) or else the procedural
    texture of ``target.kind`` (:func:`vsd.sim_drivers.textures.target_texture`, as the
    simulated camera renders it)."""
    if texture_file is not None:
        if not isinstance(texture_file, str) or not texture_file:
            raise ConfigError("vision.options.texture_file", "must be a path to an image file")
        img = cv2.imread(texture_file, cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise ConfigError("vision.options.texture_file", f"cannot read an image from {texture_file!r}")
        h, w = img.shape
        return img, target.size_m, target.size_m * h / w
    from vsd.sim_drivers.textures import target_texture

    try:
        return target_texture(target.kind, target.points, target.size_m, target.dot_radius_m, px_per_m, seed,
                              target.dictionary, target.marker_id)
    except ValueError as exc:
        raise ConfigError("target.kind", str(exc)) from None


class PlanarTracker:
    """Base of the homography trackers; subclasses set ``aligner_class``."""

    aligner_class = ESM

    def __init__(self, options: dict, camera_info: CameraInfo, target, template_source=None):
        s = Section(options, "vision.options")
        self.mode = s.str("template", "texture", choices=("texture", "first-frame"))
        seed = s.int("texture_seed", 0, lo=0)
        texture_file = s.raw("texture_file", None)
        px_per_m = s.float("px_per_m", 4000.0, lo=100.0, hi=1e6)
        roi = s.raw("roi_px", None)
        template_px = s.int("template_px", 128, lo=16, hi=1024)
        max_it = s.int("max_iterations", 50, lo=1, hi=1000)
        self.min_zncc = s.float("min_zncc", 0.75, lo=-1.0, hi=1.0)
        self.min_visible = s.float("min_visible", 0.5, lo=0.05, hi=1.0)
        self.max_area_change = s.float("max_area_change", 1.6, lo=1.0, lo_open=True, hi=100.0)
        photometric = s.bool("photometric", True)
        self.predict = s.str("predict", "none", choices=("none", "velocity"))
        self.redetect_every = s.int("redetect_every", 1, lo=1, hi=10000)
        n_features = s.int("detect_features", 1500, lo=100, hi=20000)
        self.lock_check = s.str("lock_check", "full", choices=("full", "zncc"))
        self.search_px = s.float("search_px", 48.0, lo=4.0, hi=10000.0)
        s.finish()
        self.camera_info = camera_info
        self.undistort = Undistorter(camera_info)
        self.points_o = np.asarray(target.points, float)
        self.W, self.H = camera_info.width, camera_info.height
        self.roi = None
        half = target.size_m / 2.0
        self.square_o = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
        if roi is not None:
            self.roi = check_array(roi, "vision.options.roi_px", (4, 2))
            if not is_plausible_quad(self.roi):
                raise ConfigError("vision.options.roi_px", "must be a convex quad TL, TR, BR, BL (clockwise in the image)")
        self.roi_pending = self.roi is not None
        if self.mode == "first-frame":
            if roi is None:
                raise ConfigError("vision.options.roi_px", "is required with template = \"first-frame\"")
            # the first-frame template spans the target square of side size_m
            self.template_w = self.template_h = template_px
            self.plane_from_template = homography_from_corners(
                template_corners(template_px, template_px),
                np.array([[-half, -half], [half, -half], [half, half], [-half, half]]))
            self.template = None
            self._aligner_kwargs = dict(max_iterations=max_it, photometric=photometric)
            self.aligner = None
            self.detector = None
            self._n_features = n_features
        else:
            if template_source is None:
                template_source = configured_texture(target, texture_file, px_per_m, seed)
            tex, plane_from_texel = texture_parts(template_source)
            tex = grey(np.asarray(tex, np.uint8))
            th, tw = tex.shape
            self.template_w = template_px
            self.template_h = max(16, int(round(template_px * th / tw)))
            self.template = cv2.resize(tex, (self.template_w, self.template_h), interpolation=cv2.INTER_AREA)
            problem = lock.template_problem(self.template)
            if problem:  # refused when taught, not tracked badly
                raise ConfigError("vision.options.texture_file" if texture_file is not None else "target.kind",
                                  f"the template cannot be tracked: {problem}")
            # template px -> texel: centres of the resampled pixels
            fx, fy = tw / self.template_w, th / self.template_h
            texel_from_template = np.array([[fx, 0, 0.5 * fx - 0.5], [0, fy, 0.5 * fy - 0.5], [0, 0, 1]])
            self.plane_from_template = plane_from_texel @ texel_from_template
            self.aligner = self.aligner_class(self.template, max_iterations=max_it, photometric=photometric)
            self.detector = self._make_detector(tex, texel_from_template, n_features)
        self.template_refused = ""  # why the last first-frame template was refused
        self.G_last_good = None  # the last validated pose: the re-detection's motion prior
        self.G = None          # template px -> image px, current
        self.G_prev = None
        self.frames_since_loss = 0
        self.ever_tracked = False

    # -- helpers --------------------------------------------------------------------------------
    def _make_detector(self, image: np.ndarray, texel_from_template: np.ndarray, n_features: int):
        """ORB detector on a moderately sized copy of the texture (<= 480 px wide)."""
        h, w = image.shape
        f = min(1.0, 480.0 / max(w, h))
        small = cv2.resize(image, (max(16, int(round(w * f))), max(16, int(round(h * f)))),
                           interpolation=cv2.INTER_AREA) if f < 1.0 else image
        sh, sw = small.shape
        gx, gy = w / sw, h / sh
        texel_from_small = np.array([[gx, 0, 0.5 * gx - 0.5], [0, gy, 0.5 * gy - 0.5], [0, 0, 1]])
        self._template_from_small = np.linalg.inv(texel_from_template) @ texel_from_small
        return PlanarDetector(small, n_features=n_features)

    def _first_frame_template(self, img: np.ndarray) -> str:
        """Take the template from ``roi_px`` of this frame; '' or why it cannot be tracked (then
        nothing is taken and the next frame is tried)."""
        G = homography_from_corners(template_corners(self.template_w, self.template_h), self.roi)
        template = cv2.warpPerspective(img, G, (self.template_w, self.template_h),
                                       flags=cv2.INTER_AREA | cv2.WARP_INVERSE_MAP)
        problem = lock.template_problem(template)
        if problem:
            if problem != self.template_refused:
                self.template_refused = problem
                import sys

                print(f"vsd: the first-frame template (vision.options.roi_px) cannot be tracked: {problem}",
                      file=sys.stderr, flush=True)
            return problem
        self.template = template
        self.aligner = self.aligner_class(self.template, **self._aligner_kwargs)
        self.detector = PlanarDetector(self.template, n_features=self._n_features)
        self._template_from_small = np.eye(3)
        self.G = G
        self.roi_pending = False
        return ""

    def _detect(self, img: np.ndarray, G_prior: np.ndarray | None = None, radius_px: float | None = None) -> np.ndarray | None:
        """Template px -> image px from features, optionally within ``radius_px`` of where
        ``G_prior`` (template px -> image px) puts the template."""
        prior = None if G_prior is None else G_prior @ self._template_from_small
        H = self.detector.detect(img, G_prior=prior, radius_px=radius_px)
        if H is None:
            return None
        return H @ np.linalg.inv(self._template_from_small)

    def _search_radius(self) -> float | None:
        """The re-detection window around the last good pose: ``search_px``, growing by a
        quarter per lost frame; None (search everywhere) once it spans the image or there was
        no good pose yet."""
        if self.G_last_good is None:
            return None
        r = self.search_px * (1.0 + 0.25 * max(0, self.frames_since_loss - 1))
        return r if r < max(self.W, self.H) else None

    def _validate(self, r, G_from: np.ndarray | None, img: np.ndarray) -> str:
        if r.iterations == 0 or not np.all(np.isfinite(r.G)):
            return "diverged"
        if not r.plausible:
            return "implausible-warp"
        if r.visible_fraction < self.min_visible:
            return "left-image"
        if r.zncc < self.min_zncc:
            return "low-zncc"
        if self.lock_check == "full":  # converged, noise-aware ZNCC, forward-backward (vsd/vision/lock.py)
            reason = lock.check(self.aligner, img, r, self.min_zncc, self.min_visible)
            if reason:
                return reason
        if G_from is not None:
            a0 = _quad_area(apply_homography(G_from, self.aligner.corners_template))
            a1 = _quad_area(r.corners_px)
            if a0 <= 0 or not (1.0 / self.max_area_change <= a1 / a0 <= self.max_area_change):
                return "implausible-warp"
        return ""

    # -- per frame --------------------------------------------------------------------------------
    def process(self, frame: Frame) -> TrackResult:
        img = self.undistort.image(grey(frame.image))
        recovered = False
        if self.aligner is None:  # first-frame template
            problem = self._first_frame_template(img)
            if problem:
                return lost("untrackable-template")
            recovered = True
        G_from = None
        if self.G is None and self.roi_pending:
            # the first frame's target square is given: start there instead of detecting
            self.roi_pending = False
            H = homography_from_corners(self.square_o, self.roi)  # plane -> image
            G0 = H @ self.plane_from_template
            recovered = True
        elif self.G is None:
            if self.frames_since_loss % self.redetect_every != 0:
                self.frames_since_loss += 1
                return lost("not-detected")
            self.frames_since_loss += 1
            radius = self._search_radius()
            G0 = self._detect(img, self.G_last_good if radius is not None else None, radius)
            if G0 is None:
                return lost("not-detected")
            recovered = True
        else:
            G0 = self.G
            G_from = self.G
            if self.predict == "velocity" and self.G_prev is not None:
                G0 = self.G @ np.linalg.inv(self.G_prev) @ self.G
        # from the previous frame's estimate the motion is usually small: no coarse restarts
        # first (they are for rough guesses, and a foreshortened view can fool the coarse
        # ZNCC); if that fails, retry with restarts (a fast jump), then re-detect
        tracking = G_from is not None
        r = self.aligner.align(img, G0, restarts=not tracking)
        iterations = r.iterations
        reason = self._validate(r, G_from, img)
        if reason and tracking:
            r2 = self.aligner.align(img, self.G, restarts=True)
            iterations += r2.iterations
            reason2 = self._validate(r2, G_from, img)
            if not reason2 or r2.zncc > r.zncc:
                r, reason = r2, reason2
        if reason and tracking and self.detector is not None:
            G_det = self._detect(img, self.G, self.search_px)  # near the last pose: not a neighbouring repeat
            if G_det is not None:
                r2 = self.aligner.align(img, G_det, restarts=True)
                iterations += r2.iterations
                reason2 = self._validate(r2, None, img)
                if not reason2:
                    r, reason, recovered = r2, "", True
        if not reason:
            H = r.G @ np.linalg.inv(self.plane_from_template)
            H = H / H[2, 2]
            pts = map_points(H, self.points_o)
            if not np.all(np.isfinite(pts)):
                reason = "implausible-warp"
            elif np.any((pts[:, 0] < 0) | (pts[:, 0] > self.W - 1) | (pts[:, 1] < 0) | (pts[:, 1] > self.H - 1)):
                reason = "left-image"
        if reason:
            self.G = None
            self.G_prev = None
            self.frames_since_loss = 1
            return lost(reason, iterations)
        self.G_prev = self.G if G_from is not None else None
        self.G = r.G
        self.G_last_good = r.G
        self.ever_tracked = True
        self.frames_since_loss = 0
        # H and the points live in the ideal pinhole image; report points in the camera's pixels
        return TrackResult(self.undistort.to_camera(pts), float(np.clip(r.zncc, 0.0, 1.0)), False, H,
                           iterations, "", recovered)


def _quad_area(c: np.ndarray) -> float:
    x, y = c[:, 0], c[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


class ESMTracker(PlanarTracker):
    """ESM homography tracking of a planar textured target (see the module docstring)."""

    aligner_class = ESM


class LKTracker(PlanarTracker):
    """Inverse-compositional Lucas-Kanade baseline, same policy as :class:`ESMTracker`."""

    aligner_class = InverseCompositionalLK
