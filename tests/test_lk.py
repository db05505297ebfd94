"""Inverse-compositional Lucas-Kanade baseline, against ESM on the same trials."""

from __future__ import annotations

import numpy as np
import pytest

from vsd.bench import tracker as bench
from vsd.vision.esm import ESM
from vsd.vision.lk import InverseCompositionalLK


@pytest.fixture(scope="module")
def reference():
    return bench.reference_image(5)


def _trials(reference, name, n, seed):
    level = {lv.name: lv for lv in bench.default_levels()}[name]
    rng = np.random.default_rng(seed)
    return [bench.make_trial(rng, reference, 100, level) for _ in range(n)]


def test_ic_lk_converges_accurately_on_moderate_motion(reference):
    errs = [bench.corner_error(InverseCompositionalLK(t.template).align(t.frame, t.G0).G, t.G_true, 100)
            for t in _trials(reference, "10px/10deg/5pct+photo", 10, 1)]
    assert max(errs) < 0.05


def test_esm_basin_is_at_least_as_wide_as_ic_lk(reference):
    """The course's point: same warps, same pyramid -- the second-order ESM step converges
    at least as often as the first-order inverse-compositional step on large motions."""
    esm_ok = lk_ok = 0
    esm_it, lk_it = [], []
    for t in _trials(reference, "30px/30deg/10pct", 20, 2):
        r = ESM(t.template).align(t.frame, t.G0)
        esm_ok += bench.corner_error(r.G, t.G_true, 100) < 1.0
        esm_it.append(r.iterations)
        r = InverseCompositionalLK(t.template).align(t.frame, t.G0)
        lk_ok += bench.corner_error(r.G, t.G_true, 100) < 1.0
        lk_it.append(r.iterations)
    assert esm_ok >= lk_ok
    assert esm_ok >= 14
    assert np.median(esm_it) <= np.median(lk_it)


def test_ic_lk_template_hessian_matches_its_jacobian(reference):
    t = _trials(reference, "5px/5deg/5pct", 1, 3)[0]
    lk = InverseCompositionalLK(t.template)
    L = lk.levels[0]
    J = L.moments.jacobian(L.lk_g[0], L.lk_g[1], L.centre)
    np.testing.assert_allclose(L.lk_H, J.T @ J, rtol=0, atol=1e-5 * np.abs(J.T @ J).max())
