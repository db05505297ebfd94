"""Depth from a calibrated stereo pair (issue 14): sparse triangulation is exact on noise-free
matches; dense depth (rectify, SGBM, reproject) on a rendered textured plane is within a fraction
of a percent of the plane's depth."""

from __future__ import annotations

import numpy as np

from vsd.geometry.camera import intrinsics, project, transform_points
from vsd.geometry.se3 import hom, rot_from_thetau
from vsd.sim_drivers.render import PlanarTexture, RenderOptions, render_planar
from vsd.sim_drivers.textures import natural_image
from vsd.vision.stereo import StereoRig, depth_sigma_m

K = intrinsics(800.0, 800.0, 320.0, 240.0)
R_T_L = hom(rot_from_thetau(np.radians([0.5, -1.0, 0.2])), np.array([-0.06, 0.002, 0.001]))


def rig() -> StereoRig:
    return StereoRig(K, K, R_T_L[:3, :3], R_T_L[:3, 3], (640, 480))


def test_sparse_triangulation_is_exact_on_noise_free_matches():
    rng = np.random.default_rng(0)
    X_l = np.column_stack([rng.uniform(-0.2, 0.2, (30, 2)), rng.uniform(0.3, 1.0, 30)])
    uv_l = project(K, X_l)
    uv_r = project(K, transform_points(R_T_L, X_l))
    assert np.abs(rig().triangulate(uv_l, uv_r) - X_l).max() < 1e-9


def test_dense_depth_of_a_textured_plane_at_half_a_metre():
    s = rig()
    Z = 0.5
    texture = PlanarTexture(natural_image(640, 480, seed=3), px_per_m=640 / (1.6 * 0.8 * Z))
    l_T_o = hom(rot_from_thetau(np.radians([0.0, 20.0, 0.0])), np.array([0.0, 0.0, Z]))
    opts = RenderOptions(noise_sigma=1.0)
    rng = np.random.default_rng(1)
    left = render_planar(texture, K, l_T_o, 640, 480, opts, rng)
    right = render_planar(texture, K, R_T_L @ l_T_o, 640, 480, opts, rng)
    depth = s.depth_map(left, right, max_disparity_px=160)
    n = s.R1 @ l_T_o[:3, 2]
    d = float(n @ (s.R1 @ l_T_o[:3, 3]))
    Kr = s.P1[:3, :3]
    u, v = np.meshgrid(np.arange(640), np.arange(480))
    rays = np.stack([(u - Kr[0, 2]) / Kr[0, 0], (v - Kr[1, 2]) / Kr[1, 1], np.ones(u.shape)], axis=-1)
    Z_true = d / (rays @ n)
    region = (slice(40, 440), slice(200, 600))  # right of SGBM's unmatched left band
    got, want = depth[region], Z_true[region]
    ok = np.isfinite(got)
    assert ok.mean() > 0.9
    err = np.abs(got[ok] - want[ok])
    assert np.median(err) < 0.005 * Z, np.median(err)
    # and the first-order prediction has the right size: 0.1 px of disparity noise at 0.5 m
    assert 0.2e-3 < depth_sigma_m(Z, s.focal_px, s.baseline_m, 0.1) < 1e-3
