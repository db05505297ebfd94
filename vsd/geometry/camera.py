"""Pinhole camera model: intrinsics, projection, normalized coordinates.

Camera frame: z along the optical axis, x right, y down.  Normalized coordinates
``x = X/Z, y = Y/Z``; pixels ``u = fx x + cx, v = fy y + cy`` (no distortion here: the
trackers undistort with OpenCV where a distortion model is configured).
"""

from __future__ import annotations

import numpy as np


def intrinsics(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """(3,3) camera matrix K."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def transform_points(a_T_b: np.ndarray, p_b: np.ndarray) -> np.ndarray:
    """(4,4), (N,3) points in b -> (N,3) in a."""
    return p_b @ a_T_b[:3, :3].T + a_T_b[:3, 3]


def project(K: np.ndarray, p_c: np.ndarray) -> np.ndarray:
    """(N,3) points in the camera frame (m) -> (N,2) pixels.  Z must be > 0."""
    xy = p_c[:, :2] / p_c[:, 2:3]
    return xy @ K[:2, :2].T + K[:2, 2]


def pixels_to_normalized(K: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(N,2) pixels -> (N,2) normalized coordinates (x = X/Z, y = Y/Z)."""
    return np.column_stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1]])


def normalized_to_pixels(K: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(N,2) normalized -> (N,2) pixels."""
    return np.column_stack([xy[:, 0] * K[0, 0] + K[0, 2], xy[:, 1] * K[1, 1] + K[1, 2]])


def in_image(uv: np.ndarray, width: int, height: int, margin_px: float = 0.0) -> np.ndarray:
    """(N,2) pixels -> (N,) bool, inside the image by at least ``margin_px``."""
    return ((uv[:, 0] >= margin_px) & (uv[:, 0] <= width - 1 - margin_px)
            & (uv[:, 1] >= margin_px) & (uv[:, 1] <= height - 1 - margin_px))
