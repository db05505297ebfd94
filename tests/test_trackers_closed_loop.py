"""Closed loop on real pixels: the course's `general` case, a textured target rendered every
iteration (vsd.sim_drivers.render), tracked by the "esm" adapter, pose by IPPE, and the
2-1/2-D law driving the camera (vsd.sim.closed_loop.simulate)."""

from __future__ import annotations

import numpy as np
import pytest

from vsd.config import TargetConfig
from vsd.geometry.camera import pixels_to_normalized, project, transform_points
from vsd.geometry.se3 import inv
from vsd.interfaces import CameraInfo, Frame
from vsd.sim.cases import builtin_case
from vsd.sim.closed_loop import Measurement, simulate
from vsd.sim.render import target_frame
from vsd.sim_drivers import render
from vsd.sim_drivers.textures import textured_target
from vsd.vision.pose import point_depths, pose_from_points
from vsd.vision.trackers import build


class TrackedCamera:
    """A Measurer: render the textured target at the true pose, track it, PnP."""

    def __init__(self, case, tracker_name="esm", start_known=False):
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
        self.texture = render.PlanarTexture(tex.image, tex.px_per_m[0])
        h = size / 2
        square = np.array([[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]])
        roi = project(case.K, transform_points(inv(case.w_T_c0) @ w_T_o, square))  # known start view
        options = {"roi_px": roi.tolist()} if start_known else {}  # else: found by ORB + RANSAC
        self.tracker = build(tracker_name, options,
                             CameraInfo(case.width, case.height, 30.0, case.K),
                             TargetConfig("texture", pts, 0.01, size), tex)
        self.opts = render.RenderOptions(noise_sigma=2.0, blur_sigma_px=0.7)
        self.max_point_error_px = 0.0
        self.lost = 0

    def measure(self, w_T_c, iteration):
        c_T_o = inv(w_T_c) @ self.w_T_o
        img = render.render_planar(self.texture, self.case.K, c_T_o, self.case.width, self.case.height,
                                   self.opts, np.random.default_rng(iteration))
        r = self.tracker.process(Frame(img, iteration, 0))
        if r.lost:
            self.lost += 1
            return None
        truth = project(self.case.K, transform_points(c_T_o, self.points_o))
        self.max_point_error_px = max(self.max_point_error_px, float(np.abs(r.points_px - truth).max()))
        c_T_o_est, _ = pose_from_points(self.points_o, r.points_px, self.case.K)
        return Measurement(xy=pixels_to_normalized(self.case.K, r.points_px),
                           Z=point_depths(c_T_o_est, self.points_o),
                           c_T_o=c_T_o_est @ inv(self.w_T_o), uv=r.points_px)


@pytest.mark.timeout(90)
@pytest.mark.parametrize("law, start_known", [("2.5d", False), ("pbvs-object", True)])
def test_esm_closes_the_loop_on_the_general_case(law, start_known):
    """start_known=False: the first view (about 60 deg oblique) is found by the tracker's own
    view-simulated ORB acquisition; True: the start pose is given as roi_px."""
    case = builtin_case("general")
    cam = TrackedCamera(case, start_known=start_known)
    res = simulate(case, law, measurer=cam)
    assert res.converged, f"{law}: {res.stop_reason} after {res.iterations} iterations"
    assert cam.lost == 0
    assert res.final_feature_error_px < 1.0
    assert cam.max_point_error_px < 0.2  # tracking error along the whole trajectory
