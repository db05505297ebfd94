"""Pose and depth from image points of a known target, through OpenCV.

``pose_from_points`` solves PnP (IPPE for planar targets, the default here, else iterative)
and returns ``c_T_o`` plus the per-point depth Z the IBVS interaction matrix needs.
"""

from __future__ import annotations

import cv2
import numpy as np

from vsd.geometry.se3 import hom


def is_planar(points_o: np.ndarray, tol_m: float = 1e-9) -> bool:
    return bool(np.all(np.abs(points_o[:, 2]) <= tol_m))


def pose_from_points(points_o: np.ndarray, points_px: np.ndarray, K: np.ndarray,
                     dist: np.ndarray | None = None) -> tuple[np.ndarray, float] | None:
    """``(c_T_o (4,4), rms_reprojection_px)`` from (N,3) object points and (N,2) pixels, or None.

    Planar targets (all z_o = 0) use cv2.SOLVEPNP_IPPE; others SOLVEPNP_ITERATIVE (N >= 4).
    """
    obj = np.ascontiguousarray(points_o, dtype=np.float64)
    img = np.ascontiguousarray(points_px, dtype=np.float64)
    d = np.zeros(5) if dist is None else dist
    flags = cv2.SOLVEPNP_IPPE if is_planar(obj) else cv2.SOLVEPNP_ITERATIVE
    try:
        ok, rvec, tvec = cv2.solvePnP(obj, img, K, d, flags=flags)
    except cv2.error:
        return None
    if not ok:
        return None
    R, _ = cv2.Rodrigues(rvec)
    c_T_o = hom(R, tvec.reshape(3))
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, d)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))))
    return c_T_o, rms


def point_depths(c_T_o: np.ndarray, points_o: np.ndarray) -> np.ndarray:
    """(N,) depth Z (m) of each target point in the camera frame."""
    return points_o @ c_T_o[2, :3] + c_T_o[2, 3]
