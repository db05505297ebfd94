"""Render a planar target through the pinhole model: real pixels for the trackers.

A planar target is a texture image (uint8 grey) of known metric size lying in the z = 0 plane
of the object frame o, centred on o.  For a camera at ``c_T_o`` the plane maps to the image by
the homography ``H = K [r1 r2 t] A`` (A: texture pixel -> metres), so one
``cv2.warpPerspective`` renders it exactly (dots, markers, textures alike).  A texture pyramid
avoids aliasing when the target is small in the image.  Noise, blur and a brightness gain/bias
are applied after projection, like a sensor would.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass
class PlanarTexture:
    """``image``: (H, W) uint8, the printed target; ``px_per_m``: texels per metre.
    Texel (u, v) sits at o-frame ``X = (u - (W-1)/2)/px_per_m, Y = (v - (H-1)/2)/px_per_m``."""

    image: np.ndarray
    px_per_m: float

    def __post_init__(self) -> None:
        levels = [self.image]
        while min(levels[-1].shape) > 32:
            levels.append(cv2.pyrDown(levels[-1]))
        self.levels = levels

    @property
    def size_m(self) -> tuple[float, float]:
        h, w = self.image.shape[:2]
        return w / self.px_per_m, h / self.px_per_m

    def texel_to_object(self, level: int = 0) -> np.ndarray:
        """(3,3) A mapping homogeneous texel coordinates of pyramid ``level`` to o-frame (X, Y, 1).

        cv2.pyrDown keeps even texels: texel u at level l is texel ``u * 2**l`` of level 0."""
        h, w = self.image.shape[:2]
        k = 2 ** level / self.px_per_m
        return np.array([[k, 0.0, -(w - 1) / 2.0 / self.px_per_m],
                         [0.0, k, -(h - 1) / 2.0 / self.px_per_m],
                         [0.0, 0.0, 1.0]])

    def corners_o(self) -> np.ndarray:
        """(4,3) the texture's outer corners in the object frame."""
        w_m, h_m = self.size_m
        return np.array([[-w_m / 2, -h_m / 2, 0], [w_m / 2, -h_m / 2, 0], [w_m / 2, h_m / 2, 0],
                         [-w_m / 2, h_m / 2, 0]], dtype=float)


def dots_texture(points_o: np.ndarray, dot_radius_m: float, size_m: float,
                 px_per_m: float = 4000.0, first_scale: float = 1.5) -> PlanarTexture:
    """A white square of side ``size_m`` with black discs at ``points_o[:, :2]``.

    The first dot is ``first_scale`` times larger so the tracker can tell the points apart
    (the square's symmetry would otherwise make the order ambiguous).
    """
    n = int(round(size_m * px_per_m))
    img = np.full((n, n), 235, np.uint8)
    c = (n - 1) / 2.0
    shift = 4  # sub-pixel precision of cv2.circle
    for i, p in enumerate(points_o):
        r = dot_radius_m * (first_scale if i == 0 else 1.0) * px_per_m
        centre = (int(round((p[0] * px_per_m + c) * (1 << shift))),
                  int(round((p[1] * px_per_m + c) * (1 << shift))))
        cv2.circle(img, centre, int(round(r * (1 << shift))), 15, thickness=-1,
                   lineType=cv2.LINE_AA, shift=shift)
    return PlanarTexture(img, px_per_m)


@dataclass
class RenderOptions:
    background: int = 70
    noise_sigma: float = 0.0
    blur_sigma_px: float = 0.0
    gain: float = 1.0
    bias: float = 0.0


def render_planar(texture: PlanarTexture, K: np.ndarray, c_T_o: np.ndarray, width: int,
                  height: int, opts: RenderOptions, rng: np.random.Generator | None = None,
                  visible: bool = True) -> np.ndarray:
    """(height, width) uint8 image of the target seen from ``c_T_o``.

    Nothing of the target is drawn if any texture corner is behind (or within 1 cm of) the
    camera (a homography cannot render a plane crossing the camera plane) or ``visible`` is
    False (occlusion).
    """
    img = np.full((height, width), opts.background, np.uint8)
    corners_c = texture.corners_o() @ c_T_o[:3, :3].T + c_T_o[:3, 3]
    if visible and np.all(corners_c[:, 2] > 0.01):
        # Pick the pyramid level whose texels are about one image pixel (anti-aliasing).
        scale = K[0, 0] / texture.px_per_m / float(np.mean(corners_c[:, 2]))  # image px per texel
        level = int(np.clip(np.floor(np.log2(max(1.0 / max(scale, 1e-9), 1.0))), 0, len(texture.levels) - 1))
        P = K @ np.column_stack([c_T_o[:3, 0], c_T_o[:3, 1], c_T_o[:3, 3]])
        H = P @ texture.texel_to_object(level)
        H /= H[2, 2]
        cv2.warpPerspective(texture.levels[level], H, (width, height), dst=img,
                            flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_TRANSPARENT)
    if opts.blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), opts.blur_sigma_px)
    if opts.gain != 1.0 or opts.bias != 0.0 or opts.noise_sigma > 0:
        f = img.astype(np.float32)
        if opts.gain != 1.0 or opts.bias != 0.0:
            f = f * opts.gain + opts.bias
        if opts.noise_sigma > 0:
            rng = rng or np.random.default_rng(0)
            f += rng.standard_normal(f.shape, dtype=np.float32) * opts.noise_sigma
        img = np.clip(f, 0, 255).astype(np.uint8)
    return img
