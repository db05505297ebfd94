"""Procedural target textures for the simulated camera, the trackers' tests and benchmarks.

Every generator returns a :class:`PlanarTexture`: a uint8 grey image plus its metric size, for
a planar target lying in the z = 0 plane of the object frame o.  Plane convention (shared by the
renderer and the trackers): the texture is centred on o's origin, its columns run along +x_o,
its rows along +y_o, and pixel (col, row)'s centre is at
``x = (col + 0.5) * width_m / W - width_m / 2``, ``y = (row + 0.5) * height_m / H - height_m / 2``.
All generators are deterministic (seeded); no module state.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class PlanarTexture:
    """``image`` (H, W) uint8 covering ``width_m`` x ``height_m`` of the target plane."""

    image: np.ndarray
    width_m: float
    height_m: float

    @property
    def px_per_m(self) -> tuple[float, float]:
        h, w = self.image.shape[:2]
        return w / self.width_m, h / self.height_m

    def px_from_plane(self) -> np.ndarray:
        """(3,3) homography: plane point (x, y) in metres -> texture pixel (col, row)."""
        h, w = self.image.shape[:2]
        sx, sy = w / self.width_m, h / self.height_m
        return np.array([[sx, 0.0, w / 2.0 - 0.5], [0.0, sy, h / 2.0 - 0.5], [0.0, 0.0, 1.0]])

    def plane_from_px(self) -> np.ndarray:
        """(3,3) inverse of :meth:`px_from_plane`."""
        return np.linalg.inv(self.px_from_plane())

    def to_px(self, xy_m: np.ndarray) -> np.ndarray:
        """(N,2) plane points (m) -> (N,2) texture pixels."""
        H = self.px_from_plane()
        return np.asarray(xy_m, float) @ H[:2, :2].T + H[:2, 2]


def natural_image(width_px: int, height_px: int, seed: int = 0) -> np.ndarray:
    """A photo-like uint8 texture: 1/f noise over several octaves plus random blobs and
    strokes, so it has gradients at every pyramid scale and no repeated pattern.  Feature
    sizes are relative to the image size, so the same seed gives the same look at any
    resolution (a target printed from a 400 px or a 1600 px texture looks alike)."""
    rng = np.random.default_rng(seed)
    size = float(min(width_px, height_px))
    img = np.zeros((height_px, width_px), np.float32)
    # octaves of smoothed white noise, amplitude ~ sqrt(scale) (pink-ish spectrum)
    for frac in (0.05, 0.025, 0.0125, 0.00625, 0.003125):
        sigma = max(0.8, frac * size)
        n = rng.standard_normal((height_px, width_px)).astype(np.float32)
        n = cv2.GaussianBlur(n, (0, 0), sigma)
        n /= max(float(n.std()), 1e-6)
        img += n * (frac * 480.0) ** 0.5
    # shapes with sharp (slightly blurred) edges and corners: ellipses, polygons, strokes
    shapes = np.zeros_like(img)
    n_shapes = int(120 * (width_px * height_px) / (size * size)) + 8
    for _ in range(n_shapes):
        cx, cy = rng.uniform(0, width_px), rng.uniform(0, height_px)
        val = float(rng.choice([-1.0, 1.0]) * rng.uniform(4.0, 9.0))
        kind = rng.random()
        if kind < 0.4:
            axes = (int(rng.uniform(0.006, 0.05) * size) + 1, int(rng.uniform(0.006, 0.05) * size) + 1)
            cv2.ellipse(shapes, (int(cx), int(cy)), axes, float(rng.uniform(0, 180)), 0, 360, val, -1,
                        cv2.LINE_AA)
        elif kind < 0.8:
            r = rng.uniform(0.01, 0.06) * size
            k = int(rng.integers(3, 6))
            ang = np.sort(rng.uniform(0, 2 * np.pi, k))
            poly = np.column_stack([cx + r * np.cos(ang), cy + r * np.sin(ang)])
            cv2.fillPoly(shapes, [np.round(poly * 16).astype(np.int32)], val, cv2.LINE_AA, 4)
        else:
            x2, y2 = cx + rng.uniform(-0.2, 0.2) * size, cy + rng.uniform(-0.2, 0.2) * size
            cv2.line(shapes, (int(cx), int(cy)), (int(x2), int(y2)), val,
                     max(1, int(rng.uniform(0.002, 0.008) * size)), cv2.LINE_AA)
    img += cv2.GaussianBlur(shapes, (0, 0), max(0.8, 0.0017 * size))
    lo, hi = np.percentile(img, [1.0, 99.0])
    out = (img - lo) / max(hi - lo, 1e-6) * 215.0 + 20.0
    return np.clip(out, 0, 255).astype(np.uint8)


def textured_target(size_m: float = 0.12, px: int = 512, seed: int = 0,
                    height_m: float | None = None) -> PlanarTexture:
    """A square (or ``size_m`` x ``height_m``) photo-like textured target, ``px`` pixels wide."""
    height_m = size_m if height_m is None else height_m
    h_px = max(8, int(round(px * height_m / size_m)))
    return PlanarTexture(natural_image(px, h_px, seed), size_m, height_m)


def checkerboard(inner_cols: int = 9, inner_rows: int = 6, square_m: float = 0.025,
                 px_per_square: int = 48, margin_squares: float = 1.0) -> tuple[PlanarTexture, np.ndarray]:
    """A checkerboard with ``inner_cols`` x ``inner_rows`` inner corners (OpenCV's pattern size)
    on a white margin.  Returns the texture and the (inner_cols*inner_rows, 3) object points of
    the inner corners in the o frame (z = 0), in ``cv2.findChessboardCorners`` order (row-major
    from the top-left inner corner)."""
    sq_cols, sq_rows = inner_cols + 1, inner_rows + 1
    m = int(round(margin_squares * px_per_square))
    W = sq_cols * px_per_square + 2 * m
    H = sq_rows * px_per_square + 2 * m
    img = np.full((H, W), 235, np.uint8)
    for r in range(sq_rows):
        for c in range(sq_cols):
            if (r + c) % 2 == 0:
                y0, x0 = m + r * px_per_square, m + c * px_per_square
                img[y0:y0 + px_per_square, x0:x0 + px_per_square] = 20
    tex = PlanarTexture(img, W * square_m / px_per_square, H * square_m / px_per_square)
    # inner corner (i, j) sits on the pixel boundary at col m + (i+1) p (a boundary is at -0.5)
    cols = m + (np.arange(inner_cols) + 1) * px_per_square - 0.5
    rows = m + (np.arange(inner_rows) + 1) * px_per_square - 0.5
    cc, rr = np.meshgrid(cols, rows)
    px = np.column_stack([cc.ravel(), rr.ravel()])
    Hinv = tex.plane_from_px()
    xy = px @ Hinv[:2, :2].T + Hinv[:2, 2]
    return tex, np.column_stack([xy, np.zeros(len(xy))])


def aruco_dictionary(name: str):
    """An OpenCV predefined dictionary by name (case-insensitive, ``DICT_`` prefix optional),
    e.g. "DICT_4X4_50" or "DICT_APRILTAG_36h11"."""
    want = name.upper() if name.upper().startswith("DICT_") else "DICT_" + name.upper()
    for attr in dir(cv2.aruco):
        if attr.upper() == want:
            return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, attr))
    raise ValueError(f"unknown ArUco/AprilTag dictionary {name!r}")


def aruco_marker(marker_id: int = 0, size_m: float = 0.09, dictionary: str = "DICT_4X4_50",
                 px: int = 240, quiet_zone: float = 0.25) -> PlanarTexture:
    """One ArUco/AprilTag marker of side ``size_m`` (black border included) centred on a white
    square of side ``size_m * (1 + 2 quiet_zone)``."""
    d = aruco_dictionary(dictionary)
    inner = cv2.aruco.generateImageMarker(d, int(marker_id), px)
    q = int(round(quiet_zone * px))
    img = np.full((px + 2 * q, px + 2 * q), 255, np.uint8)
    img[q:q + px, q:q + px] = inner
    side = size_m * (px + 2 * q) / px
    return PlanarTexture(img, side, side)


def marker_corners_m(size_m: float, centre_m=(0.0, 0.0)) -> np.ndarray:
    """(4,3) object corners of a marker of side ``size_m`` centred at ``centre_m`` in the
    z = 0 plane, in OpenCV's order (top-left, top-right, bottom-right, bottom-left)."""
    h = size_m / 2.0
    cx, cy = centre_m
    return np.array([[cx - h, cy - h, 0.0], [cx + h, cy - h, 0.0], [cx + h, cy + h, 0.0], [cx - h, cy + h, 0.0]])


def aruco_board(ids=(0, 1, 2, 3), marker_m: float = 0.04, gap_m: float = 0.01,
                dictionary: str = "DICT_4X4_50", px_per_m: float = 4000.0,
                margin_m: float = 0.01) -> tuple[PlanarTexture, dict[int, np.ndarray]]:
    """A 2x2 (or n x 1 for other counts) board of markers; returns the texture and, per id,
    its (4,3) object corners."""
    ids = list(ids)
    ncol = 2 if len(ids) == 4 else len(ids)
    nrow = (len(ids) + ncol - 1) // ncol
    W_m = ncol * marker_m + (ncol - 1) * gap_m + 2 * margin_m
    H_m = nrow * marker_m + (nrow - 1) * gap_m + 2 * margin_m
    W, H = int(round(W_m * px_per_m)), int(round(H_m * px_per_m))
    img = np.full((H, W), 255, np.uint8)
    tex = PlanarTexture(img, W_m, H_m)
    d = aruco_dictionary(dictionary)
    corners = {}
    mpx = int(round(marker_m * px_per_m))
    for k, mid in enumerate(ids):
        r, c = divmod(k, ncol)
        cx = -W_m / 2 + margin_m + c * (marker_m + gap_m) + marker_m / 2
        cy = -H_m / 2 + margin_m + r * (marker_m + gap_m) + marker_m / 2
        corners[mid] = marker_corners_m(marker_m, (cx, cy))
        x0 = int(round((cx - marker_m / 2 + W_m / 2) * px_per_m))
        y0 = int(round((cy - marker_m / 2 + H_m / 2) * px_per_m))
        img[y0:y0 + mpx, x0:x0 + mpx] = cv2.aruco.generateImageMarker(d, int(mid), mpx)
    return tex, corners


def dot_pattern(points_m: np.ndarray, dot_radius_m: float, size_m: float, px: int = 480,
                first_scale: float = 1.5) -> PlanarTexture:
    """Dark discs of radius ``dot_radius_m`` at the (N,2|3) target points on a white square of
    side ``size_m`` (anti-aliased, sub-pixel centres); the first disc is ``first_scale`` times
    larger so the point order survives any rotation (the renderer's dots target)."""
    img = np.full((px, px), 235, np.uint8)
    tex = PlanarTexture(img, size_m, size_m)
    shift = 4
    for i, (x, y) in enumerate(tex.to_px(np.asarray(points_m, float)[:, :2])):
        r = dot_radius_m * (first_scale if i == 0 else 1.0) * px / size_m
        cv2.circle(img, (int(round(x * 2 ** shift)), int(round(y * 2 ** shift))), int(round(r * 2 ** shift)),
                   15, -1, cv2.LINE_AA, shift)
    return tex


def target_marker_side_m(points_m: np.ndarray) -> float:
    """Side of the ArUco marker whose 4 corners are the target's 4 points (a square centred on
    o, in OpenCV corner order); ValueError when the points are not such a square."""
    p = np.asarray(points_m, float)[:, :2]
    if p.shape[0] != 4:
        raise ValueError("an ArUco target needs exactly 4 points (the marker corners)")
    side = float(p[1, 0] - p[0, 0])
    ref = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * side / 2.0
    if side <= 0 or not np.allclose(p, ref, atol=1e-6 + 1e-3 * side):
        raise ValueError("ArUco target points must be the corners of a square centred on o, "
                         "ordered top-left, top-right, bottom-right, bottom-left")
    return side


def target_texture(kind: str, points_m: np.ndarray, size_m: float, dot_radius_m: float = 0.006,
                   px_per_m: float = 4000.0, seed: int = 0, dictionary: str = "DICT_4X4_50",
                   marker_id: int = 0) -> PlanarTexture:
    """The texture of a configured target (``vsd.config.TargetConfig`` fields), the same for the
    simulated camera that renders it and the trackers that need a template of it.

    * "texture": a photo-like procedural texture of side ``size_m`` (seeded).
    * "aruco": marker ``marker_id`` of ``dictionary`` whose outer corners are the 4 target points,
      on a white quiet zone filling ``size_m`` (at least a quarter of the marker side).
    * "dots": dark discs of radius ``dot_radius_m`` at the points on a white square.
    """
    px = max(32, int(round(size_m * px_per_m)))
    if kind == "texture":
        return textured_target(size_m, px, seed)
    if kind == "aruco":
        side = target_marker_side_m(points_m)
        marker_px = max(24, int(round(side * px_per_m)))
        quiet = max(0.25, (size_m - side) / (2.0 * side))
        return aruco_marker(marker_id, side, dictionary, marker_px, quiet)
    if kind == "dots":
        return dot_pattern(points_m, dot_radius_m, size_m, px)
    raise ValueError(f"unknown target kind {kind!r}")
