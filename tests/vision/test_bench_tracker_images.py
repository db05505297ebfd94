"""`vsd bench tracker --images`: the real-photograph benchmark's protocol and bookkeeping (on a
folder of generated images: the builtin set needs the optional scikit-image extra)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from vsd.bench import tracker, tracker_images as ti
from vsd.sim_drivers.textures import natural_image


def test_trial_displaces_the_corners_by_the_level_rms_with_a_projective_part():
    rng = np.random.default_rng(0)
    ref = natural_image(640, 480, seed=2)
    c = np.array([[0, 0], [99, 0], [99, 99], [0, 99]], float)
    for level in (5.0, 20.0, 30.0):
        t = ti.make_trial(rng, ref, level, photo=True)
        d = cv2.perspectiveTransform(c[None], t.G_true)[0] - cv2.perspectiveTransform(c[None], t.G0)[0]
        assert math.sqrt(np.mean(np.sum(d * d, axis=1))) == pytest.approx(level, rel=1e-6)
        assert abs(t.G_true[2, 0]) + abs(t.G_true[2, 1]) > 0  # not an affine map
        assert t.frame.min() == 0 or t.frame.max() == 255 or t.frame.std() > 0  # noise and clipping applied


def test_summary_counts_false_accepts_as_accepted_and_over_2px():
    s = ti._summary({"err": [0.1, 1.5, 2.5, 30.0, 0.2], "acc": [True, True, True, False, False],
                     "acc0": [True, True, True, True, False], "cpu": [0.001] * 5})
    assert (s["converged"], s["accepted"], s["false_accepts"], s["missed"]) == (2, 3, 1, 1)
    assert s["false_accepts_zncc_gate"] == 2


@pytest.mark.timeout(240)
def test_run_on_a_folder_reports_every_method_per_image(tmp_path, capsys):
    for i in range(2):
        cv2.imwrite(str(tmp_path / f"img{i}.png"), natural_image(512, 400, seed=10 + i))
    res = ti.run(str(tmp_path), trials=3, repeat=1, levels_px=(5.0,), sequences=False)
    assert [r["image"] for r in res["rows"]] == ["img0.png"] * 2 + ["img1.png"] * 2 + ["procedural"] * 2
    for r in res["rows"]:
        for m in res["methods"]:
            assert r[m]["n"] == 3 and len(r[m]["cpu_ms"]) == 3
        assert r["esm"]["converged"] == 3  # 5 px on textured images
    assert {e["level"] for e in res["pooled"]} == {"5px clean", "5px+photo", "5px"}
    assert "esm_cpu_at_most_0.3x_best_ecc" in res["targets"]
    assert "pooled over the photographs" in ti.format_table(res)


def test_cli_refuses_a_missing_folder(tmp_path, capsys):
    assert tracker.main(["--images", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err.strip()
    assert "not a directory" in err and "\n" not in err


@pytest.mark.timeout(120)
def test_sequences_track_frame_to_frame_without_loss():
    seqs = ti.run_sequences([("natural", natural_image(640, 480, seed=3))], n_frames=25)
    (q,) = seqs
    assert q["median_motion_px"] == pytest.approx(8.0, abs=1.0)
    assert (q["lost"], q["wrong"], q["permanent_loss"], q["refused"]) == (0, 0, False, "")
