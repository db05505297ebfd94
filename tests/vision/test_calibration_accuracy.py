"""Calibration accuracy on boards rendered without detector-biasing artefacts (tests/vision/boards.py):
the focal length to 0.05 %, and hand-eye to 0.05 deg / 0.5 mm with the camera roll over +-180 deg."""

from __future__ import annotations

import numpy as np
import pytest

from vsd.geometry.se3 import hom, inv, rpy_to_rot, thetau_from_rot
from vsd.vision import calibrate as cal

from . import boards as B


def _views(n, seed, roll_deg=15.0):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        R = rpy_to_rot(np.radians([rng.uniform(-28, 28), rng.uniform(-28, 28), rng.uniform(-roll_deg, roll_deg)]))
        out.append(hom(R, [rng.uniform(-0.04, 0.04), rng.uniform(-0.03, 0.03), rng.uniform(0.42, 0.6)]))
    return out


@pytest.fixture(scope="module")
def board():
    return B.board_texture()


@pytest.fixture(scope="module")
def maps():
    return B.distortion_maps(B.K_TRUE, B.DIST_TRUE)


@pytest.mark.timeout(240)
@pytest.mark.parametrize("seed", [1, 2])
def test_focal_length_within_0_05_percent(board, maps, seed):
    """findChessboardCornersSB alone: +0.06..0.13 % focal error on these views (corners pulled to
    the board centre); with the cornerSubPix refinement within 0.05 %."""
    rng = np.random.default_rng(seed)
    images = [B.render_board(board, v, rng, maps=maps) for v in _views(20, seed)]
    c = cal.calibrate_camera(images, B.PATTERN, B.SQUARE_M)
    assert len(c.used) == 20
    assert abs(c.K[0, 0] / B.K_TRUE[0, 0] - 1) < 5e-4, c.K
    assert abs(c.K[1, 1] / B.K_TRUE[1, 1] - 1) < 5e-4, c.K
    assert abs(c.K[0, 2] - B.K_TRUE[0, 2]) < 1.0 and abs(c.K[1, 2] - B.K_TRUE[1, 2]) < 1.0


E_T_C = hom(rpy_to_rot(np.radians([3.0, -2.0, 91.0])), [0.032, -0.018, 0.061])  # camera on the flange
B_T_O = hom(rpy_to_rot(np.radians([180.0, 0.0, 10.0])), [0.55, 0.05, 0.0])     # board on the table


def _hand_eye_views(board, maps, n=16, seed=4):
    """(b_T_e, c_T_o measured, c_T_o true) with the camera roll spread over +-180 deg."""
    rolls = np.linspace(-180.0, 180.0, n, endpoint=False) + 7.0
    views = []
    rng = np.random.default_rng(seed)
    for roll, v in zip(rolls, _views(n, seed, roll_deg=0.0)):
        views.append(v @ hom(rpy_to_rot(np.radians([0.0, 0.0, roll])), [0.0, 0.0, 0.0]))
    b_T_e, measured = [], []
    for c_T_o in views:
        img = B.render_board(board, c_T_o, rng, maps=maps)
        bp = cal.board_pose(img, B.PATTERN, B.SQUARE_M, B.K_TRUE, B.DIST_TRUE)
        assert bp is not None
        measured.append(bp[0])
        b_T_e.append(B_T_O @ inv(c_T_o) @ inv(E_T_C))
    return b_T_e, measured, views


@pytest.mark.timeout(240)
def test_hand_eye_with_the_camera_roll_over_180_deg(board, maps):
    """The corner order must not flip views beyond +-90 deg of roll (it did: 24 deg / 200 mm off)."""
    b_T_e, c_T_o, truth = _hand_eye_views(board, maps)
    # the detector's board frame may differ from the texture's by a fixed turn, the same in all views
    offset = inv(truth[0]) @ c_T_o[0]
    for measured, true in zip(c_T_o, truth):
        assert np.degrees(np.linalg.norm(thetau_from_rot((inv(true @ offset) @ measured)[:3, :3]))) < 1.0
    for method in ("tsai", "park"):
        he = cal.calibrate_hand_eye(b_T_e, c_T_o, method)
        assert np.linalg.norm(he.X[:3, 3] - E_T_C[:3, 3]) < 5e-4, method
        assert np.degrees(np.linalg.norm(thetau_from_rot(he.X[:3, :3].T @ E_T_C[:3, :3]))) < 0.05, method


def test_hand_eye_refuses_views_turned_by_180_deg():
    """Board poses flipped by 180 deg about the board normal (a detection started from the other
    end) are named and refused, not averaged into a wrong (and for Park non-rigid) result."""
    rng = np.random.default_rng(5)
    flip = hom(rpy_to_rot(np.radians([0.0, 0.0, 180.0])), [0.0, 0.0, 0.0])
    b_T_e, c_T_o = [], []
    for i in range(10):
        c = hom(rpy_to_rot(np.radians([*rng.uniform(-25, 25, 2), rng.uniform(-180, 180)])),
                [*rng.uniform(-0.04, 0.04, 2), rng.uniform(0.4, 0.6)])
        b_T_e.append(B_T_O @ inv(c) @ inv(E_T_C))
        c_T_o.append(c @ flip if i in (3, 7) else c)
    names = [f"view_{i:02d}.png" for i in range(10)]
    for method in ("tsai", "park"):
        with pytest.raises(cal.CalibrationError, match=r"2 of 10 views.*view_03\.png, view_07\.png"):
            cal.calibrate_hand_eye(b_T_e, c_T_o, method, names=names)


def test_hand_eye_refuses_a_result_that_is_no_calibration():
    """Robot poses unrelated to the images: every view disagrees, or the spread is too large."""
    rng = np.random.default_rng(6)
    b_T_e = [hom(rpy_to_rot(np.radians(rng.uniform(-40, 40, 3))), rng.uniform(0.2, 0.6, 3)) for _ in range(8)]
    c_T_o = [hom(rpy_to_rot(np.radians(rng.uniform(-40, 40, 3))), rng.uniform(0.2, 0.6, 3)) for _ in range(8)]
    with pytest.raises(cal.CalibrationError):
        cal.calibrate_hand_eye(b_T_e, c_T_o, "park")
