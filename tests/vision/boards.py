"""Checkerboard images for the calibration tests, rendered without the artefacts that would bias
a corner detector: 4x supersampled, distorted through exact maps, area-averaged (a box filter per
pixel), blurred and noised."""

from __future__ import annotations

import functools

import cv2
import numpy as np

from vsd.geometry.camera import intrinsics
from vsd.sim_drivers import render
from vsd.sim_drivers.textures import checkerboard

W, H = 640, 480
K_TRUE = intrinsics(610.0, 605.0, 322.0, 236.5)
DIST_TRUE = np.array([-0.12, 0.05, 0.0, 0.0, 0.0])
PATTERN = (9, 6)  # 10 x 7 squares: the colours tell the two ends of the board apart
SQUARE_M = 0.025
SUPERSAMPLE = 4


def board_texture(pattern=PATTERN, square_m=SQUARE_M) -> render.PlanarTexture:
    tex, _ = checkerboard(*pattern, square_m=square_m, px_per_square=48)
    return render.PlanarTexture(tex.image, tex.px_per_m[0])


def distortion_maps(K: np.ndarray, dist: np.ndarray, width: int = W, height: int = H, tol_px: float = 1e-9,
                    supersample: int = SUPERSAMPLE):
    """For every pixel of the (supersampled) distorted image, the (supersampled) ideal pinhole pixel
    it shows: the Brown-Conrady model (k1 k2 p1 p2 k3) inverted by fixed-point iteration until no
    pixel moves by more than ``tol_px`` (10 iterations for the tests' lens).  The lens distorts
    first and the sensor integrates after (area averaging), as in a camera.  The same maps are
    computed once per test session (5 million pixels: seconds each)."""
    return _maps(tuple(np.asarray(K, float).ravel()), tuple(np.asarray(dist, float).ravel()), width, height,
                 tol_px, supersample)


@functools.lru_cache(maxsize=4)
def _maps(K_flat: tuple, dist: tuple, width: int, height: int, tol_px: float, supersample: int):
    K = np.array(K_flat).reshape(3, 3)
    s = supersample
    off = (s - 1) / 2.0
    u, v = np.meshgrid((np.arange(width * s) - off) / s, (np.arange(height * s) - off) / s)
    xd, yd = (u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]
    k1, k2, p1, p2, k3 = dist
    x, y = xd.copy(), yd.copy()
    for _ in range(100):
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
        x_new = (xd - 2 * p1 * x * y - p2 * (r2 + 2 * x * x)) / radial
        y_new = (yd - p1 * (r2 + 2 * y * y) - 2 * p2 * x * y) / radial
        moved_px = max(float(np.abs(x_new - x).max()) * K[0, 0], float(np.abs(y_new - y).max()) * K[1, 1])
        x, y = x_new, y_new
        if moved_px < tol_px:
            break
    else:
        raise RuntimeError(f"distortion {dist} not inverted to {tol_px} px in 100 iterations")
    mx = ((x * K[0, 0] + K[0, 2]) * s + off).astype(np.float32)
    my = ((y * K[1, 1] + K[1, 2]) * s + off).astype(np.float32)
    mx.flags.writeable = my.flags.writeable = False  # shared by the tests that ask for the same lens
    return mx, my


def render_board(board: render.PlanarTexture, c_T_o: np.ndarray, rng: np.random.Generator, K=K_TRUE,
                 dist=DIST_TRUE, noise_sigma: float = 0.5, blur_sigma_px: float = 0.6, maps=None) -> np.ndarray:
    """(H, W) uint8 view of the board at ``c_T_o`` (m, rad) through K and ``dist`` (``maps``:
    :func:`distortion_maps` of them, computed once by the caller)."""
    s = SUPERSAMPLE
    Ks = K.copy()
    Ks[:2] *= s
    Ks[:2, 2] = K[:2, 2] * s + (s - 1) / 2.0  # pixel centres: u_fine = s u + (s-1)/2
    fine = render.render_planar(board, Ks, c_T_o, W * s, H * s, render.RenderOptions(background=60))
    if np.any(dist):
        mx, my = maps if maps is not None else distortion_maps(K, dist)
        fine = cv2.remap(fine, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    img = cv2.resize(fine, (W, H), interpolation=cv2.INTER_AREA).astype(np.float32)
    if blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_sigma_px)
    return np.clip(img + rng.normal(0, noise_sigma, img.shape), 0, 255).astype(np.uint8)
