"""IBVS depth without a model (issue 14): the inverse depth of each point from the camera's own
motion, and the closed loop with estimated, true and constant depth."""

from __future__ import annotations

import numpy as np
import pytest

from vsd.control.depth import DepthEstimator, inverse_depths_from_motion
from vsd.geometry.se3 import rot_from_thetau
from vsd.sim.cases import builtin_case
from vsd.sim.closed_loop import simulate


def observe(X_c: np.ndarray, v_c: np.ndarray, dt: float):
    """Normalised coordinates of the points X_c (camera frame) before and after the camera holds
    the twist v_c for dt as the sim does (centre moves by v dt, then turns by w dt)."""
    R = rot_from_thetau(v_c[3:] * dt)
    X_after = (X_c - v_c[:3] * dt) @ R  # R^T (X - v dt), row-wise
    return X_c[:, :2] / X_c[:, 2:], X_after[:, :2] / X_after[:, 2:]


def test_inverse_depth_from_a_small_motion_is_the_true_one():
    rng = np.random.default_rng(0)
    X = np.column_stack([rng.uniform(-0.3, 0.3, (12, 2)), rng.uniform(0.5, 2.0, 12)])
    v = np.array([0.05, -0.03, 0.02, 0.1, -0.05, 0.08])
    xy0, xy1 = observe(X, v, 1e-3)
    inv_Z, ok = inverse_depths_from_motion(xy0, xy1, v, 1e-3)
    assert ok.all()
    assert np.abs(1.0 / inv_Z - X[:, 2]).max() / X[:, 2].min() < 1e-3


def test_a_pure_rotation_carries_no_depth_and_keeps_the_previous_estimate():
    X = np.array([[0.1, 0.0, 1.0], [-0.1, 0.1, 2.0], [0.0, -0.1, 1.5], [0.2, 0.2, 1.2]])
    v = np.array([0.0, 0.0, 0.0, 0.2, 0.1, 0.0])
    xy0, xy1 = observe(X, v, 0.01)
    _, ok = inverse_depths_from_motion(xy0, xy1, v, 0.01)
    assert not ok.any()
    est = DepthEstimator(np.full(4, 3.0))
    est.update(xy0, None, 0.01)
    assert np.array_equal(est.update(xy1, v, 0.01), np.full(4, 3.0)) and est.updates == 0


def test_ibvs_with_estimated_depth_converges_like_true_depth_and_finds_the_depths():
    case = builtin_case("general")
    true = simulate(case, "ibvs")
    est = simulate(case, "ibvs", depth="estimate")
    assert true.converged and est.converged
    assert est.iterations <= 1.1 * true.iterations, (est.iterations, true.iterations)
    # at the goal every point is 1.5 m in front of the camera (the course's T0c_x)
    assert np.abs(np.array(est.depth_estimates[-1]) - 1.5).max() < 0.015
    assert est.to_json()["depth"] == "estimate"


def test_constant_depth_is_the_goals_and_differs_from_true_depth():
    case = builtin_case("general")
    const = simulate(case, "ibvs", depth="constant")
    true = simulate(case, "ibvs")
    assert const.command[0] != true.command[0]
    with pytest.raises(ValueError, match="depth must be"):
        simulate(case, "ibvs", depth="guess")


def test_vsd_sim_takes_depth_and_refuses_a_bad_smoothing(capsys):
    from vsd.cli.main import main

    assert main(["sim", "--law", "ibvs", "--case", "general", "--depth", "estimate"]) == 0
    assert "converged" in capsys.readouterr().out
    assert main(["sim", "--law", "ibvs", "--case", "general", "--depth", "estimate", "--depth-smoothing", "1"]) == 2
    assert "--depth-smoothing must be in [0, 1)" in capsys.readouterr().err
    assert main(["sim", "--law", "ibvs", "--case", "general", "--depth-smoothing", "0.5"]) == 2
