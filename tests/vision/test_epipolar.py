"""The course's normalised eight-point algorithm against ground truth and OpenCV (issue 14):
noise-free correspondences of a non-planar scene give E, the motion and the depths to
machine precision, and the same E as cv2.findEssentialMat to 1e-9."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vsd.geometry.se3 import rot_from_thetau
from vsd.vision.epipolar import (essential_8point, essential_from_motion, motion_from_essential,
                                 motions_from_essential, triangulate)


def scene(seed: int, n: int = 20):
    """N points 0.8-2 m in front of camera 1, a random motion c2_T_c1 = (R, t)."""
    rng = np.random.default_rng(seed)
    X1 = np.column_stack([rng.uniform(-0.5, 0.5, (n, 2)), rng.uniform(0.8, 2.0, n)])
    R = rot_from_thetau(rng.normal(0.0, 0.2, 3))
    t = rng.normal(0.0, 0.3, 3)
    X2 = X1 @ R.T + t
    return X1[:, :2] / X1[:, 2:], X2[:, :2] / X2[:, 2:], R, t, X1, X2


def same_up_to_sign(A, B) -> float:
    A = A / np.linalg.norm(A)
    B = B / np.linalg.norm(B)
    return float(min(np.abs(A - B).max(), np.abs(A + B).max()))


@pytest.mark.parametrize("seed", range(10))
def test_eight_point_gives_the_essential_matrix_the_motion_and_the_depths(seed):
    x1, x2, R, t, X1, X2 = scene(seed)
    E = essential_8point(x1, x2)
    assert same_up_to_sign(E, essential_from_motion(R, t)) < 1e-12
    h1 = np.column_stack([x1, np.ones(len(x1))])
    h2 = np.column_stack([x2, np.ones(len(x2))])
    assert np.abs(np.einsum("ij,jk,ik->i", h2, E, h1)).max() < 1e-12  # x2^T E x1 = 0
    assert np.allclose(np.linalg.svd(E, compute_uv=False), [1.0, 1.0, 0.0], atol=1e-12)
    m = motion_from_essential(E, x1, x2)
    assert m.in_front == len(x1)
    assert np.abs(m.R - R).max() < 1e-12
    scale = np.linalg.norm(t)
    assert np.abs(m.t - t / scale).max() < 1e-12
    assert np.abs(m.Z1 * scale - X1[:, 2]).max() < 1e-10
    assert np.abs(m.Z2 * scale - X2[:, 2]).max() < 1e-10


@pytest.mark.parametrize("seed", range(10))
def test_eight_point_agrees_with_opencv(seed):
    """cv2.findEssentialMat with LMedS (its least-median estimate over the five-point solver's
    hypotheses, refined on all points) is the same E to 1e-9, and cv2.recoverPose the same
    motion.  (Its RANSAC returns one minimal sample's five-point solution unrefined: measured
    up to 3e-7 from the truth on this data, so it is not the reference here.)"""
    x1, x2, R, t, _, _ = scene(seed)
    E = essential_8point(x1, x2)
    E_cv, _ = cv2.findEssentialMat(x1, x2, np.eye(3), method=cv2.LMEDS)
    candidates = [E_cv[3 * i:3 * i + 3] for i in range(E_cv.shape[0] // 3)]
    assert min(same_up_to_sign(E, c) for c in candidates) < 1e-9
    _, R_cv, t_cv, _ = cv2.recoverPose(E, x1, x2, np.eye(3))
    m = motion_from_essential(E, x1, x2)
    assert np.abs(m.R - R_cv).max() < 1e-9 and np.abs(m.t - t_cv.ravel()).max() < 1e-9


def test_the_four_motions_are_the_twisted_pairs_and_cheirality_picks_one():
    x1, x2, R, t, _, _ = scene(3)
    motions = motions_from_essential(essential_8point(x1, x2))
    assert len(motions) == 4
    counts = []
    for Rk, tk in motions:
        assert np.allclose(Rk @ Rk.T, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(Rk), 1.0)
        Z1, Z2 = triangulate(x1, x2, Rk, tk)
        counts.append(int(np.count_nonzero((Z1 > 0) & (Z2 > 0))))
    assert counts.count(len(x1)) == 1 and max(c for c in counts if c != len(x1)) < len(x1), counts


def test_noise_degrades_gracefully_and_bad_input_is_refused():
    x1, x2, R, t, _, _ = scene(5, n=60)
    rng = np.random.default_rng(1)
    noisy1 = x1 + rng.normal(0.0, 0.5 / 800.0, x1.shape)  # 0.5 px at f = 800 px
    noisy2 = x2 + rng.normal(0.0, 0.5 / 800.0, x2.shape)
    m = motion_from_essential(essential_8point(noisy1, noisy2), noisy1, noisy2)
    angle = np.degrees(np.arccos(np.clip((np.trace(m.R.T @ R) - 1.0) / 2.0, -1.0, 1.0)))
    assert angle < 0.5 and np.degrees(np.arccos(np.clip(m.t @ t / np.linalg.norm(t), -1, 1))) < 5.0
    with pytest.raises(ValueError, match=">= 8"):
        essential_8point(x1[:7], x2[:7])
    with pytest.raises(ValueError, match="rank"):
        essential_8point(np.repeat(x1[:1], 9, axis=0), np.repeat(x2[:1], 9, axis=0))
