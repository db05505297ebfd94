"""IC-LK under partial visibility: the template is normalised over the visible pixels, so the
reported ZNCC is the true one (before, only its mean was: a perfect fit scored well below 1)."""

from __future__ import annotations

import numpy as np

from vsd.sim_drivers.textures import natural_image
from vsd.vision.esm import zncc
from vsd.vision.lk import InverseCompositionalLK
from vsd.vision.warp import translation


def test_partially_visible_template_scores_its_true_zncc():
    big = natural_image(400, 300, seed=3).astype(np.float32)
    big[:, :135] = np.clip((big[:, :135] - 128) * 2.5 + 128, 0, 255)  # the hidden part: high contrast
    big[:, 135:] = (big[:, 135:] - 128) * 0.4 + 100                 # the visible part: low
    big = big.astype(np.uint8)
    template = big[100:200, 100:200].copy()
    # the left 35 px of the template hang outside the frame; the visible part differs in
    # statistics from the whole template (its own mean and standard deviation); before, this
    # lost the track (395 px) with a ZNCC of 0.59
    frame = np.ascontiguousarray(big[:, 135:])
    G_true = translation(-35.0, 100.0)
    lk = InverseCompositionalLK(template, max_iterations=30)
    r = lk.align(frame, G_true, restarts=False)
    assert 0.5 < r.visible_fraction < 0.8
    assert np.abs(r.corners_px - (np.array([[0, 0], [99, 0], [99, 99], [0, 99]]) + (-35, 100))).max() < 0.3
    assert r.zncc > 0.99, r.zncc
    # and a wrong place scores what the direct ZNCC of the visible pixels says
    visible = template[:, 35:]
    assert abs(r.zncc - zncc(visible, frame[100:200, 0:65])) < 0.02
