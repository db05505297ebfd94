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

    ORB is not affine invariant, so a target seen at a grazing angle would not be found; as in
    ASIFT (Morel & Yu), the template's keypoints are also computed on simulated oblique views
    (``tilts``: compression factors 1/t along rotated axes, anti-aliased) and mapped back to
    template coordinates, which extends acquisition to about 60-65 deg of tilt (``tilts=(2.0,)``; add 3.2 for more).

    ``detect(img)`` -> (3,3) template px -> image px, or None.
    """

    def __init__(self, template: np.ndarray, n_features: int = 1500, ratio: float = 0.8,
                 min_inliers: int = 15, ransac_px: float = 4.0, tilts=(2.0,)):
        self.template = np.asarray(template, np.uint8)
        self.orb = cv2.ORB_create(nfeatures=n_features, scaleFactor=1.2, nlevels=8, fastThreshold=10)
        orb_view = cv2.ORB_create(nfeatures=max(100, n_features // 3), scaleFactor=1.2, nlevels=8, fastThreshold=10)
        h, w = self.template.shape
        pts, des = [], []
        for i, A in enumerate([np.eye(2, 3)] + [a for t in tilts for a in _tilt_affines(t, w, h)]):
            view, mask, out_size = _simulate_view(self.template, A)
            kp, d = (self.orb if i == 0 else orb_view).detectAndCompute(view, mask)
            if d is None or not kp:
                continue
            p = np.array([k.pt for k in kp], np.float64)
            Ai = cv2.invertAffineTransform(A)
            pts.append(p @ Ai[:, :2].T + Ai[:, 2])
            des.append(d)
        self.pts_t = np.vstack(pts) if pts else np.zeros((0, 2))
        self.des_t = np.vstack(des) if des else None
        self.matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
        self.ratio = ratio
        self.min_inliers = min_inliers
        self.ransac_px = ransac_px
        self.corners = np.array([[0.0, 0.0], [w - 1.0, 0.0], [w - 1.0, h - 1.0], [0.0, h - 1.0]])

    @property
    def usable(self) -> bool:
        return self.des_t is not None and len(self.pts_t) >= self.min_inliers

    def detect(self, img: np.ndarray, mask: np.ndarray | None = None, G_prior: np.ndarray | None = None,
               radius_px: float | None = None) -> np.ndarray | None:
        """Template px -> image px homography, or None.

        With a motion prior ``G_prior`` (3,3, e.g. the last good pose) and ``radius_px``, a
        template keypoint may only match frame keypoints within ``radius_px`` of where the prior
        puts it, and the ratio test compares the best two candidates inside that window; on a
        repetitive texture (bricks) the neighbouring repeats then neither kill the ratio test nor
        win it.  The result must also map the template centre within ``radius_px`` of the prior's."""
        if not self.usable:
            return None
        kp, des = self.orb.detectAndCompute(grey(img), mask)
        if des is None or len(kp) < self.min_inliers:
            return None
        if G_prior is None or radius_px is None:
            pairs = self.matcher.knnMatch(self.des_t, des, k=2)
            good = [m[0] for m in pairs if len(m) == 2 and m[0].distance < self.ratio * m[1].distance]
        else:
            frame_pts = np.array([k.pt for k in kp], np.float64)
            pred = apply_homography(np.asarray(G_prior, float), self.pts_t)
            pairs = self.matcher.knnMatch(self.des_t, des, k=min(12, len(kp)))
            good = []
            r2 = float(radius_px) ** 2
            for cand in pairs:
                inside = [m for m in cand if np.sum((frame_pts[m.trainIdx] - pred[m.queryIdx]) ** 2) <= r2]
                if len(inside) == 1 or (len(inside) >= 2 and inside[0].distance < self.ratio * inside[1].distance):
                    good.append(inside[0])
        if len(good) < self.min_inliers:
            return None
        src = self.pts_t[[m.queryIdx for m in good]]
        dst = np.array([kp[m.trainIdx].pt for m in good])
        fit = ransac_homography(src, dst, self.ransac_px)
        if fit is None or fit.n_inliers < self.min_inliers:
            return None
        # polish on the inliers with a least-squares fit
        H, _ = cv2.findHomography(src[fit.inliers], dst[fit.inliers], 0)
        H = fit.H if H is None else H / H[2, 2]
        if not is_plausible_quad(apply_homography(H, self.corners), min_area_px2=100.0):
            return None
        if G_prior is not None and radius_px is not None:
            c = self.corners.mean(axis=0, keepdims=True)
            if np.linalg.norm(apply_homography(H, c) - apply_homography(np.asarray(G_prior, float), c)) > radius_px:
                return None
        return H


def _tilt_affines(t: float, w: int, h: int) -> list[np.ndarray]:
    """ASIFT's simulated views for tilt t: rotate by phi (steps of 72/t deg over [0, 180)), then
    compress the x axis by 1/t; each (2,3) affine maps template px into its view, which is
    shifted to positive coordinates."""
    out = []
    step = 72.0 / t
    phi = 0.0
    while phi < 180.0:
        c, s = np.cos(np.radians(phi)), np.sin(np.radians(phi))
        A = np.array([[c / t, -s / t, 0.0], [s, c, 0.0]])
        corners = np.array([[0, 0], [w, 0], [w, h], [0, h]], float) @ A[:, :2].T
        A[:, 2] = -corners.min(axis=0)
        out.append(A)
        phi += step
    return out


def _simulate_view(template: np.ndarray, A: np.ndarray):
    """The template seen through the affine A (anti-aliased along the compressed axis), with
    the mask of valid pixels and the output size."""
    h, w = template.shape
    corners = np.array([[0, 0], [w, 0], [w, h], [0, h]], float) @ A[:, :2].T + A[:, 2]
    W, H = int(np.ceil(corners[:, 0].max())) + 1, int(np.ceil(corners[:, 1].max())) + 1
    if np.allclose(A, np.eye(2, 3)):
        return template, None, (w, h)
    # blur before compressing: the x axis of the view is compressed by t = 1 / |row 0| scale
    t = 1.0 / max(np.hypot(A[0, 0], A[0, 1]), 1e-6)
    c, s = A[1, 1], A[1, 0]  # rotation part (cos, sin of phi)
    R = np.array([[c, -s, 0.0], [s, c, 0.0]])
    Rc = np.array([[0, 0], [w, 0], [w, h], [0, h]], float) @ R[:, :2].T
    R[:, 2] = -Rc.min(axis=0)
    rw, rh = int(np.ceil(Rc[:, 0].max() - Rc[:, 0].min())) + 1, int(np.ceil(Rc[:, 1].max() - Rc[:, 1].min())) + 1
    rot = cv2.warpAffine(template, R, (rw, rh), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    rmask = cv2.warpAffine(np.full_like(template, 255), R, (rw, rh), flags=cv2.INTER_NEAREST)
    sigma = 0.8 * np.sqrt(max(t * t - 1.0, 0.0))
    rot = cv2.GaussianBlur(rot, (0, 0), sigmaX=sigma, sigmaY=0.01)
    S = np.array([[1.0 / t, 0.0, 0.0], [0.0, 1.0, 0.0]])
    # A = S @ R (with the shifts): compose the shift of R into the final translation
    view = cv2.warpAffine(rot, S, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    mask = cv2.warpAffine(rmask, S, (W, H), flags=cv2.INTER_NEAREST)
    mask = cv2.erode(mask, np.ones((5, 5), np.uint8))
    # keep A consistent with what was actually done: view = S (R x + r0)
    A[:, :2] = S[:, :2] @ R[:, :2]
    A[:, 2] = S[:, :2] @ R[:, 2]
    return view, mask, (W, H)
