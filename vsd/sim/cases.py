"""Simulation cases: the course's two experiments built in, and user case files (TOML).

A case is a camera (size and intrinsics), a target (N points in the world frame w), the
initial camera pose ``w_T_c0``, the desired camera pose ``w_T_cd`` (given, or recovered
from desired image points with OpenCV's PnP) and the servo settings (gain, dt, budget).

Built-in cases (course, "Simulation" slides): the desired pose is T0c_x, the camera 1.5 m
in front of the world origin looking along world +y with its y axis pointing down world -z;
``general`` starts from the course's T0c_0 (2.75 m away, about 90 deg off, rotated), and
``symmetric`` from T0c_x rotated by 180 deg about its optical axis.  The course gives no
target: we use four coplanar points, the corners of a 0.5 m square centred on the world
origin in the plane y = 0, facing the desired camera, listed clockwise as the desired
camera sees them (top-left first).  Camera: 640 x 480 px, fx = fy = 800 px, centre
(320, 240).  Servo: gain 1 /s, dt 0.05 s, 400 iterations.

Case file format (every key is required unless marked optional; units in brackets)::

    [camera]
    width = 640          # [px]
    height = 480         # [px]
    fx = 800.0           # [px]
    fy = 800.0
    cx = 320.0
    cy = 240.0

    [target]
    points = [[-0.25, 0.0, 0.25], [0.25, 0.0, 0.25], [0.25, 0.0, -0.25], [-0.25, 0.0, -0.25]]
                         # N x 3 [m], world frame, N >= 4 (polygon order for `partitioned`)

    [initial]
    w_T_c = [[...4 rows...]]   # camera pose in the world (the course's T0c), or
                               # { xyz = [x, y, z], rpy_deg = [r, p, y] }

    [desired]            # exactly one of:
    w_T_c = [[...]]      # the desired camera pose, or
    image_points = [[u, v], ...]   # N x 2 [px], in the order of target.points

    [servo]              # optional table, optional keys
    gain = 1.0           # lambda [1/s]
    dt = 0.05            # [s] time a command is applied per iteration
    max_iterations = 400

    [mount]              # optional table: where the camera is (vsd/sim/eye_to_hand.py)
    camera = "hand"      # "hand" (default) or "fixed": the same relative start, the tool
                         # carries the target past a camera fixed in the base
    b_T_c = { xyz = [0.5, 0.0, 1.2], rpy_deg = [180.0, 0.0, 0.0] }  # fixed only (this default)
    e_T_o = { xyz = [0.0, 0.0, 0.05] }                              # fixed only (this default)

A bad file is rejected with one line naming the key (:class:`vsd.errors.ConfigError`).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vsd.config_reader import Section
from vsd.errors import ConfigError
from vsd.geometry.camera import intrinsics, project, transform_points
from vsd.geometry.se3 import hom, inv

#: The course's desired pose T0c_x and initial poses T0c_0.
T0C_X = np.array([[1.0, 0.0, 0.0, 0.0],
                  [0.0, 0.0, 1.0, -1.5],
                  [0.0, -1.0, 0.0, 0.0],
                  [0.0, 0.0, 0.0, 1.0]])
T0C_0_GENERAL = np.array([[-0.46742, 0.67153, -0.57495, 1.6598],
                          [0.49873, 0.73729, 0.4557, -1.09],
                          [0.72992, -0.073743, -0.67954, 1.9059],
                          [0.0, 0.0, 0.0, 1.0]])
T0C_0_SYMMETRIC = np.array([[-1.0, 0.0, 0.0, 0.0],
                            [0.0, 0.0, 1.0, -1.5],
                            [0.0, 1.0, 0.0, 0.0],
                            [0.0, 0.0, 0.0, 1.0]])
SQUARE_POINTS_W = np.array([[-0.25, 0.0, 0.25], [0.25, 0.0, 0.25],
                            [0.25, 0.0, -0.25], [-0.25, 0.0, -0.25]])


@dataclass(frozen=True)
class Case:
    """One closed-loop experiment.  ``K`` (3,3) intrinsics [px]; ``points_w`` (N,3) [m];
    ``w_T_c0``, ``w_T_cd`` (4,4) initial and desired camera poses in the world;
    ``desired_uv`` (N,2) the desired image points [px] (projected from w_T_cd, or as given
    in the file); ``gain`` [1/s], ``dt`` [s], ``max_iterations``."""

    name: str
    width: int
    height: int
    K: np.ndarray
    points_w: np.ndarray
    w_T_c0: np.ndarray
    w_T_cd: np.ndarray
    desired_uv: np.ndarray
    gain: float = 1.0
    dt: float = 0.05
    max_iterations: int = 400
    mount: str = "hand"  # "fixed": eye-to-hand with b_T_c and e_T_o (None: the defaults)
    b_T_c: np.ndarray | None = None
    e_T_o: np.ndarray | None = None


def _orthonormalize(T: np.ndarray) -> np.ndarray:
    """The nearest rigid transform (the course prints rotations to 5 digits)."""
    U, _s, Vt = np.linalg.svd(T[:3, :3])
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Vt
    return hom(R, T[:3, 3])


def _course_case(name: str, w_T_c0: np.ndarray) -> Case:
    K = intrinsics(800.0, 800.0, 320.0, 240.0)
    w_T_cd = T0C_X.copy()
    uv = project(K, transform_points(inv(w_T_cd), SQUARE_POINTS_W))
    return Case(name=name, width=640, height=480, K=K, points_w=SQUARE_POINTS_W.copy(),
                w_T_c0=_orthonormalize(w_T_c0), w_T_cd=w_T_cd, desired_uv=uv)


def builtin_case(name: str) -> Case:
    """``general`` or ``symmetric`` (see the module docstring); KeyError otherwise."""
    if name == "general":
        return _course_case("general", T0C_0_GENERAL)
    if name == "symmetric":
        return _course_case("symmetric", T0C_0_SYMMETRIC)
    raise KeyError(f"unknown case {name!r} (built in: general, symmetric)")


BUILTIN_CASES = ("general", "symmetric")


def pose_from_image_points(K: np.ndarray, points_w: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """w_T_c of the camera that sees ``points_w`` (N,3) at pixels ``uv`` (N,2), by OpenCV's
    PnP (iterative, refined); ValueError if it fails or leaves > 1 px of residual."""
    import cv2  # local: only case files with image points need OpenCV

    ok, rvec, tvec = cv2.solvePnP(points_w.astype(np.float64), uv.astype(np.float64), K,
                                  None, flags=cv2.SOLVEPNP_SQPNP if points_w.shape[0] >= 3
                                  else cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise ValueError("PnP failed")
    rvec, tvec = cv2.solvePnPRefineLM(points_w.astype(np.float64), uv.astype(np.float64), K,
                                      None, rvec, tvec)
    R, _ = cv2.Rodrigues(rvec)
    c_T_w = hom(R, tvec.reshape(3))
    p_c = transform_points(c_T_w, points_w)
    if np.any(p_c[:, 2] <= 0):
        raise ValueError("PnP puts target points behind the camera")
    residual = float(np.abs(project(K, p_c) - uv).max())
    if residual > 1.0:
        raise ValueError(f"no camera pose reproduces them (PnP residual {residual:.1f} px)")
    return inv(c_T_w)


def load_case_file(path: str | Path) -> Case:
    """Read and validate a case file (format in the module docstring).  Raises ConfigError
    (one line naming the key) for any problem, including a missing or unparsable file."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            root_table = tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(str(path), "case file not found") from None
    except OSError as exc:
        raise ConfigError(str(path), f"cannot read case file ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(path), f"is not valid TOML ({exc})") from None
    return parse_case(root_table, name=path.stem)


def parse_case(root_table: dict, name: str = "file") -> Case:
    """A case from an already parsed TOML table (see :func:`load_case_file`)."""
    root = Section(root_table, "")
    cam = root.sub("camera")
    width = cam.int("width", lo=16, hi=100000)
    height = cam.int("height", lo=16, hi=100000)
    fx = cam.float("fx", lo=0.0, lo_open=True)
    fy = cam.float("fy", lo=0.0, lo_open=True)
    cx = cam.float("cx")
    cy = cam.float("cy")
    cam.finish()
    K = intrinsics(fx, fy, cx, cy)

    tgt = root.sub("target")
    points_w = tgt.array("points", (None, 3))
    tgt.finish()
    n = points_w.shape[0]
    if n < 4:
        raise ConfigError("target.points", f"needs at least 4 points, got {n}")
    spread = points_w - points_w.mean(axis=0)
    if np.linalg.matrix_rank(spread, tol=1e-6) < 2:
        raise ConfigError("target.points", "are collinear; they must span a plane or a volume")

    ini = root.sub("initial")
    w_T_c0 = ini.pose("w_T_c")
    ini.finish()
    p0 = transform_points(inv(w_T_c0), points_w)
    if np.any(p0[:, 2] <= 0.0):
        raise ConfigError("initial.w_T_c", "puts target points behind the camera (Z <= 0)")

    des = root.sub("desired")
    has_pose, has_uv = des.has("w_T_c"), des.has("image_points")
    if has_pose == has_uv:
        raise ConfigError("desired", "needs exactly one of w_T_c or image_points")
    if has_pose:
        w_T_cd = des.pose("w_T_c")
        pd = transform_points(inv(w_T_cd), points_w)
        if np.any(pd[:, 2] <= 0.0):
            raise ConfigError("desired.w_T_c", "puts target points behind the camera (Z <= 0)")
        desired_uv = project(K, pd)
    else:
        desired_uv = des.array("image_points", (n, 2))
        try:
            w_T_cd = pose_from_image_points(K, points_w, desired_uv)
        except ValueError as exc:
            raise ConfigError("desired.image_points", str(exc)) from None
    des.finish()

    srv = root.sub("servo")
    gain = srv.float("gain", 1.0, lo=0.0, lo_open=True, hi=1000.0)
    dt = srv.float("dt", 0.05, lo=0.0, lo_open=True, hi=10.0)
    max_iterations = srv.int("max_iterations", 400, lo=1, hi=1_000_000)
    srv.finish()
    mnt = root.sub("mount")
    mount = mnt.str("camera", "hand", choices=("hand", "fixed"))
    poses = {}
    for key in ("b_T_c", "e_T_o"):
        if mnt.has(key) and mount == "hand":
            raise ConfigError(mnt.key(key), 'is only for mount.camera = "fixed"')
        poses[key] = _orthonormalize(mnt.pose(key)) if mnt.has(key) else None
    mnt.finish()
    root.finish()
    # poses are validated to 1e-4; the loop wants them exactly rigid
    return Case(name=name, width=width, height=height, K=K, points_w=points_w,
                w_T_c0=_orthonormalize(w_T_c0), w_T_cd=_orthonormalize(w_T_cd), desired_uv=desired_uv, gain=gain, dt=dt,
                max_iterations=max_iterations, mount=mount, **poses)
