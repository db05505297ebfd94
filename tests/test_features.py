"""Point and marker features: centroids, ArUco/AprilTag corners, KLT, RANSAC, planar detection."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vsd.geometry.camera import intrinsics, project, transform_points
from vsd.geometry.se3 import hom, rpy_to_rot
from vsd.sim_drivers import render
from vsd.sim_drivers.textures import aruco_board, aruco_marker, marker_corners_m, natural_image, textured_target
from vsd.vision.features import (
    MarkerDetector,
    PlanarDetector,
    centroid,
    good_features,
    klt_track,
    ransac_homography,
)
from vsd.vision.warp import apply_homography, homography_from_corners

K = intrinsics(600.0, 600.0, 319.5, 239.5)


def _view(deg=(15, -10, 20), xyz=(0.01, -0.01, 0.42)):
    return hom(rpy_to_rot(np.radians(deg)), xyz)


def test_centroid_of_an_antialiased_disc_is_subpixel_exact():
    # an exactly anti-aliased disc: coverage by 8x8 supersampling of every pixel
    cu, cv, r = 23.37, 31.81, 9.0
    ss = (np.arange(8) + 0.5) / 8 - 0.5
    yy, xx = np.mgrid[0:60, 0:60]
    X = xx[..., None, None] + ss[None, None, None, :]
    Y = yy[..., None, None] + ss[None, None, :, None]
    img = (((X - cu) ** 2 + (Y - cv) ** 2) <= r * r).mean(axis=(2, 3)).astype(np.float32)
    c = centroid(img[10:50, 5:45], offset=(5, 10))
    np.testing.assert_allclose(c, [cu, cv], atol=0.01)
    assert centroid(np.zeros((5, 5))) is None


@pytest.mark.parametrize("dictionary", ["DICT_4X4_50", "DICT_APRILTAG_36h11"])
def test_marker_corners_match_the_projection(dictionary):
    side = 0.09
    tex = aruco_marker(7, side, dictionary, px=360)
    c_T_o = _view()
    img = render.render_planar(render.PlanarTexture(tex.image, tex.px_per_m[0]), K, c_T_o, 640, 480,
                               render.RenderOptions(noise_sigma=1.0, blur_sigma_px=0.6))
    found = MarkerDetector(dictionary).detect(img)
    assert list(found) == [7]
    truth = project(K, transform_points(c_T_o, marker_corners_m(side)))
    assert np.abs(found[7] - truth).max() < 0.5


def test_marker_board_gives_all_ids():
    tex, corners = aruco_board((3, 5, 8, 13), marker_m=0.035)
    img = render.render_planar(render.PlanarTexture(tex.image, tex.px_per_m[0]), K, _view(), 640, 480,
                               render.RenderOptions())
    found = MarkerDetector().detect(img)
    assert sorted(found) == [3, 5, 8, 13]
    for mid, c in found.items():
        truth = project(K, transform_points(_view(), corners[mid]))
        assert np.abs(c - truth).max() < 0.6


def test_ransac_rejects_outliers_and_recovers_the_homography():
    rng = np.random.default_rng(0)
    H_true = np.array([[1.1, 0.05, 20.0], [-0.03, 0.95, -8.0], [1e-4, -2e-4, 1.0]])
    src = rng.uniform(0, 300, (200, 2))
    dst = apply_homography(H_true, src) + rng.normal(0, 0.3, (200, 2))
    out = rng.choice(200, 60, replace=False)
    dst[out] += rng.uniform(-80, 80, (60, 2))
    fit = ransac_homography(src, dst, threshold_px=2.0)
    assert fit is not None
    assert not fit.inliers[out].any() or fit.inliers[out].mean() < 0.05
    assert fit.inliers.sum() >= 130
    grid = rng.uniform(0, 300, (20, 2))
    assert np.abs(apply_homography(fit.H, grid) - apply_homography(H_true, grid)).max() < 0.5
    assert fit.rms_px < 0.8
    assert ransac_homography(src[:3], dst[:3]) is None


def test_klt_tracks_points_and_flags_the_ones_it_loses():
    img0 = natural_image(320, 240, seed=4)
    M = np.array([[1.0, 0.02, 3.3], [-0.02, 1.0, -2.1]])
    img1 = cv2.warpAffine(img0, M, (320, 240), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REFLECT)
    pts = good_features(img0, max_corners=60)
    assert len(pts) >= 30
    # a point that moves out of the image cannot be tracked
    pts = np.vstack([pts, [[318.5, 120.0]]])
    img1[:, 300:] = 0
    new, ok = klt_track(img0, img1, pts)
    # M maps new-image coordinates to old: old = A new + b  => new = A^-1 (old - b)
    A, b = M[:, :2], M[:, 2]
    truth = (pts - b) @ np.linalg.inv(A).T
    good = ok & (truth[:, 0] < 295)
    assert good.sum() >= 0.7 * len(pts)
    assert np.median(np.linalg.norm(new[good] - truth[good], axis=1)) < 0.1
    assert not ok[-1]


def test_planar_detector_finds_a_known_texture_from_scratch():
    tex = textured_target(0.12, 480, seed=2)
    c_T_o = _view((25, -15, 140), (0.02, 0.01, 0.5))
    img = render.render_planar(render.PlanarTexture(tex.image, tex.px_per_m[0]), K, c_T_o, 640, 480,
                               render.RenderOptions(noise_sigma=2.0, gain=0.8, bias=20))
    small = cv2.resize(tex.image, (240, 240), interpolation=cv2.INTER_AREA)
    G = PlanarDetector(small).detect(img)
    assert G is not None
    # compare with the true small-texture -> image homography at the texture corners
    corners_o = np.array([[-0.06, -0.06, 0], [0.06, -0.06, 0], [0.06, 0.06, 0], [-0.06, 0.06, 0]])
    truth = project(K, transform_points(c_T_o, corners_o))
    small_corners = np.array([[-0.5, -0.5], [239.5, -0.5], [239.5, 239.5], [-0.5, 239.5]])
    assert np.abs(apply_homography(G, small_corners) - truth).max() < 3.0
    # nothing to find in an empty frame
    assert PlanarDetector(small).detect(np.full((480, 640), 70, np.uint8)) is None
    assert homography_from_corners(small_corners, truth).shape == (3, 3)
