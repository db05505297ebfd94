"""Homography decomposition with the course's disambiguation, and the servo inputs from it."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vsd.geometry.camera import intrinsics, project, transform_points
from vsd.geometry.se3 import hom, rpy_to_rot, thetau_from_rot
from vsd.vision.homography import (
    decompose,
    depths_from_homography,
    euclidean_homography,
    homography_from_poses,
    inputs_from_homography,
    inputs_from_poses,
    normalized,
    pose_from_plane_homography,
    rho_z,
    rho_z_course,
    select,
)

K = intrinsics(600.0, 600.0, 319.5, 239.5)
PTS = np.array([[-0.045, -0.045, 0], [0.045, -0.045, 0], [0.045, 0.045, 0], [-0.045, 0.045, 0],
                [0.0, 0.03, 0], [-0.02, 0.0, 0]])


def _poses(rng):
    cd = hom(rpy_to_rot(np.radians(rng.uniform(-15, 15, 3))), [*rng.uniform(-0.02, 0.02, 2), 0.45])
    c = hom(rpy_to_rot(np.radians(rng.uniform(-35, 35, 3))), [*rng.uniform(-0.06, 0.06, 2), rng.uniform(0.4, 0.7)])
    return c, cd


@pytest.mark.parametrize("seed", range(8))
def test_inputs_from_an_exact_homography_equal_those_from_poses(seed):
    rng = np.random.default_rng(seed)
    c, cd = _poses(rng)
    G = homography_from_poses(c, cd, K)
    ms = project(K, transform_points(cd, PTS))
    m = project(K, transform_points(c, PTS))
    np.testing.assert_allclose(cv2.perspectiveTransform(ms[None], G)[0], m, atol=1e-9)
    Zs = transform_points(cd, PTS)[0, 2]
    a = inputs_from_homography(G, K, ms[0], m[0], ms, m, n_ref=cd[:3, 2], Z_star=Zs)
    b = inputs_from_poses(c, cd, PTS[0])
    np.testing.assert_allclose(a.thetau, b.thetau, atol=1e-9)
    assert a.rho_Z == pytest.approx(b.rho_Z, abs=1e-9)
    np.testing.assert_allclose(a.cd_t_c, b.cd_t_c, atol=1e-9)
    assert a.Z == pytest.approx(transform_points(c, PTS)[0, 2], abs=1e-9)
    np.testing.assert_allclose(a.xy, b.xy, atol=1e-12)


def test_course_rho_formula_agrees_and_depths_follow():
    rng = np.random.default_rng(42)
    c, cd = _poses(rng)
    G = homography_from_poses(c, cd, K)
    ms = project(K, transform_points(cd, PTS))
    m = project(K, transform_points(c, PTS))
    H = euclidean_homography(G, K, ms)
    motion = select(decompose(G, K), K, ms, m, cd[:3, 2])
    rz = rho_z(H, normalized(K, ms))
    np.testing.assert_allclose(rho_z_course(H, motion, normalized(K, ms), normalized(K, m)), rz, rtol=1e-9)
    Z_true = transform_points(c, PTS)[:, 2]
    Zs = transform_points(cd, PTS)[:, 2]
    np.testing.assert_allclose(depths_from_homography(G, K, ms, Zs), Z_true, rtol=1e-9)


def test_visibility_test_keeps_the_true_solution_and_the_normal_picks_it():
    hits = 0
    for seed in range(30):
        rng = np.random.default_rng(100 + seed)
        c, cd = _poses(rng)
        G = homography_from_poses(c, cd, K)
        ms = project(K, transform_points(cd, PTS))
        m = project(K, transform_points(c, PTS))
        sols = decompose(G, K)
        assert len(sols) == 4
        vis = [s for s in sols if np.all(normalized(K, ms) @ s.n_star > 0)
               and np.all(normalized(K, m) @ (s.R @ s.n_star) > 0)]
        true_R = (c @ np.linalg.inv(cd))[:3, :3]
        assert 1 <= len(vis) <= 2  # the pairs (n, -n) go; sometimes the current view drops one more
        assert any(np.allclose(s.R, true_R, atol=1e-6) for s in vis)
        # the default reference normal (0, 0, 1) suffices for targets seen roughly face-on
        best = select(sols, K, ms, m)
        hits += np.allclose(best.R, true_R, atol=1e-6)
    assert hits >= 27


def test_noisy_homography_still_gives_accurate_inputs():
    rng = np.random.default_rng(7)
    c, cd = _poses(rng)
    grid = np.array([[x, y, 0.0] for x in np.linspace(-0.05, 0.05, 6) for y in np.linspace(-0.05, 0.05, 6)])
    ms = project(K, transform_points(cd, grid))
    m = project(K, transform_points(c, grid)) + rng.normal(0, 0.1, (len(grid), 2))
    G, _ = cv2.findHomography(ms, m, 0)
    Zs = transform_points(cd, grid)[0, 2]
    a = inputs_from_homography(G, K, ms[0], m[0], ms, m, n_ref=cd[:3, 2], Z_star=Zs)
    b = inputs_from_poses(c, cd, grid[0])
    assert np.degrees(np.linalg.norm(thetau_from_rot(
        np.asarray(cv2.Rodrigues(a.thetau)[0]) @ cv2.Rodrigues(-b.thetau)[0]))) < 1.0  # deg, 0.1 px noise
    assert a.rho_Z == pytest.approx(b.rho_Z, rel=5e-3)
    assert np.linalg.norm(a.cd_t_c - b.cd_t_c) < 0.01  # ~ rotation error x 0.4 m


def test_pose_from_the_trackers_plane_homography():
    rng = np.random.default_rng(3)
    c, _ = _poses(rng)
    Hp = K @ np.column_stack([c[:3, 0], c[:3, 1], c[:3, 3]])
    np.testing.assert_allclose(pose_from_plane_homography(-2.5 * Hp, K), c, atol=1e-9)


def test_pose_from_a_noisy_plane_homography_is_as_accurate_as_ippe():
    """0.3 px corner noise on a 10 cm target: the closed form gave a median rotation error of
    1.1 deg (p95 2.6 deg), IPPE 0.3 deg (p95 1.3 deg); the translation 1.4 mm vs 0.6 mm."""
    rng = np.random.default_rng(0)
    half = 0.05
    grid = np.array([[x, y] for x in np.linspace(-half, half, 5) for y in np.linspace(-half, half, 5)])
    corners = grid[[0, 4, 24, 20]]
    rot_deg, trans_mm = [], []
    for _ in range(200):
        c = hom(rpy_to_rot(np.radians(rng.uniform(-35, 35, 3))), [*rng.uniform(-0.06, 0.06, 2), rng.uniform(0.4, 0.7)])
        m = project(K, transform_points(c, np.column_stack([grid, np.zeros(len(grid))]))) + rng.normal(0, 0.3, (25, 2))
        Hp, _ = cv2.findHomography(grid, m, 0)
        for T in (pose_from_plane_homography(Hp, K, corners), pose_from_plane_homography(Hp, K)):
            rot_deg.append(np.degrees(np.linalg.norm(thetau_from_rot(T[:3, :3].T @ c[:3, :3]))))
            trans_mm.append(1000 * np.linalg.norm(T[:3, 3] - c[:3, 3]))
    assert np.median(rot_deg) < 0.45 and np.percentile(rot_deg, 95) < 1.8
    assert np.median(trans_mm) < 0.9
