"""``vsd sim --render``: the rendered camera and the real dot tracker in the offline loop.

Instead of the exact projection, every iteration renders the target as the simulated camera
of the daemon does (:mod:`vsd.sim_drivers.render`: a printed dot target warped through the
pinhole model, blur and sensor noise), finds and orders the dots with the daemon's own
tracker (:mod:`vsd.vision.blobs`), and estimates the pose and depths by PnP
(:mod:`vsd.vision.pose`, IPPE).  The laws then see measured features, like in the daemon.

The case's points must be coplanar (a printed target): they are drawn as black dots on a
white square, the first one larger so the order survives any rotation (the symmetric case).
Dot radius: 7 % of the smallest distance between points; the square extends 60 % beyond
the points.  Sensor: noise sigma 2 grey levels, blur 0.7 px (the daemon's defaults), noise
seeded per iteration.  A target the tracker cannot find (a dot out of the image, behind the
camera, too small) stops the run with ``target-lost``; convergence is judged on the true
projection, as in the ideal loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vsd.geometry.camera import pixels_to_normalized
from vsd.geometry.se3 import hom, inv
from vsd.sim.cases import Case
from vsd.sim.closed_loop import Measurement
from vsd.sim_drivers.render import RenderOptions, dots_texture, render_planar
from vsd.vision.blobs import detect_dots, order_dots, polygon_winding
from vsd.vision.pose import point_depths, pose_from_points

TEXTURE_SIZE_PX = 1600
KEPT_FRAMES = 16  # rendered frames a run keeps for its plot (plus always the newest)


@dataclass(frozen=True)
class KeptFrame:
    """A rendered frame: ``image`` (H,W) uint8, the ``iteration`` it was rendered at and the
    tracked points ``uv`` (N,2) [px] in target order (None: the tracker lost the target)."""

    iteration: int
    image: np.ndarray
    uv: np.ndarray | None


class FrameKeeper:
    """Keeps a bounded, evenly spaced selection of a run's frames whose length is not known
    ahead: every ``stride``-th iteration, the stride doubling when ``capacity`` is exceeded,
    and always the newest frame (the end of the run)."""

    def __init__(self, capacity: int = KEPT_FRAMES):
        self.capacity = capacity
        self.stride = 1
        self.kept: dict[int, KeptFrame] = {}
        self.newest: KeptFrame | None = None

    def add(self, frame: KeptFrame) -> None:
        self.newest = frame
        if frame.iteration % self.stride:
            return
        self.kept[frame.iteration] = frame
        if len(self.kept) > self.capacity:
            self.stride *= 2
            self.kept = {k: f for k, f in self.kept.items() if k % self.stride == 0}

    def selection(self, n: int = 4) -> list[KeptFrame]:
        """Up to ``n`` frames in iteration order: the first, the newest, evenly between."""
        frames = sorted(self.kept.values(), key=lambda f: f.iteration)
        if self.newest is not None and (not frames or frames[-1].iteration != self.newest.iteration):
            frames.append(self.newest)
        if len(frames) <= n:
            return frames
        idx = np.unique(np.round(np.linspace(0, len(frames) - 1, n)).astype(int))
        return [frames[i] for i in idx]


def target_frame(points_w: np.ndarray) -> np.ndarray:
    """w_T_o of a frame o centred on the points with its z axis normal to their plane;
    ValueError when the points are not coplanar (within 0.1 % of their extent)."""
    centroid = points_w.mean(axis=0)
    _u, s, Vt = np.linalg.svd(points_w - centroid)
    if s[2] > 1e-3 * s[0]:
        raise ValueError("--render needs coplanar target points (a printed target)")
    x, z = Vt[0], Vt[2]
    y = np.cross(z, x)
    return hom(np.column_stack([x, y, z]), centroid)


class RenderedCamera:
    """A :class:`vsd.sim.closed_loop.Measurer` rendering the case's target and tracking it."""

    def __init__(self, case: Case, seed: int = 0, opts: RenderOptions | None = None):
        self.case = case
        self.w_T_o = target_frame(case.points_w)
        self.points_o = (case.points_w - self.w_T_o[:3, 3]) @ self.w_T_o[:3, :3]
        self.points_o[:, 2] = 0.0
        d = np.linalg.norm(self.points_o[:, None, :] - self.points_o[None, :, :], axis=2)
        spacing = float(d[d > 0].min())
        size_m = 2.0 * float(np.abs(self.points_o[:, :2]).max()) * 1.6
        self.texture = dots_texture(self.points_o, 0.07 * spacing, size_m,
                                    px_per_m=TEXTURE_SIZE_PX / size_m)
        self.opts = opts or RenderOptions(noise_sigma=2.0, blur_sigma_px=0.7)
        self.winding = polygon_winding(case.desired_uv)
        self.seed = seed
        self.last_image: np.ndarray | None = None
        self.frames = FrameKeeper()

    def measure(self, w_T_c: np.ndarray, iteration: int) -> Measurement | None:
        c_T_o = inv(w_T_c) @ self.w_T_o
        img = render_planar(self.texture, self.case.K, c_T_o, self.case.width, self.case.height,
                            self.opts, rng=np.random.default_rng(self.seed + iteration))
        self.last_image = img
        cents, areas = detect_dots(img)
        uv = order_dots(cents, areas, self.points_o.shape[0], self.winding)
        self.frames.add(KeptFrame(iteration, img, None if uv is None else np.asarray(uv, float).copy()))
        if uv is None:
            return None
        pose = pose_from_points(self.points_o, uv, self.case.K)
        if pose is None:
            return None
        c_T_o_est, _rms = pose
        Z = point_depths(c_T_o_est, self.points_o)
        if not np.all(Z > 0):
            return None
        # the laws' object frame is the world (goal cd_T_o = cd_T_w)
        return Measurement(xy=pixels_to_normalized(self.case.K, uv), Z=Z,
                           c_T_o=c_T_o_est @ inv(self.w_T_o), uv=uv)


class TrackedCamera:
    """A Measurer for textured targets: render a photo-like texture on the target plane, track
    it with a tracker of :mod:`vsd.vision.trackers` ("esm", "lk", "klt"), PnP for the pose.

    The texture covers the points' square extended by 60 %, facing the desired camera (o's z
    away from it).  The first view is found by the tracker's own detection, or from the known
    start pose with ``start_known`` (its ROI).  ``max_point_error_px`` records the tracking
    error against the truth along the run (the simulation knows it).
    """

    def __init__(self, case: Case, tracker_name: str = "esm", start_known: bool = False, seed: int = 0,
                 opts: RenderOptions | None = None):
        from vsd.config import TargetConfig
        from vsd.geometry.camera import project, transform_points
        from vsd.interfaces import CameraInfo
        from vsd.sim_drivers.render import PlanarTexture
        from vsd.sim_drivers.textures import textured_target
        from vsd.vision.trackers import build

        self.case = case
        w_T_o = target_frame(case.points_w)
        if (inv(w_T_o) @ case.w_T_cd)[2, 3] > 0:  # face the desired camera (o's z away from it)
            w_T_o = w_T_o @ np.diag([1.0, -1.0, -1.0, 1.0])
        self.w_T_o = w_T_o
        pts = (case.points_w - w_T_o[:3, 3]) @ w_T_o[:3, :3]
        pts[:, 2] = 0.0
        self.points_o = pts
        size = 2.0 * float(np.abs(pts[:, :2]).max()) * 1.6
        tex = textured_target(size, 800, seed=3)
        self.texture = PlanarTexture(tex.image, tex.px_per_m[0])
        h = size / 2
        square = np.array([[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]])
        roi = project(case.K, transform_points(inv(case.w_T_c0) @ w_T_o, square))
        options = {"roi_px": roi.tolist()} if start_known else {}  # else: found by detection
        self.tracker = build(tracker_name, options, CameraInfo(case.width, case.height, 30.0, case.K),
                             TargetConfig("texture", pts, 0.01, size), tex)
        self.opts = opts or RenderOptions(noise_sigma=2.0, blur_sigma_px=0.7)
        self.seed = seed
        self.max_point_error_px = 0.0
        self.lost = 0
        self.frames = FrameKeeper()
        self._project = project
        self._transform = transform_points

    def measure(self, w_T_c: np.ndarray, iteration: int) -> Measurement | None:
        from vsd.interfaces import Frame

        c_T_o = inv(w_T_c) @ self.w_T_o
        img = render_planar(self.texture, self.case.K, c_T_o, self.case.width, self.case.height,
                            self.opts, np.random.default_rng(self.seed + iteration))
        r = self.tracker.process(Frame(img, iteration, 0))
        lost = r is None or r.lost
        self.frames.add(KeptFrame(iteration, img, None if lost else np.asarray(r.points_px, float).copy()))
        if lost:
            self.lost += 1
            return None
        truth = self._project(self.case.K, self._transform(c_T_o, self.points_o))
        self.max_point_error_px = max(self.max_point_error_px, float(np.abs(r.points_px - truth).max()))
        pose = pose_from_points(self.points_o, r.points_px, self.case.K)
        if pose is None:
            return None
        c_T_o_est, _ = pose
        return Measurement(xy=pixels_to_normalized(self.case.K, r.points_px),
                           Z=point_depths(c_T_o_est, self.points_o),
                           c_T_o=c_T_o_est @ inv(self.w_T_o), uv=r.points_px)


def rendered_measurer(case: Case, tracker: str = "dots"):
    """The factory `vsd sim --render [--tracker NAME]` uses (ValueError for a non-planar target):
    the dot target with the dot tracker, or a textured target with ESM, LK or KLT."""
    if tracker == "dots":
        return RenderedCamera(case)
    return TrackedCamera(case, tracker)
