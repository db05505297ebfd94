"""Calibration round trip: checkerboard images rendered at known intrinsics, distortion and
hand-eye pose are calibrated back (through the `vsd calibrate` command) within tolerances."""

from __future__ import annotations

import json
import tomllib

import cv2
import numpy as np
import pytest

from vsd.cli import calibrate as cli
from vsd.geometry.camera import intrinsics
from vsd.geometry.se3 import hom, inv, rpy_to_rot, thetau_from_rot
from vsd.sim_drivers import render
from vsd.sim_drivers.textures import checkerboard
from vsd.vision import calibrate as cal

from .vision import boards

W, H = 640, 480
K_TRUE = intrinsics(610.0, 605.0, 322.0, 236.5)
DIST_TRUE = np.array([-0.12, 0.05, 0.0, 0.0, 0.0])
PATTERN = (9, 6)
SQUARE = 0.025
E_T_C = hom(rpy_to_rot(np.radians([3.0, -2.0, 91.0])), [0.032, -0.018, 0.061])  # camera on the flange
B_T_O = hom(rpy_to_rot(np.radians([180.0, 0.0, 10.0])), [0.55, 0.05, 0.0])     # board on the table


def _views(n, seed):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        R = rpy_to_rot(np.radians([rng.uniform(-28, 28), rng.uniform(-28, 28), rng.uniform(-15, 15)]))
        out.append(hom(R, [rng.uniform(-0.04, 0.04), rng.uniform(-0.03, 0.03), rng.uniform(0.42, 0.6)]))
    return out


@pytest.fixture(scope="module")
def board():
    tex, _ = checkerboard(*PATTERN, square_m=SQUARE, px_per_square=48)
    return render.PlanarTexture(tex.image, tex.px_per_m[0])


def _render_set(folder, board, views, dist=DIST_TRUE, seed=0):
    """The views as PNG files, rendered supersampled and area-averaged (tests/vision/boards.py): a
    plain bilinear render aliases the edges, which cornerSubPix (rightly) does not expect."""
    folder.mkdir()
    maps = boards.distortion_maps(K_TRUE, dist)
    rng = np.random.default_rng(seed)
    for i, c_T_o in enumerate(views):
        img = boards.render_board(board, c_T_o, rng, K=K_TRUE, dist=dist, noise_sigma=1.5, blur_sigma_px=0.6, maps=maps)
        cv2.imwrite(str(folder / f"view_{i:02d}.png"), img)
    return folder


class Args:
    def __init__(self, **kw):
        self.__dict__.update(kw)


@pytest.mark.timeout(60)
def test_camera_calibration_round_trip(tmp_path, board, capsys):
    folder = _render_set(tmp_path / "cam", board, _views(14, 1))
    out = tmp_path / "camera.toml"
    rc = cli.run(Args(what="camera", images=str(folder), pattern="9x6", square_m=SQUARE, output=str(out),
                      k3=False, rational=False))
    assert rc == 0, capsys.readouterr().err
    cam = tomllib.loads(out.read_text())["camera"]
    assert (cam["width"], cam["height"]) == (W, H)
    assert cam["fx"] == pytest.approx(K_TRUE[0, 0], rel=5e-3)
    assert cam["fy"] == pytest.approx(K_TRUE[1, 1], rel=5e-3)
    assert cam["cx"] == pytest.approx(K_TRUE[0, 2], abs=2.0)
    assert cam["cy"] == pytest.approx(K_TRUE[1, 2], abs=2.0)
    assert cam["dist"][0] == pytest.approx(DIST_TRUE[0], abs=0.02)
    assert cam["dist"][1] == pytest.approx(DIST_TRUE[1], abs=0.05)
    err = capsys.readouterr().err
    assert "RMS" in err and "finding the 9x6 board in 14 images" in err  # progress before the slow part


@pytest.mark.timeout(60)
def test_hand_eye_round_trip(tmp_path, board, capsys):
    views = _views(10, 2)  # c_T_o of each image
    folder = _render_set(tmp_path / "he", board, views, seed=3)
    # the robot poses that put the camera there: b_T_e = b_T_o o_T_c c_T_e, written UR-style
    recs = []
    for c_T_o in views:
        b_T_e = B_T_O @ inv(c_T_o) @ inv(E_T_C)
        recs.append([*b_T_e[:3, 3], *thetau_from_rot(b_T_e[:3, :3])])
    poses = tmp_path / "poses.json"
    poses.write_text(json.dumps(recs))
    camera = tmp_path / "camera.toml"
    camera.write_text(f"[camera]\nfx = {K_TRUE[0, 0]}\nfy = {K_TRUE[1, 1]}\ncx = {K_TRUE[0, 2]}\n"
                      f"cy = {K_TRUE[1, 2]}\ndist = {DIST_TRUE.tolist()}\n")
    out = tmp_path / "hand_eye.toml"
    for method in ("tsai", "park"):
        rc = cli.run(Args(what="hand-eye", images=str(folder), pattern="9x6", square_m=SQUARE, output=str(out),
                          poses=str(poses), camera=str(camera), method=method, setup="eye-in-hand"))
        assert rc == 0, capsys.readouterr().err
        X = np.array(tomllib.loads(out.read_text())["robot"]["e_T_c"])
        assert np.linalg.norm(X[:3, 3] - E_T_C[:3, 3]) < 2e-3, method
        assert np.degrees(np.linalg.norm(thetau_from_rot(X[:3, :3].T @ E_T_C[:3, :3]))) < 0.3, method


def test_robot_pose_file_formats(tmp_path):
    T = hom(rpy_to_rot(np.radians([10, -20, 30])), [0.1, 0.2, 0.3])
    rv = thetau_from_rot(T[:3, :3])
    csv = tmp_path / "poses.csv"
    csv.write_text("x,y,z,rx,ry,rz\n" + ",".join(map(str, [*T[:3, 3], *rv])) + "\n"
                   + " ".join(map(str, T.reshape(-1))) + "  # a 4x4 row-major\n")
    a, b = cal.load_robot_poses(csv)
    np.testing.assert_allclose(a, T, atol=1e-12)
    np.testing.assert_allclose(b, T, atol=1e-12)
    js = tmp_path / "poses.json"
    js.write_text(json.dumps({"poses": [T.tolist(), {"xyz": [0.1, 0.2, 0.3], "rpy_deg": [10, -20, 30]}]}))
    for P in cal.load_robot_poses(js):
        np.testing.assert_allclose(P, T, atol=1e-12)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps([[1, 2, 3]]))
    with pytest.raises(cal.CalibrationError, match=r"bad.json\[0\]"):
        cal.load_robot_poses(bad)


def test_bad_input_is_one_line_and_exit_code_2(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    rc = cli.run(Args(what="camera", images=str(empty), pattern="9x6", square_m=SQUARE, output=None,
                      k3=False, rational=False))
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("vsd calibrate:") and "\n" not in err
    rc = cli.run(Args(what="camera", images=str(empty), pattern="nine", square_m=SQUARE, output=None,
                      k3=False, rational=False))
    assert rc == 2 and "--pattern" in capsys.readouterr().err


def test_an_unwritable_output_is_refused_before_the_images_are_read(tmp_path, capsys):
    rc = cli.run(Args(what="camera", images=str(tmp_path / "none"), pattern="9x6", square_m=SQUARE,
                      output="/nonexistent/dir/camera.toml", k3=False, rational=False))
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "\n" not in err and "--output" in err and "/nonexistent/dir" in err


def test_calibrate_parser_is_registered():
    import argparse

    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="command")
    cli.add_parser(sub)
    args = p.parse_args(["calibrate", "hand-eye", "--images", "d", "--poses", "p.json", "--square-m", "0.02"])
    assert args.func is cli.run and args.method == "tsai" and args.setup == "eye-in-hand"


@pytest.mark.parametrize("setup", ["eye-in-hand", "eye-to-hand"])
def test_hand_eye_solver_on_noisy_synthetic_poses(setup):
    """AX = XB directly on poses (no images): 12 views, 0.5 mm / 0.05 deg pose noise."""
    rng = np.random.default_rng(11)
    X = hom(rpy_to_rot(np.radians([4.0, -7.0, 88.0])), [0.04, -0.01, 0.07])
    fixed = hom(rpy_to_rot(np.radians([175.0, 3.0, 20.0])), [0.5, -0.1, 0.02])  # b_T_o or e_T_o
    b_T_e, c_T_o = [], []
    for _ in range(12):
        T = hom(rpy_to_rot(np.radians(rng.uniform(-30, 30, 3) + [180, 0, 0])), rng.uniform([0.3, -0.2, 0.3], [0.6, 0.2, 0.6]))
        b_T_e.append(T)
        if setup == "eye-in-hand":  # camera on the flange, target fixed in the base
            C = inv(X) @ inv(T) @ fixed
        else:  # camera fixed in the base (X = b_T_c), target on the flange
            C = inv(X) @ T @ fixed
        noise = hom(rpy_to_rot(np.radians(rng.normal(0, 0.05, 3))), rng.normal(0, 5e-4, 3))
        c_T_o.append(C @ noise)
    he = cal.calibrate_hand_eye(b_T_e, c_T_o, "park", setup)
    assert np.linalg.norm(he.X[:3, 3] - X[:3, 3]) < 2e-3
    assert np.degrees(np.linalg.norm(thetau_from_rot(he.X[:3, :3].T @ X[:3, :3]))) < 0.2
    assert he.translation_rms_m < 3e-3
    with pytest.raises(cal.CalibrationError, match="at least 3"):
        cal.calibrate_hand_eye(b_T_e[:2], c_T_o[:2])


@pytest.mark.timeout(120)
def test_k3_and_the_rational_model_free_the_coefficients_they_name(tmp_path, board, capsys):
    """--k3 frees k3 (5 coefficients); --rational is OpenCV's rational model (k4-k6 free, 8
    coefficients) and its fragment loads into a config.  Before, "--rational-k3" freed only k3."""
    from vsd.config import load_config

    folder = _render_set(tmp_path / "cam", board, _views(10, 4))
    dists = {}
    for k3, rational in ((False, False), (True, False), (False, True)):
        out = tmp_path / f"camera-{k3}-{rational}.toml"
        rc = cli.run(Args(what="camera", images=str(folder), pattern="9x6", square_m=SQUARE, output=str(out),
                          k3=k3, rational=rational))
        assert rc == 0, capsys.readouterr().err
        dists[k3, rational] = tomllib.loads(out.read_text())["camera"]["dist"]
        assert load_config(None, overrides=tomllib.loads(out.read_text())).camera.dist.shape == (len(dists[k3, rational]),)
    assert len(dists[False, False]) == 5 and dists[False, False][4] == 0.0
    assert len(dists[True, False]) == 5 and dists[True, False][4] != 0.0
    assert len(dists[False, True]) == 8 and all(v != 0.0 for v in dists[False, True][5:])
    import argparse

    p = argparse.ArgumentParser()
    cli.add_parser(p.add_subparsers(dest="command"))
    args = p.parse_args(["calibrate", "camera", "--images", "d", "--square-m", "0.02", "--rational"])
    assert args.rational and not args.k3
