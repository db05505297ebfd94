"""Teach by showing on an unknown planar scene (issue 14): the goal is the reference image; the
homography to the current view, decomposed and disambiguated, drives the model-free 2 1/2 D,
Deguchi and PBVS laws with a wrong guess of the plane's distance (1.5x), from 20 random starts
within 30 deg / 20 cm of the goal, with 0.5 px noise on 44 matched points (8 starts per law
here; benchmarks/teach_by_showing.py reports 20)."""

from __future__ import annotations

import numpy as np
import pytest

from vsd.sim.cases import builtin_case
from vsd.sim.closed_loop import simulate
from vsd.sim.teach import MODEL_FREE_LAWS, HomographyCamera, reference_goal, study

pytestmark = pytest.mark.timeout(120)


@pytest.mark.parametrize("law", MODEL_FREE_LAWS)
def test_model_free_laws_converge_from_random_starts_with_a_wrong_distance_guess(law):
    # 8 starts here (suite time); benchmarks/teach_by_showing.py runs 20 (measured: 20 of 20)
    r = study(builtin_case("general"), law, starts=8, seed=0, texture_points=40, noise_px=0.5)
    assert r.converged >= 7, r.failures
    assert r.steps_max is not None and r.steps_max < 600


def test_the_goal_uses_no_model_and_the_disambiguation_stays_consistent():
    case = builtin_case("general")
    goal = reference_goal(case, 2.0)
    assert np.array_equal(goal.cd_T_o, np.eye(4)) and np.all(goal.Z == 2.0)
    camera = HomographyCamera(case, 2.0, texture_points=20, noise_px=0.0)
    r = simulate(case, "2.5d", measurer=camera, goal=goal)
    assert r.converged
    # the chosen normal never flips: consecutive normals stay within a few degrees (until the
    # goal, where a pure rotation leaves it undetermined and the previous one is kept)
    normals = np.array(camera.chosen_normals)
    cosines = np.einsum("ij,ij->i", normals[1:], normals[:-1])
    assert cosines.min() > np.cos(np.radians(10.0)), cosines.min()
    # the plane faces the reference camera: the true normal in c* is the desired camera's view
    # of the target plane (y = 0 in the world, seen along world +y)
    n_true = case.w_T_cd[:3, :3].T @ np.array([0.0, 1.0, 0.0])
    assert normals[0] @ n_true > np.cos(np.radians(2.0))


@pytest.mark.parametrize("law", MODEL_FREE_LAWS)
def test_model_free_laws_converge_on_a_non_planar_box_through_the_essential_matrix(law):
    """The box (points on three faces, no model): E by OpenCV's five-point RANSAC (and the
    eight-point refinement as a candidate), the motion by cheirality, the scale from one depth
    known at the reference; 0.3 px noise (measured: 20 of 20 for each law at 0, 0.3 and 0.5 px)."""
    from vsd.sim.teach import essential_study

    r = essential_study(builtin_case("general"), law, starts=8, seed=0, noise_px=0.3)
    assert r.converged >= 7, r.failures


def test_the_box_is_not_planar():
    from vsd.sim.teach import box_case
    from vsd.vision.pose import is_planar

    assert not is_planar(box_case(builtin_case("general")).points_w, tol_m=1e-3)
