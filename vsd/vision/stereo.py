"""Depth from a calibrated stereo pair (issue 14's depth sources): rectification, dense matching
and triangulation by OpenCV, sparse triangulation of matched features.

Frames: the left camera l and the right camera r; ``r_T_l = (R, t)`` maps left-camera
coordinates to right-camera ones (``X_r = R X_l + t``, OpenCV's stereoCalibrate convention; for a
side-by-side pair t ~ (-baseline, 0, 0)).  Depths are Z in the left camera's frame (m).  Dense
depth is returned in the *rectified* left camera (``R1`` of cv2.stereoRectify rotates it from the
left camera); the rectification rotation is small for a well-built rig and is exposed so callers
can map back.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np


@dataclass
class StereoRig:
    """A calibrated pair: intrinsics ``K_l``, ``K_r`` (3,3) [px], distortion (OpenCV order, may be
    zeros), ``R`` (3,3) and ``t`` (3,) [m] of ``r_T_l``, and the image size (width, height)."""

    K_l: np.ndarray
    K_r: np.ndarray
    R: np.ndarray
    t: np.ndarray
    size: tuple[int, int]
    dist_l: np.ndarray = field(default_factory=lambda: np.zeros(5))
    dist_r: np.ndarray = field(default_factory=lambda: np.zeros(5))

    def __post_init__(self) -> None:
        w, h = self.size
        self.K_l, self.K_r = np.asarray(self.K_l, np.float64), np.asarray(self.K_r, np.float64)
        self.R = np.asarray(self.R, np.float64)
        self.t = np.asarray(self.t, np.float64).reshape(3)
        self.dist_l = np.asarray(self.dist_l, np.float64).reshape(1, -1)
        self.dist_r = np.asarray(self.dist_r, np.float64).reshape(1, -1)
        self.R1, self.R2, self.P1, self.P2, self.Q, _, _ = cv2.stereoRectify(
            self.K_l, self.dist_l, self.K_r, self.dist_r, (w, h), self.R, self.t.reshape(3, 1),
            flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
        self._maps = (cv2.initUndistortRectifyMap(self.K_l, self.dist_l, self.R1, self.P1, (w, h), cv2.CV_32FC1),
                      cv2.initUndistortRectifyMap(self.K_r, self.dist_r, self.R2, self.P2, (w, h), cv2.CV_32FC1))

    @property
    def baseline_m(self) -> float:
        return float(np.linalg.norm(self.t))

    @property
    def focal_px(self) -> float:
        """The rectified focal length [px]."""
        return float(self.P1[0, 0])

    def rectify(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        (m1x, m1y), (m2x, m2y) = self._maps
        return (cv2.remap(left, m1x, m1y, cv2.INTER_LINEAR), cv2.remap(right, m2x, m2y, cv2.INTER_LINEAR))

    def depth_map(self, left: np.ndarray, right: np.ndarray, max_disparity_px: int = 256,
                  block_px: int = 5) -> np.ndarray:
        """(H, W) float32 Z [m] in the rectified left camera, NaN where no match: rectify, then
        semi-global block matching (cv2.StereoSGBM, sub-pixel to 1/16 px), then ``Z = f b / d``
        through cv2.reprojectImageTo3D.  ``left``/``right`` uint8 grey."""
        rl, rr = self.rectify(left, right)
        n_disp = int(np.ceil(max_disparity_px / 16.0) * 16)
        sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=n_disp, blockSize=block_px,
                                     P1=8 * block_px * block_px, P2=32 * block_px * block_px,
                                     uniquenessRatio=10, speckleWindowSize=100, speckleRange=2,
                                     mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
        disparity = sgbm.compute(rl, rr).astype(np.float32) / 16.0
        xyz = cv2.reprojectImageTo3D(disparity, self.Q)
        Z = xyz[:, :, 2].astype(np.float32)
        Z[(disparity <= 0.0) | ~np.isfinite(Z)] = np.nan
        return Z

    def triangulate(self, uv_l: np.ndarray, uv_r: np.ndarray) -> np.ndarray:
        """(N, 3) points [m] in the left camera from matched pixels (N, 2) of the raw (unrectified)
        images: undistorted, then cv2.triangulatePoints with the two cameras' projection
        matrices (left at the origin, right at r_T_l)."""
        xl = cv2.undistortPoints(np.asarray(uv_l, np.float64).reshape(-1, 1, 2), self.K_l, self.dist_l).reshape(-1, 2)
        xr = cv2.undistortPoints(np.asarray(uv_r, np.float64).reshape(-1, 1, 2), self.K_r, self.dist_r).reshape(-1, 2)
        P_l = np.hstack([np.eye(3), np.zeros((3, 1))])
        P_r = np.hstack([self.R, self.t.reshape(3, 1)])
        X = cv2.triangulatePoints(P_l, P_r, xl.T, xr.T)
        return (X[:3] / X[3]).T


def depth_sigma_m(Z_m: np.ndarray, focal_px: float, baseline_m: float, disparity_sigma_px: float) -> np.ndarray:
    """First-order depth standard deviation of a stereo pair: ``Z^2 sigma_d / (f b)``."""
    return np.asarray(Z_m, float) ** 2 * disparity_sigma_px / (focal_px * baseline_m)
