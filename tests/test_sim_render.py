"""`vsd sim --render`: the rendered camera and the daemon's dot tracker in the offline loop."""

import json

import numpy as np
import pytest

from vsd.sim.cases import builtin_case, load_case_file
from vsd.sim.closed_loop import IdealCamera, simulate
from vsd.sim.render import RenderedCamera, target_frame
from tests.test_sim_cases import CASES, run_cli


def test_rendered_measurement_matches_the_ideal_projection():
    case = builtin_case("general")
    rendered = RenderedCamera(case).measure(case.w_T_c0, 0)
    ideal = IdealCamera(case).measure(case.w_T_c0, 0)
    assert rendered is not None
    assert np.abs(rendered.uv - ideal.uv).max() < 0.3          # tracked dots, px
    assert np.abs(rendered.Z - ideal.Z).max() < 0.01           # PnP depths, m
    assert np.allclose(rendered.c_T_o, ideal.c_T_o, atol=5e-3)  # pose in the laws' frame (o = w)


@pytest.mark.parametrize("case_name, law", [("general", "ibvs"), ("symmetric", "pbvs")])
def test_rendered_loop_converges_like_the_ideal_one(case_name, law):
    case = builtin_case(case_name)
    r = simulate(case, law, measurer=RenderedCamera(case))
    ideal = simulate(case, law)
    assert r.converged
    assert abs(r.iterations - ideal.iterations) <= 3


def test_rendered_loop_reports_a_lost_target():
    """PBVS lets the target leave the image on the general case (the course's warning);
    with a real tracker that ends the run."""
    case = builtin_case("general")
    r = simulate(case, "pbvs", measurer=RenderedCamera(case))
    assert r.stop_reason == "target-lost" and not r.converged


def test_cli_render_on_a_case_file(tmp_path):
    j = tmp_path / "r.json"
    assert run_cli(["--law", "ibvs", "--case-file", str(CASES / "desk-dots.toml"), "--render",
                    "--json", str(j)]) == 0
    assert json.loads(j.read_text())["converged"]


def test_render_needs_a_planar_target():
    with pytest.raises(ValueError, match="coplanar"):
        target_frame(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]]))
