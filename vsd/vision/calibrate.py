"""Camera calibration from checkerboard images and hand-eye calibration (AX = XB), via OpenCV.

* :func:`calibrate_camera`: ``cv2.findChessboardCornersSB`` (robust) on every image, refined by
  ``cv2.cornerSubPix`` (SB's corners alone bias the focal length by about +0.1 %), then ``cv2.calibrateCamera`` -> K (3,3), distortion (5,) and the RMS reprojection error.
* :func:`calibrate_hand_eye`: the checkerboard pose ``c_T_o`` in every image (``cv2.solvePnP``)
  paired with the recorded robot pose ``b_T_e`` -> ``cv2.calibrateHandEye`` gives ``e_T_c``, the
  camera in the end-effector frame (eye-in-hand; AX = XB with A = e1_T_e2 from the robot and
  B = c1_T_c2 from the camera).  For a fixed camera watching a target held by the robot
  (eye-to-hand) the same solver on the inverted robot poses gives ``b_T_c``.
  The residual is the spread of the target pose in the base frame over the views
  (``b_T_o = b_T_e e_T_c c_T_o`` is constant when the calibration is right).
* :func:`camera_toml` / :func:`hand_eye_toml`: the results as TOML fragments in the daemon
  config's format (``[camera] fx fy cx cy dist width height``, ``[robot] e_T_c = 4x4``).
* :func:`load_robot_poses`: recorded robot poses from JSON or CSV (4x4 matrices, UR-style
  ``[x, y, z, rx, ry, rz]`` with a rotation vector in rad, or ``{xyz, rpy_deg}`` tables).

Units: metres, radians; poses are (4,4) homogeneous matrices named ``a_T_b``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from vsd.geometry.se3 import hom, inv, rot_from_thetau, rpy_to_rot, thetau_from_rot

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")

HAND_EYE_METHODS = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}


class CalibrationError(ValueError):
    """The input cannot be calibrated (too few usable views, inconsistent files, ...)."""


def board_points(pattern: tuple[int, int], square_m: float) -> np.ndarray:
    """(cols*rows, 3) inner-corner coordinates of a checkerboard in its own frame (z = 0), in
    OpenCV's detection order (row-major from the first corner), origin at the board centre."""
    cols, rows = pattern
    xs = (np.arange(cols) - (cols - 1) / 2.0) * square_m
    ys = (np.arange(rows) - (rows - 1) / 2.0) * square_m
    X, Y = np.meshgrid(xs, ys)
    return np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])


def find_checkerboard(image: np.ndarray, pattern: tuple[int, int]) -> np.ndarray | None:
    """(cols*rows, 2) sub-pixel inner corners, or None when the board is not (fully) visible."""
    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    ok = False
    if hasattr(cv2, "findChessboardCornersSB"):
        ok, corners = cv2.findChessboardCornersSB(grey, pattern, flags=cv2.CALIB_CB_ACCURACY)
    if not ok:
        ok, corners = cv2.findChessboardCorners(grey, pattern,
                                                flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok:
        return None
    return refine_corners(grey, corners.reshape(-1, 2), pattern)


def refine_corners(grey: np.ndarray, corners_px: np.ndarray, pattern: tuple[int, int]) -> np.ndarray:
    """(N,2) corners refined by ``cv2.cornerSubPix``.  findChessboardCornersSB's corners are pulled
    towards the board centre (about -110 ppm of scale on rendered boards, +0.1 % focal length);
    the gradient-orthogonality refinement removes that bias.  The half window is 5 px, less on
    boards whose squares are small in the image (it must not reach the neighbouring corners)."""
    c = np.asarray(corners_px, np.float32).reshape(-1, 2)
    grid = c.reshape(pattern[1], pattern[0], 2)
    spacing = min(np.linalg.norm(np.diff(grid, axis=1), axis=2).min(initial=np.inf),
                  np.linalg.norm(np.diff(grid, axis=0), axis=2).min(initial=np.inf))
    half = int(np.clip(np.floor(0.4 * spacing), 2, 5))
    c = cv2.cornerSubPix(grey, c.reshape(-1, 1, 2), (half, half), (-1, -1),
                         (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-4))
    return c.reshape(-1, 2).astype(np.float64)


def _canonical_order(grey: np.ndarray, corners: np.ndarray, pattern: tuple[int, int]) -> np.ndarray:
    """The detection order with a fixed board frame in every view.  A detector may start from
    either end of the board (the same corners, reversed: a 180 deg turn of the board frame).  When
    one of COLS, ROWS is even and the other odd (e.g. 9x6), the two outer corner squares differ in
    colour: keep the order whose first corner's outer square is the light one (OpenCV's
    findChessboardCornersSB's own choice).  A board with both even or both odd looks the same
    turned by 180 deg; then the order whose first corner is nearer the image's top-left is kept,
    which is consistent only while the camera roll stays within about +-90 deg (hand-eye
    calibration checks the views' consistency and says so)."""
    cols, rows = pattern
    if (cols + rows) % 2 == 1:
        grid = np.array([[i, j] for j in range(rows) for i in range(cols)], np.float64)
        H, _ = cv2.findHomography(grid, corners.astype(np.float64))
        if H is not None:
            # the middle of the outer squares beyond the first and the last corner
            d = np.linspace(-0.2, 0.2, 5)
            first = np.array([[-0.5 + x, -0.5 + y] for x in d for y in d])
            last = first + [cols, rows]
            pts = cv2.perspectiveTransform(np.concatenate([first, last])[None], H)[0]
            h, w = grey.shape[:2]
            ix = np.clip(np.round(pts[:, 0]).astype(int), 0, w - 1)
            iy = np.clip(np.round(pts[:, 1]).astype(int), 0, h - 1)
            v = grey[iy, ix].astype(np.float64)
            return corners[::-1].copy() if v[:len(first)].mean() < v[len(first):].mean() else corners
    if np.hypot(*corners[0]) > np.hypot(*corners[-1]):
        return corners[::-1].copy()
    return corners


def list_images(folder: str | Path) -> list[Path]:
    """Image files of ``folder`` sorted by name (the order robot poses are recorded in)."""
    p = Path(folder)
    if not p.is_dir():
        raise CalibrationError(f"{p}: not a directory")
    files = sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise CalibrationError(f"{p}: no images ({', '.join(IMAGE_SUFFIXES)})")
    return files


def read_grey(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise CalibrationError(f"{path}: cannot be read as an image")
    return img


@dataclass
class CameraCalibration:
    """``K`` (3,3), ``dist`` (5,) [k1 k2 p1 p2 k3] or (8,) [... k4 k5 k6] (rational model), ``rms_px`` overall reprojection RMS,
    ``per_view_rms_px``, ``image_size`` (w, h), ``used``/``rejected`` image names,
    ``c_T_o`` board pose per used view."""

    K: np.ndarray
    dist: np.ndarray
    rms_px: float
    per_view_rms_px: list[float]
    image_size: tuple[int, int]
    used: list[str]
    rejected: list[str] = field(default_factory=list)
    c_T_o: list[np.ndarray] = field(default_factory=list)


def calibrate_camera(images: list[np.ndarray], pattern: tuple[int, int], square_m: float,
                     names: list[str] | None = None, fix_k3: bool = True,
                     zero_tangential: bool = False, min_views: int = 5,
                     rational: bool = False) -> CameraCalibration:
    """Intrinsics and distortion from views of a checkerboard (``pattern`` = inner corners
    (cols, rows), ``square_m`` side).  ``dist`` is (5,) [k1 k2 p1 p2 k3] (k3 fixed at 0 while
    ``fix_k3``), or with ``rational`` OpenCV's rational model (8,) [k1 k2 p1 p2 k3 k4 k5 k6], all
    free (cv2.CALIB_RATIONAL_MODEL frees the denominator's k4-k6; k3 is freed with them)."""
    names = names or [f"image{i}" for i in range(len(images))]
    obj = board_points(pattern, square_m).astype(np.float32)
    objs, imgs, used, rejected = [], [], [], []
    size = None
    for img, name in zip(images, names):
        h, w = img.shape[:2]
        if size is None:
            size = (w, h)
        elif size != (w, h):
            raise CalibrationError(f"{name}: size {w}x{h} differs from the first image's {size[0]}x{size[1]}")
        c = find_checkerboard(img, pattern)
        if c is None:
            rejected.append(name)
            continue
        objs.append(obj)
        imgs.append(_canonical_order(img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), c, pattern).astype(np.float32).reshape(-1, 1, 2))
        used.append(name)
    if len(used) < min_views:
        raise CalibrationError(f"the board ({pattern[0]}x{pattern[1]} inner corners) was found in {len(used)} "
                               f"image(s), need at least {min_views}")
    flags = cv2.CALIB_ZERO_TANGENT_DIST if zero_tangential else 0
    if rational:
        flags |= cv2.CALIB_RATIONAL_MODEL
    elif fix_k3:
        flags |= cv2.CALIB_FIX_K3
    rms, K, dist, rvecs, tvecs, _, _, per_view = cv2.calibrateCameraExtended(objs, imgs, size, None, None, flags=flags)
    poses = [hom(cv2.Rodrigues(r)[0], t.reshape(3)) for r, t in zip(rvecs, tvecs)]
    return CameraCalibration(K=K, dist=dist.reshape(-1)[:8 if rational else 5], rms_px=float(rms),
                             per_view_rms_px=[float(v) for v in per_view.ravel()], image_size=size,
                             used=used, rejected=rejected, c_T_o=poses)


def board_pose(image: np.ndarray, pattern: tuple[int, int], square_m: float, K: np.ndarray,
               dist: np.ndarray) -> tuple[np.ndarray, float] | None:
    """(c_T_o, rms_px) of the checkerboard in one image, or None when it is not found."""
    c = find_checkerboard(image, pattern)
    if c is None:
        return None
    c = _canonical_order(image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), c, pattern)
    obj = board_points(pattern, square_m)
    ok, rvec, tvec = cv2.solvePnP(obj, c, K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        return None
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - c) ** 2, axis=1))))
    return hom(cv2.Rodrigues(rvec)[0], tvec.reshape(3)), rms


@dataclass
class HandEyeCalibration:
    """``X`` (4,4): e_T_c (eye-in-hand) or b_T_c (eye-to-hand).  Residuals: the spread of the
    target pose in the fixed frame over the views (``translation_rms_m``, ``rotation_rms_deg``).
    ``used``/``rejected``: image names."""

    X: np.ndarray
    setup: str
    method: str
    translation_rms_m: float
    rotation_rms_deg: float
    used: list[str]
    rejected: list[str]


def calibrate_hand_eye(b_T_e: list[np.ndarray], c_T_o: list[np.ndarray], method: str = "tsai",
                       setup: str = "eye-in-hand", names: list[str] | None = None,
                       rejected: list[str] | None = None, max_mismatch_deg: float = 2.0,
                       max_spread_m: float = 0.01, max_spread_deg: float = 1.0) -> HandEyeCalibration:
    """Solve AX = XB with ``cv2.calibrateHandEye`` from paired robot and target poses.

    Refused (CalibrationError) rather than returned: views whose rotation between views disagrees
    with the robot's by more than ``max_mismatch_deg``, a non-rigid solver result, and a result
    under which the target's fixed pose spreads by more than ``max_spread_m`` / ``max_spread_deg``
    RMS over the views."""
    if method not in HAND_EYE_METHODS:
        raise CalibrationError(f"unknown hand-eye method {method!r} (known: {', '.join(HAND_EYE_METHODS)})")
    if setup not in ("eye-in-hand", "eye-to-hand"):
        raise CalibrationError(f"unknown setup {setup!r} (eye-in-hand or eye-to-hand)")
    if len(b_T_e) != len(c_T_o):
        raise CalibrationError(f"{len(b_T_e)} robot poses for {len(c_T_o)} target poses")
    if len(b_T_e) < 3:
        raise CalibrationError(f"hand-eye calibration needs at least 3 views with distinct rotations, got {len(b_T_e)}")
    gripper = [T if setup == "eye-in-hand" else inv(T) for T in b_T_e]
    R_g = [T[:3, :3] for T in gripper]
    t_g = [T[:3, 3].reshape(3, 1) for T in gripper]
    R_t = [T[:3, :3] for T in c_T_o]
    t_t = [T[:3, 3].reshape(3, 1) for T in c_T_o]
    names = list(names or [f"view{i}" for i in range(len(b_T_e))])
    bad = _inconsistent_views(gripper, c_T_o, max_mismatch_deg)
    if bad:
        raise CalibrationError(
            f"{len(bad)} of {len(names)} views disagree with the others: the camera's rotation between views does "
            f"not match the robot's by more than {max_mismatch_deg:g} deg ({', '.join(names[i] for i in bad)}): "
            "poses out of order, a board detected turned by 180 deg (use a board with one even and one odd "
            "count of inner corners), or a target that moved")
    R, t = cv2.calibrateHandEye(R_g, t_g, R_t, t_t, method=HAND_EYE_METHODS[method])
    if not (np.all(np.isfinite(R)) and np.allclose(R.T @ R, np.eye(3), atol=1e-6) and np.linalg.det(R) > 0):
        raise CalibrationError(f"the {method} solver returned a non-rigid rotation (|R^T R - I| = "
                               f"{np.abs(R.T @ R - np.eye(3)).max():.2g}): the views are inconsistent")
    X = hom(R, t.reshape(3))
    # residual: the target's pose in the fixed frame must be the same in every view
    fixed = [g @ X @ c for g, c in zip(gripper, c_T_o)]
    ts = np.array([T[:3, 3] for T in fixed])
    t_rms = float(np.sqrt(np.mean(np.sum((ts - ts.mean(axis=0)) ** 2, axis=1))))
    R_mean = _mean_rotation([T[:3, :3] for T in fixed])
    angles = [np.linalg.norm(thetau_from_rot(R_mean.T @ T[:3, :3])) for T in fixed]
    r_rms = float(np.degrees(np.sqrt(np.mean(np.square(angles)))))
    if not (t_rms <= max_spread_m and r_rms <= max_spread_deg):
        raise CalibrationError(f"the target's pose in the fixed frame spreads by {t_rms * 1000:.1f} mm / {r_rms:.2f} deg "
                               f"RMS over the views (limits {max_spread_m * 1000:g} mm / {max_spread_deg:g} deg): "
                               "the result would not be a calibration")
    return HandEyeCalibration(X=X, setup=setup, method=method, translation_rms_m=t_rms, rotation_rms_deg=r_rms,
                              used=names, rejected=list(rejected or []))


def _inconsistent_views(gripper: list[np.ndarray], c_T_o: list[np.ndarray], tol_deg: float) -> list[int]:
    """Indices of views whose relative rotation to most other views differs in angle between the
    robot (A = g_j^-1 g_i) and the camera (B = c_j c_i^-1): AX = XB makes the two angles equal
    whatever X is, so this catches bad views before the solver averages them in."""
    n = len(gripper)
    mismatch = np.zeros((n, n), bool)
    for i in range(n):
        for j in range(i + 1, n):
            a = np.linalg.norm(thetau_from_rot((inv(gripper[j]) @ gripper[i])[:3, :3]))
            b = np.linalg.norm(thetau_from_rot((c_T_o[j] @ inv(c_T_o[i]))[:3, :3]))
            mismatch[i, j] = mismatch[j, i] = abs(np.degrees(a - b)) > tol_deg
    return [i for i in range(n) if mismatch[i].sum() * 2 > n - 1]


def _mean_rotation(Rs: list[np.ndarray]) -> np.ndarray:
    U, _, Vt = np.linalg.svd(np.sum(Rs, axis=0))
    return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt


# -- robot pose files ---------------------------------------------------------------------------

def pose_from_record(rec, where: str) -> np.ndarray:
    """One recorded pose: 4x4 (nested list or 16 numbers, row-major), 6 numbers
    ``[x, y, z, rx, ry, rz]`` (UR TCP pose: metres and a rotation vector in rad), or a table
    ``{xyz = [...], rpy_deg = [...]}`` / ``{xyz, rotvec}``."""
    if isinstance(rec, dict):
        xyz = np.asarray(rec.get("xyz", [0, 0, 0]), float)
        if "rotvec" in rec:
            R = rot_from_thetau(np.asarray(rec["rotvec"], float))
        else:
            R = rpy_to_rot(np.radians(np.asarray(rec.get("rpy_deg", [0, 0, 0]), float)))
        T = hom(R, xyz)
    else:
        a = np.asarray(rec, float).reshape(-1)
        if a.size == 16:
            T = a.reshape(4, 4)
        elif a.size == 6:
            T = hom(rot_from_thetau(a[3:]), a[:3])
        else:
            raise CalibrationError(f"{where}: a pose needs 16 (4x4) or 6 (x y z rx ry rz) numbers, got {a.size}")
    R = T[:3, :3]
    if (not np.all(np.isfinite(T)) or not np.allclose(R.T @ R, np.eye(3), atol=1e-4)
            or abs(np.linalg.det(R) - 1) > 1e-4 or not np.allclose(T[3], [0, 0, 0, 1])):
        raise CalibrationError(f"{where}: not a rigid transform")
    return T


def load_robot_poses(path: str | Path) -> list[np.ndarray]:
    """Robot poses b_T_e from a .json file (a list of poses, or {"poses": [...]}) or a text/CSV
    file (one pose per line, 6 or 16 numbers separated by commas or spaces; # comments)."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise CalibrationError(f"{p}: {exc.strerror or exc}") from None
    if p.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise CalibrationError(f"{p}: not valid JSON: {exc}") from None
        if isinstance(data, dict):
            data = data.get("poses")
        if not isinstance(data, list):
            raise CalibrationError(f"{p}: expected a list of poses (or {{\"poses\": [...]}})")
        return [pose_from_record(r, f"{p}[{i}]") for i, r in enumerate(data)]
    poses = []
    for n, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        try:
            nums = [float(v) for v in line.replace(",", " ").split()]
        except ValueError:
            if not poses:
                continue  # a header line
            raise CalibrationError(f"{p}:{n}: not numbers") from None
        poses.append(pose_from_record(nums, f"{p}:{n}"))
    return poses


# -- TOML output --------------------------------------------------------------------------------

def _num(v: float) -> str:
    return repr(float(v)) if math.isfinite(v) else "nan"


def camera_toml(cal: CameraCalibration, source: str = "") -> str:
    """A ``[camera]`` fragment for the daemon config."""
    K, d = cal.K, cal.dist
    lines = [f"# vsd calibrate camera{(' from ' + source) if source else ''}: {len(cal.used)} views, "
             f"RMS reprojection {cal.rms_px:.3f} px",
             "[camera]",
             f"width = {cal.image_size[0]}",
             f"height = {cal.image_size[1]}",
             f"fx = {_num(K[0, 0])}",
             f"fy = {_num(K[1, 1])}",
             f"cx = {_num(K[0, 2])}",
             f"cy = {_num(K[1, 2])}",
             "dist = [" + ", ".join(_num(v) for v in d) + "]   # k1, k2, p1, p2, k3"
             + (", k4, k5, k6 (rational model)" if len(d) == 8 else "")]
    return "\n".join(lines) + "\n"


def hand_eye_toml(cal: HandEyeCalibration, source: str = "") -> str:
    """A ``[robot]`` fragment: ``e_T_c`` for eye-in-hand; ``camera_mount = "fixed"`` and
    ``b_T_c`` for eye-to-hand (the camera in the robot base frame)."""
    rows = ",\n    ".join("[" + ", ".join(_num(v) for v in row) + "]" for row in cal.X)
    head = (f"# vsd calibrate hand-eye{(' from ' + source) if source else ''} ({cal.method}, {cal.setup}): "
            f"{len(cal.used)} views, target pose spread {cal.translation_rms_m * 1000:.2f} mm / "
            f"{cal.rotation_rms_deg:.3f} deg RMS")
    if cal.setup == "eye-in-hand":
        return f"{head}\n[robot]\ne_T_c = [\n    {rows},\n]\n"
    return (f"{head}\n[robot]\ncamera_mount = \"fixed\"   # eye-to-hand: the camera pose in the robot base frame\n"
            f"b_T_c = [\n    {rows},\n]\n")


def parse_camera_toml(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(K, dist) from a TOML file with a ``[camera]`` table (a calibration output or a config)."""
    import tomllib

    from vsd.geometry.camera import intrinsics

    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise CalibrationError(f"{p}: {exc}") from None
    cam = data.get("camera")
    if not isinstance(cam, dict) or not all(k in cam for k in ("fx", "fy", "cx", "cy")):
        raise CalibrationError(f"{p}: needs a [camera] table with fx, fy, cx, cy")
    K = intrinsics(float(cam["fx"]), float(cam["fy"]), float(cam["cx"]), float(cam["cy"]))
    dist = np.asarray(cam.get("dist", [0.0] * 5), float).reshape(-1)
    return K, dist
