"""Dot (blob) detection: dark discs on a bright planar target, centroids from image moments.

The course's centre of mass: ``u = m10/m00, v = m01/m00`` of the (inverted) intensity inside
each blob, which is sub-pixel accurate on blurred, anti-aliased dots.  Ordering: the target's
first dot is printed larger; the others follow by angle around the centroid, in the winding
direction the target has in the image (the same for every view from its front side).
"""

from __future__ import annotations

import cv2
import numpy as np


def polygon_winding(points: np.ndarray) -> float:
    """Signed area (px^2) of the polygon through ``points`` (N,2) in order; its sign is the winding."""
    x, y = points[:, 0], points[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def _is_elliptic(blob: np.ndarray, area: float, min_fill: float = 0.7, min_axis_ratio: float = 0.03) -> bool:
    """A disc seen in perspective is a filled ellipse: its area is 4 pi sqrt(det C) for its
    second-moment matrix C, whatever its orientation or slant (a bounding-box fill test would
    reject slanted dots).  Irregular blobs fill less; needles have a tiny minor axis."""
    m = cv2.moments(blob.astype(np.uint8), binaryImage=True)
    if m["m00"] <= 0:
        return False
    c20, c02, c11 = m["mu20"] / m["m00"], m["mu02"] / m["m00"], m["mu11"] / m["m00"]
    det = c20 * c02 - c11 * c11
    if det <= 0:
        return False
    tr_half = 0.5 * (c20 + c02)
    disc = np.sqrt(max(tr_half * tr_half - det, 0.0))
    l_max, l_min = tr_half + disc, tr_half - disc
    if l_min <= 0 or np.sqrt(l_min / l_max) < min_axis_ratio:
        return False
    fill = area / (4.0 * np.pi * np.sqrt(det))
    return min_fill <= fill <= 1.3


def detect_dots(gray: np.ndarray, max_dots: int = 64, min_area_px: int = 6,
                max_area_frac: float = 0.05, min_contrast: float = 40.0) -> tuple[np.ndarray, np.ndarray]:
    """Find dark compact blobs on a bright surround.  Returns ``(centroids (M,2) px, areas (M,))``,
    largest first.

    Otsu's threshold splits dark (dots, and a dark background) from bright (the target); the
    background is rejected because it touches the image border or is not compact.  Blobs
    touching the border are rejected too: a half-visible dot would give a biased centroid.
    ``min_contrast`` (grey levels): a blob must be that much darker than its own surround, and
    the image's two Otsu classes that far apart -- otherwise Otsu has only split sensor noise
    (target hidden or out of view) and nothing is returned.
    """
    thresh, mask = cv2.threshold(gray, 0, 255, cv2.THRESH_BINARY_INV | cv2.THRESH_OTSU)
    dark = mask > 0
    if not dark.any() or dark.all():
        return np.zeros((0, 2)), np.zeros(0)
    if float(gray[~dark].mean()) - float(gray[dark].mean()) < min_contrast:
        return np.zeros((0, 2)), np.zeros(0)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    h, w = gray.shape[:2]
    max_area = max_area_frac * h * w
    cents, areas = [], []
    for i in range(1, n):
        x, y, bw, bh, area = stats[i]
        if area < min_area_px or area > max_area:
            continue
        if x <= 0 or y <= 0 or x + bw >= w or y + bh >= h:
            continue
        if not _is_elliptic(labels[y:y + bh, x:x + bw] == i, area):
            continue
        # Intensity-weighted moments over the blob grown by 2 px (captures the blurred rim);
        # the surround's brightness from a 2 px ring just outside that (a slanted dot's bounding
        # box reaches beyond the target, so the box itself says nothing about the surround).
        x0, y0, x1, y1 = max(x - 4, 0), max(y - 4, 0), min(x + bw + 4, w), min(y + bh + 4, h)
        roi = gray[y0:y1, x0:x1].astype(np.float32)
        sel = cv2.dilate((labels[y0:y1, x0:x1] == i).astype(np.uint8), np.ones((5, 5), np.uint8))
        ring = cv2.dilate(sel, np.ones((5, 5), np.uint8)) - sel
        bright = float(np.median(roi[ring > 0])) if np.any(ring) else float(roi.max())
        if bright - float(roi[sel > 0].min()) < min_contrast or bright <= thresh:
            continue  # not a dark dot on the bright target
        wgt = np.clip(bright - roi, 0, None) * sel
        m = cv2.moments(wgt)
        if m["m00"] <= 0:
            continue
        cents.append((x0 + m["m10"] / m["m00"], y0 + m["m01"] / m["m00"]))
        areas.append(float(area))
    if not cents:
        return np.zeros((0, 2)), np.zeros(0)
    cents_a, areas_a = np.array(cents), np.array(areas)
    order = np.argsort(-areas_a)[:max_dots]
    return cents_a[order], areas_a[order]


def order_dots(centroids: np.ndarray, areas: np.ndarray, n: int, winding_sign: float) -> np.ndarray | None:
    """Pick and order ``n`` dots: the largest first, then by angle with the given winding.

    ``centroids`` (M,2) largest-first as from :func:`detect_dots`.  Returns (n,2) or None when
    there are fewer than n candidates or the largest is not clearly larger (ambiguous order).
    """
    if centroids.shape[0] < n:
        return None
    pts, ar = centroids[:n], areas[:n]
    if n > 1 and ar[0] < 1.3 * float(np.median(ar[1:])):
        return None
    c = pts.mean(axis=0)
    ang = np.arctan2(pts[:, 1] - c[1], pts[:, 0] - c[0])
    idx = list(np.argsort(ang))
    k = idx.index(0)
    idx = idx[k:] + idx[:k]
    ordered = pts[idx]
    if np.sign(polygon_winding(ordered)) != np.sign(winding_sign):
        ordered = np.vstack([ordered[:1], ordered[1:][::-1]])
    return ordered
