"""Point and marker features through OpenCV: centroids, ArUco/AprilTag corners, KLT, RANSAC.

* :func:`centroid` -- the course's centre of mass of a region from image moments
  (``u = m10/m00, v = m01/m00``); dot detection on the default target lives in
  :mod:`vsd.vision.blobs` (re-exported here as :func:`detect_dots`).
* :class:`MarkerDetector` -- ArUco and AprilTag corners (``cv2.aruco.ArucoDetector``, sub-pixel
  corner refinement).
* :func:`klt_track` -- pyramidal Lucas-Kanade point tracking (``cv2.calcOpticalFlowPyrLK``) with a
  forward-backward consistency check.
* :func:`ransac_homography` -- ``cv2.findHomography`` with RANSAC (or USAC-MAGSAC) and its inlier
  mask, for matched features.
* :class:`PlanarDetector` -- finds a known planar texture in a frame from scratch (ORB features,
  ratio-test matching, RANSAC homography): the (re)initialisation of the homography trackers.

All pixel arrays are (N,2) float64 (col, row); images are (H, W) uint8 grey.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vsd.vision.blobs import detect_dots  # noqa: F401  (re-export: dots of the default target)
from vsd.vision.warp import apply_homography, is_plausible_quad


def centroid(weights: np.ndarray, offset=(0.0, 0.0)) -> np.ndarray | None:
    """Centre of mass (2,) of a non-negative weight image (a mask or an intensity ROI) from its
    moments, in the coordinates of the image it was cut from (``offset`` = ROI origin)."""
    m = cv2.moments(np.asarray(weights, dtype=np.float32))
    if m["m00"] <= 0:
        return None
    return np.array([m["m10"] / m["m00"] + offset[0], m["m01"] / m["m00"] + offset[1]])


def grey(image: np.ndarray) -> np.ndarray:
    """A grey uint8 view of a grey or BGR frame."""
    if image.ndim == 2:
        return image
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)


@dataclass
class HomographyFit:
    """``H`` (3,3) src -> dst, ``inliers`` (N,) bool, ``rms_px`` reprojection RMS over inliers."""

    H: np.ndarray
    inliers: np.ndarray
    rms_px: float

    @property
    def n_inliers(self) -> int:
        return int(self.inliers.sum())


def ransac_homography(src: np.ndarray, dst: np.ndarray, threshold_px: float = 3.0,
                      method: str = "ransac", confidence: float = 0.999,
                      max_iters: int = 2000) -> HomographyFit | None:
    """Robust homography from matched points (N >= 4).  ``method``: "ransac", "magsac" (USAC)
    or "lmeds".  None when OpenCV finds no model."""
    src = np.asarray(src, np.float64).reshape(-1, 2)
    dst = np.asarray(dst, np.float64).reshape(-1, 2)
    if len(src) < 4 or len(src) != len(dst):
        return None
    flag = {"ransac": cv2.RANSAC, "magsac": getattr(cv2, "USAC_MAGSAC", cv2.RANSAC),
            "lmeds": cv2.LMEDS}[method]
    H, mask = cv2.findHomography(src, dst, flag, threshold_px, maxIters=max_iters, confidence=confidence)
    if H is None or mask is None or not np.all(np.isfinite(H)):
        return None
    inl = mask.ravel().astype(bool)
    if inl.sum() < 4:
        return None
    d = apply_homography(H, src[inl]) - dst[inl]
    return HomographyFit(H / H[2, 2], inl, float(np.sqrt(np.mean(np.sum(d * d, axis=1)))))


def klt_track(prev: np.ndarray, cur: np.ndarray, pts: np.ndarray, win_px: int = 21, levels: int = 3,
              fb_max_px: float = 1.0, max_error: float = 30.0) -> tuple[np.ndarray, np.ndarray]:
    """Track ``pts`` (N,2) from ``prev`` to ``cur`` (grey uint8).  Returns ``(new_pts (N,2),
    ok (N,) bool)``: a point is ok when both directions converged, it lands back within
    ``fb_max_px`` of where it started (forward-backward check) and LK's error is small."""
    pts = np.asarray(pts, np.float32).reshape(-1, 1, 2)
    if len(pts) == 0:
        return np.zeros((0, 2)), np.zeros(0, bool)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 0.01)
    p1, st1, err = cv2.calcOpticalFlowPyrLK(prev, cur, pts, None, winSize=(win_px, win_px), maxLevel=levels,
                                            criteria=crit)
    p0r, st2, _ = cv2.calcOpticalFlowPyrLK(cur, prev, p1, None, winSize=(win_px, win_px), maxLevel=levels,
                                           criteria=crit)
    fb = np.linalg.norm((p0r - pts).reshape(-1, 2), axis=1)
    ok = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb < fb_max_px) & (err.ravel() < max_error)
    h, w = cur.shape[:2]
    q = p1.reshape(-1, 2).astype(np.float64)
    ok &= (q[:, 0] >= 0) & (q[:, 0] <= w - 1) & (q[:, 1] >= 0) & (q[:, 1] <= h - 1)
    return q, ok


def good_features(img: np.ndarray, mask: np.ndarray | None = None, max_corners: int = 150,
                  quality: float = 0.01, min_distance_px: float = 7.0) -> np.ndarray:
    """Shi-Tomasi corners (N,2) refined to sub-pixel, inside ``mask`` (uint8) if given."""
    p = cv2.goodFeaturesToTrack(img, max_corners, quality, min_distance_px, mask=mask, blockSize=7)
    if p is None:
        return np.zeros((0, 2))
    p = cv2.cornerSubPix(img, p.astype(np.float32), (5, 5), (-1, -1),
                         (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 0.01))
    return p.reshape(-1, 2).astype(np.float64)


def quad_mask(shape, corners: np.ndarray, shrink_px: float = 0.0) -> np.ndarray:
    """uint8 mask (255 inside) of the quad ``corners`` (4,2), optionally shrunk towards its centre."""
    c = np.asarray(corners, float)
    if shrink_px > 0:
        ctr = c.mean(axis=0)
        d = c - ctr
        n = np.linalg.norm(d, axis=1, keepdims=True)
        c = ctr + d * np.clip((n - shrink_px) / np.maximum(n, 1e-9), 0.0, 1.0)
    m = np.zeros(shape[:2], np.uint8)
    cv2.fillConvexPoly(m, np.round(c * 16).astype(np.int32), 255, cv2.LINE_8, 4)
    return m


# -- markers --------------------------------------------------------------------------------

def dictionary_by_name(name: str):
    """OpenCV predefined ArUco/AprilTag dictionary by name, case-insensitive, with or without
    the ``DICT_`` prefix: "DICT_4X4_50", "5x5_100", "apriltag_36h11", ..."""
    want = name.upper() if name.upper().startswith("DICT_") else "DICT_" + name.upper()
    for attr in dir(cv2.aruco):
        if attr.upper() == want:
            return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, attr))
    raise ValueError(f"unknown ArUco/AprilTag dictionary {name!r}")


class MarkerDetector:
    """ArUco / AprilTag marker corners with sub-pixel refinement.

    ``detect(img)`` -> dict id -> (4,2) corners in OpenCV's order (top-left, top-right,
    bottom-right, bottom-left of the marker as printed).
    """

    def __init__(self, dictionary: str = "DICT_4X4_50", refine: str = "subpix"):
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = {"none": cv2.aruco.CORNER_REFINE_NONE,
                                         "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
                                         "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
                                         "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG}[refine]
        self.detector = cv2.aruco.ArucoDetector(dictionary_by_name(dictionary), params)

    def detect(self, img: np.ndarray) -> dict[int, np.ndarray]:
        corners, ids, _ = self.detector.detectMarkers(grey(img))
        out: dict[int, np.ndarray] = {}
        if ids is None:
            return out
        for c, i in zip(corners, ids.ravel()):
            out[int(i)] = c.reshape(4, 2).astype(np.float64)
        return out


# -- detection of a known planar texture ------------------------------------------------------

class PlanarDetector:
    """Finds a known planar template in a frame from scratch: ORB keypoints on the template
    (computed once) and the frame, Lowe ratio-test matching, RANSAC homography, and sanity checks
    (enough inliers, a convex quad of plausible size).

    ``detect(img)`` -> (3,3) template px -> image px, or None.
    """

    def __init__(self, template: np.ndarray, n_features: int = 1500, ratio: float = 0.8,
                 min_inliers: int = 15, ransac_px: float = 4.0):
        self.template = np.asarray(template, np.uint8)
        self.orb = cv2.ORB_create(nfeatures=n_features, scaleFactor=1.2, nlevels=8, fastThreshold=10)
        self.kp_t, self.des_t = self.orb.detectAndCompute(self.template, None)
        self.matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
        self.ratio = ratio
        self.min_inliers = min_inliers
        self.ransac_px = ransac_px
        h, w = self.template.shape
        self.corners = np.array([[0.0, 0.0], [w - 1.0, 0.0], [w - 1.0, h - 1.0], [0.0, h - 1.0]])

    @property
    def usable(self) -> bool:
        return self.des_t is not None and len(self.kp_t) >= self.min_inliers

    def detect(self, img: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray | None:
        if not self.usable:
            return None
        kp, des = self.orb.detectAndCompute(grey(img), mask)
        if des is None or len(kp) < self.min_inliers:
            return None
        pairs = self.matcher.knnMatch(self.des_t, des, k=2)
        good = [m[0] for m in pairs if len(m) == 2 and m[0].distance < self.ratio * m[1].distance]
        if len(good) < self.min_inliers:
            return None
        src = np.array([self.kp_t[m.queryIdx].pt for m in good])
        dst = np.array([kp[m.trainIdx].pt for m in good])
        fit = ransac_homography(src, dst, self.ransac_px)
        if fit is None or fit.n_inliers < self.min_inliers:
            return None
        # polish on the inliers with a least-squares fit
        H, _ = cv2.findHomography(src[fit.inliers], dst[fit.inliers], 0)
        H = fit.H if H is None else H / H[2, 2]
        if not is_plausible_quad(apply_homography(H, self.corners), min_area_px2=100.0):
            return None
        return H
