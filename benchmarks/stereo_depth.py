"""Stereo depth error against ground truth at 0.3-1.0 m (issue 14): a simulated calibrated pair
(640 x 480, f = 800 px, baseline 60 mm, the right camera toed in by 1 deg so rectification has
work to do) looks at a plane slanted 25 deg, textured with real photographs (scikit-image's sample
images: camera, astronaut, coffee, chelsea, brick, grass, gravel; the `bench` extra) or, without
scikit-image, the procedural texture.  vsd.vision.stereo rectifies, matches (cv2.StereoSGBM) and
triangulates; every valid pixel on the plane is scored against the plane's exact depth in the
rectified left camera.  A measurement, not a test.

    python benchmarks/stereo_depth.py [--noise 2.0] [--json FILE]

Reported per distance, pooled over the images: median and p95 of |Z error| (mm and % of Z),
the share of plane pixels with a depth (valid %; the leftmost numDisparities columns, which SGBM
cannot match, are not counted), and the first-order prediction
Z^2 sigma_d / (f b) for sigma_d = 0.1 px beside it.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

IMAGES = ("camera", "astronaut", "coffee", "chelsea", "brick", "grass", "gravel")


def textures() -> list[tuple[str, np.ndarray]]:
    try:
        import skimage.data as data
        from skimage.color import rgb2gray
    except ImportError:
        from vsd.sim_drivers.textures import natural_image

        return [("procedural", natural_image(640, 480, seed=0))]
    out = []
    for name in IMAGES:
        img = getattr(data, name)()
        if img.ndim == 3:
            img = (rgb2gray(img[..., :3]) * 255).astype(np.uint8)
        out.append((name, img.astype(np.uint8)))
    return out


def run(distances_m, noise_sigma: float) -> dict:
    from vsd.geometry.camera import intrinsics
    from vsd.geometry.se3 import hom, rot_from_thetau
    from vsd.sim_drivers.render import PlanarTexture, RenderOptions, render_planar
    from vsd.vision.stereo import StereoRig, depth_sigma_m

    w, h = 640, 480
    K = intrinsics(800.0, 800.0, 320.0, 240.0)
    r_T_l = hom(rot_from_thetau(np.radians([0.0, -1.0, 0.0])), np.array([-0.06, 0.0, 0.0]))
    rig = StereoRig(K, K, r_T_l[:3, :3], r_T_l[:3, 3], (w, h))
    opts = RenderOptions(noise_sigma=noise_sigma)
    rng = np.random.default_rng(0)
    Kr = rig.P1[:3, :3]
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    rays = np.stack([(u - Kr[0, 2]) / Kr[0, 0], (v - Kr[1, 2]) / Kr[1, 1], np.ones_like(u, float)], axis=-1)
    results = []
    for Z in distances_m:
        errs, valid, total = [], 0, 0
        for name, img in textures():
            # the photo spans 1.6 x the left camera's field of view at Z: ~1 texel per pixel
            texture = PlanarTexture(img, px_per_m=img.shape[1] / (1.6 * w / 800.0 * Z))
            l_T_o = hom(rot_from_thetau(np.radians([0.0, 25.0, 0.0])), np.array([0.0, 0.0, Z]))
            left = render_planar(texture, K, l_T_o, w, h, opts, rng)
            right = render_planar(texture, K, r_T_l @ l_T_o, w, h, opts, rng)
            max_disparity = int(800 * 0.06 / (0.5 * Z)) + 32
            depth = rig.depth_map(left, right, max_disparity_px=max_disparity)
            # the plane in the rectified left camera: n . X = d
            n = rig.R1 @ l_T_o[:3, 2]
            d = float(n @ (rig.R1 @ l_T_o[:3, 3]))
            Z_true = d / (rays @ n)
            # plane pixels: inside the target in the rectified left view, away from the image edge
            inside = np.zeros((h, w), bool)
            # SGBM leaves the leftmost numDisparities columns unmatched by construction
            n_disp = int(np.ceil(max_disparity / 16.0) * 16)
            inside[20:h - 20, n_disp + 5:w - 20] = True
            total += int(inside.sum())
            ok = inside & np.isfinite(depth)
            valid += int(ok.sum())
            errs.append(np.abs(depth[ok] - Z_true[ok]))
        e = np.concatenate(errs)
        results.append({
            "Z_m": Z, "median_error_mm": float(np.median(e) * 1e3), "p95_error_mm": float(np.percentile(e, 95) * 1e3),
            "median_error_pct": float(np.median(e) / Z * 100), "p95_error_pct": float(np.percentile(e, 95) / Z * 100),
            "valid_pct": 100.0 * valid / max(total, 1),
            "predicted_sigma_mm_at_0.1px": float(depth_sigma_m(Z, rig.focal_px, rig.baseline_m, 0.1) * 1e3)})
    return {"images": [n for n, _ in textures()], "noise_sigma": noise_sigma, "baseline_m": rig.baseline_m,
            "focal_px": rig.focal_px, "distances": results}


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--noise", type=float, default=2.0, help="sensor noise sigma [grey levels]")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    out = run([0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0], args.noise)
    print(f"stereo depth error, {len(out['images'])} images ({', '.join(out['images'])}), baseline "
          f"{out['baseline_m'] * 1e3:.0f} mm, f {out['focal_px']:.0f} px, noise {args.noise:g}:")
    print(f"  {'Z m':>5s} {'median mm':>10s} {'p95 mm':>8s} {'median %':>9s} {'p95 %':>7s} {'valid %':>8s} "
          f"{'pred. sigma mm (0.1 px)':>24s}")
    for r in out["distances"]:
        print(f"  {r['Z_m']:5.2f} {r['median_error_mm']:10.2f} {r['p95_error_mm']:8.2f} {r['median_error_pct']:9.3f} "
              f"{r['p95_error_pct']:7.3f} {r['valid_pct']:8.1f} {r['predicted_sigma_mm_at_0.1px']:24.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
