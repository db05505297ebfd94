"""Closed loop on real pixels: the course's `general` case, a textured target rendered every
iteration (vsd.sim_drivers.render), tracked by the "esm" adapter, pose by IPPE, and the
2-1/2-D law driving the camera (vsd.sim.closed_loop.simulate)."""

from __future__ import annotations

import pytest

from vsd.sim.cases import builtin_case
from vsd.sim.closed_loop import simulate
from vsd.sim.render import TrackedCamera


@pytest.mark.timeout(90)
@pytest.mark.parametrize("law, start_known", [("2.5d", False), ("pbvs-object", True)])
def test_esm_closes_the_loop_on_the_general_case(law, start_known):
    """start_known=False: the first view (about 60 deg oblique) is found by the tracker's own
    view-simulated ORB acquisition; True: the start pose is given as roi_px."""
    case = builtin_case("general")
    cam = TrackedCamera(case, start_known=start_known)
    res = simulate(case, law, measurer=cam)
    assert res.converged, f"{law}: {res.stop_reason} after {res.iterations} iterations"
    assert cam.lost == 0
    assert res.final_feature_error_px < 1.0
    assert cam.max_point_error_px < 0.2  # tracking error along the whole trajectory


@pytest.mark.timeout(90)
def test_cli_sim_render_with_esm_converges_on_general(tmp_path):
    """The issue's closed-loop check through the command line itself."""
    import json

    from vsd.cli.main import main

    out = tmp_path / "run.json"
    assert main(["sim", "--law", "2.5d", "--case", "general", "--render", "--tracker", "esm",
                 "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["converged"] and doc["final_feature_error_px"] < 1.0
