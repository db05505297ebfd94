"""ESM homography tracker and the SL(3) warp machinery it shares with LK."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from vsd.bench import tracker as bench
from vsd.sim_drivers.textures import natural_image
from vsd.vision.esm import ESM
from vsd.vision.warp import (
    SL3_GENERATORS,
    MomentSystem,
    apply_homography,
    central_gradients,
    homography_from_corners,
    is_plausible_quad,
    sl3_exp,
    sl3_exp_step,
    sl3_log,
    template_corners,
    translation,
)


def test_sl3_exp_has_unit_determinant_and_log_inverts_it():
    rng = np.random.default_rng(0)
    for scale in (1e-3, 0.05, 0.4):
        z = rng.normal(0.0, scale, 8)
        G = sl3_exp(z)
        assert abs(np.linalg.det(G) - 1.0) < 1e-9
        np.testing.assert_allclose(sl3_log(G), z, atol=1e-8)
        # the fast step exponential agrees on small and large steps
        np.testing.assert_allclose(sl3_exp_step(z, 30.0), G, atol=1e-7 * max(1.0, np.abs(G).max()))


def test_generator_motion_fields_match_finite_differences():
    """The Jacobian of I(w(x; exp(A(z)))) at z = 0 computed from the generator fields equals a
    finite difference of the warped image (so the fields, signs and coordinates are right)."""
    h, w = 24, 30
    centre = ((w - 1) / 2.0, (h - 1) / 2.0)
    G0 = translation(20.0 + centre[0], 20.0 + centre[1])  # centred template coords -> image
    Tc = translation(-centre[0], -centre[1])
    rows, cols = np.mgrid[0:h, 0:w].astype(np.float64)
    pix = np.column_stack([cols.ravel(), rows.ravel()])

    def image(u, v):  # a smooth analytic "image"
        return np.sin(u / 9.0) * np.cos(v / 11.0) * 60.0 + 0.02 * u * v

    def warped(z):
        uv = apply_homography(G0 @ sl3_exp(z) @ Tc, pix)
        return image(uv[:, 0], uv[:, 1]).reshape(h, w)

    gx, gy = central_gradients(warped(np.zeros(8)))
    J = MomentSystem(w, h, centre).jacobian(gx, gy, centre)
    steps = [1e-3, 1e-3, 1e-4, 1e-4, 1e-4, 1e-4, 1e-6, 1e-6]
    for i in range(8):
        dz = np.zeros(8)
        dz[i] = steps[i]
        fd = (warped(dz) - warped(-dz))[1:-1, 1:-1] / (2 * steps[i])
        col = J[:, i].reshape(h - 2, w - 2)
        rel = np.abs(fd - col).max() / np.abs(col).max()
        assert rel < 0.02, f"generator {i + 1}: relative mismatch {rel:.3f}"


def test_moment_normal_equations_equal_explicit_jacobian():
    rng = np.random.default_rng(3)
    h, w = 18, 26
    centre = (12.5, 8.5)
    ms = MomentSystem(w, h, centre)
    gx, gy, e = (rng.normal(size=(h - 2, w - 2)).astype(np.float32) for _ in range(3))
    W = np.stack([gx * gx, gx * gy, gy * gy, gx * e, gy * e])
    m = ms.moments(W)
    J = ms.jacobian(gx, gy, centre)
    JtJ = J.T @ J
    np.testing.assert_allclose(ms.hessian(m[:3]), JtJ, rtol=0, atol=1e-5 * np.abs(JtJ).max())
    Jte = J.T @ e.reshape(-1).astype(float)
    np.testing.assert_allclose(ms.gradient(m[3:]), Jte, rtol=0, atol=1e-5 * np.abs(Jte).max())


def test_generators_are_trace_free_and_independent():
    assert np.allclose(np.trace(SL3_GENERATORS, axis1=1, axis2=2), 0.0)
    assert np.linalg.matrix_rank(SL3_GENERATORS.reshape(8, 9)) == 8


def test_plausible_quad_rejects_fold_and_mirror():
    sq = template_corners(50, 50)
    assert is_plausible_quad(sq)
    assert not is_plausible_quad(sq[[1, 0, 3, 2]])  # mirrored
    assert not is_plausible_quad(sq[[0, 2, 1, 3]])  # self-intersecting
    assert not is_plausible_quad(np.zeros((4, 2)))


@pytest.fixture(scope="module")
def reference():
    return bench.reference_image(7)


def _trials(reference, level_name, n, tsize=100, seed=11):
    level = {lv.name: lv for lv in bench.default_levels()}[level_name]
    rng = np.random.default_rng(seed)
    return [bench.make_trial(rng, reference, tsize, level) for _ in range(n)]


@pytest.mark.parametrize("level_name", ["10px/10deg/5pct", "20px/20deg/10pct+photo", "sigma8px"])
def test_esm_converges_to_sub_hundredth_pixel_accuracy(reference, level_name):
    errors = []
    for t in _trials(reference, level_name, 12):
        r = ESM(t.template).align(t.frame, t.G0)
        errors.append(bench.corner_error(r.G, t.G_true, 100))
        assert r.plausible
    errors = np.array(errors)
    assert np.mean(errors < 1.0) >= 11 / 12
    assert np.median(errors) < 0.03
    assert max(errors[errors < 1.0]) < 0.1


def test_photometric_normalisation_is_what_makes_gain_and_bias_harmless(reference):
    with_norm, without = [], []
    for t in _trials(reference, "5px/5deg/5pct+photo", 8, seed=5):
        with_norm.append(bench.corner_error(ESM(t.template).align(t.frame, t.G0).G, t.G_true, 100))
        without.append(bench.corner_error(ESM(t.template, photometric=False).align(t.frame, t.G0).G,
                                          t.G_true, 100))
    assert np.median(with_norm) < 0.03
    assert np.median(without) > 2 * np.median(with_norm)


def test_zncc_high_on_target_low_on_other_content(reference):
    t = _trials(reference, "5px/5deg/5pct", 1)[0]
    esm = ESM(t.template)
    good = esm.align(t.frame, t.G0)
    assert good.zncc > 0.95 and good.converged
    other = natural_image(640, 480, seed=99)
    bad = esm.align(other, t.G0)
    assert bad.zncc < 0.8  # it may distort to fit noise, but never matches well


def test_partly_outside_image_still_tracks_visible_part(reference):
    """Template 30 % out of the left image border: the visible part keeps it locked."""
    tsize = 100
    T = reference[150:250, 200:300]
    true_corners = template_corners(tsize, tsize) + (-30.0, 180.0)
    G_true = homography_from_corners(template_corners(tsize, tsize), true_corners)
    frame = np.full((480, 640), 128, np.uint8)
    # frame = reference warped so the template lands at x in [-30, 69]
    H_ref = G_true @ np.linalg.inv(translation(200, 150))
    frame = cv2.warpPerspective(reference, H_ref, (640, 480), flags=cv2.INTER_LINEAR)
    G0 = translation(2.5, -3.0) @ G_true
    r = ESM(T).align(frame, G0)
    assert 0.6 < r.visible_fraction < 0.8
    assert bench.corner_error(r.G, G_true, tsize) < 0.2


def test_iteration_budget_is_respected(reference):
    t = _trials(reference, "30px/30deg/10pct", 1)[0]
    r = ESM(t.template, max_iterations=5).align(t.frame, t.G0)
    assert r.iterations <= 5


def test_benchmark_reports_the_issue_json_shape(tmp_path):
    out = tmp_path / "bench.json"
    rc = bench.main(["--trials", "3", "--sizes", "100", "--levels", "5px/5deg/5pct", "sigma4px+photo",
                     "--repeat", "1", "--json", str(out)])
    assert rc in (0, 1)
    data = json.loads(out.read_text())
    assert [lv["level"] for lv in data["levels"]] == ["5px/5deg/5pct", "sigma4px+photo"]
    for lv in data["levels"]:
        assert lv["template_px"] == 100
        for method in ("esm", "ecc") + (("ecc_multiscale",) if data["ecc_multiscale_available"] else ()):
            for key in ("convergence_rate", "median_corner_error_px", "median_iterations", "median_time_ms"):
                assert key in lv[method]
        assert lv["esm"]["convergence_rate"] == 1.0
        assert math.isfinite(lv["esm"]["median_time_ms"])
