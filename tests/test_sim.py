"""The course's experiments in closed loop: what each law does on the general and the
symmetric case (the behaviours the course shows), straight-line PBVS, exponential decay."""

import dataclasses
import math

import numpy as np
import pytest

from vsd.geometry.se3 import hom, rot_from_thetau
from vsd.sim.cases import builtin_case
from vsd.sim.closed_loop import simulate


@pytest.fixture(scope="module")
def general():
    return builtin_case("general")


@pytest.fixture(scope="module")
def symmetric():
    return builtin_case("symmetric")


def start_distance(case):
    return float(np.linalg.norm(case.w_T_c0[:3, 3] - case.points_w.mean(axis=0)))


# --- symmetric case (180 deg about the optical axis) ----------------------------------------

def test_symmetric_ibvs_retreats_along_the_optical_axis_without_rotating(symmetric):
    r = simulate(symmetric, "ibvs")
    assert not r.converged and r.stop_reason == "diverged"
    assert r.max_camera_distance_m > 10 * start_distance(symmetric)
    R0 = np.array(r.camera_axes[0])
    for R in r.camera_axes:
        assert np.allclose(np.array(R), R0, atol=1e-9)  # no rotation at all
    P = np.array(r.camera_positions)
    axis = R0[:, 2]
    off_axis = (P - P[0]) - np.outer((P - P[0]) @ axis, axis)
    assert np.abs(off_axis).max() < 1e-9
    assert np.all(np.diff((P - P[0]) @ axis) < 0)  # backwards, every iteration


def test_symmetric_ibvs_desired_drives_through_the_target_plane(symmetric):
    r = simulate(symmetric, "ibvs-desired")
    assert not r.converged and r.stop_reason == "crossed-target-plane"
    assert r.min_point_depth_m <= 0.0
    P = np.array(r.camera_positions)
    d = np.linalg.norm(P - symmetric.points_w.mean(axis=0), axis=1)
    assert np.all(np.diff(d) < 0)  # straight towards the target


def test_symmetric_ibvs_mean_stalls_at_rank_4_even_with_a_tiny_threshold(symmetric):
    for rcond in (1e-6, 1e-15):
        r = simulate(symmetric, "ibvs-mean", rcond=rcond)
        assert r.stop_reason == "stalled" and not r.converged
        assert r.rank[-1] == 4
        assert np.allclose(r.camera_positions[-1], r.camera_positions[0])


@pytest.mark.parametrize("law", ["pbvs", "pbvs-object", "2.5d", "partitioned"])
def test_symmetric_pose_based_and_hybrid_laws_converge(symmetric, law):
    r = simulate(symmetric, law)
    assert r.converged, (law, r.stop_reason, r.final_feature_error_px)
    assert r.final_feature_error_px <= 1.0


def test_symmetric_deguchi_sits_on_a_saddle_at_exactly_180_deg_and_converges_off_it(symmetric):
    """At exactly 180 deg Deguchi's translation error is 0 (same camera centre) and the image
    error is orthogonal to the range of J_w: zero command.  A 0.001 deg offset suffices to
    leave the saddle, and it then converges."""
    r = simulate(symmetric, "deguchi")
    assert r.stop_reason == "stalled" and r.rank[-1] == 3
    R = symmetric.w_T_cd[:3, :3] @ rot_from_thetau(np.array([0, 0, math.radians(179.999)]))
    near = dataclasses.replace(symmetric, w_T_c0=hom(R, symmetric.w_T_cd[:3, 3]))
    r = simulate(near, "deguchi", max_iterations=800)
    assert r.converged
    assert r.max_camera_distance_m < 1.01 * start_distance(symmetric)


# --- general case ---------------------------------------------------------------------------

CONVERGING_GENERAL = ["ibvs", "ibvs-mean", "pbvs", "pbvs-object", "2.5d", "deguchi", "partitioned"]


@pytest.mark.parametrize("law", CONVERGING_GENERAL)
def test_general_case_converges_with_exponential_decay_at_rate_gain(general, law):
    for gain in (0.6, 1.2):
        r = simulate(general, law, gain=gain, max_iterations=1500, tolerance_px=0.01)
        assert r.converged, (law, gain, r.stop_reason)
        assert r.min_point_depth_m > 0.5
        # near the goal (from 1 px down to 0.01 px), log(error) is a line of slope -gain
        err = np.array(r.feature_error_px)
        tail = err[np.argmax(err < 1.0):]
        assert tail.size > 10
        t = np.arange(tail.size) * r.dt
        p = np.polyfit(t, np.log(tail), 1)
        assert np.abs(np.polyval(p, t) - np.log(tail)).max() < 0.05  # exponential
        expected = -math.log(1.0 - gain * r.dt) / r.dt  # the exact per-step factor 1 - gain dt
        assert p[0] == pytest.approx(-expected, rel=0.05), (law, gain, p[0])


def test_general_ibvs_desired_retreats_then_goes_through_the_target_plane(general):
    """What the fixed-gain law does on the course's general case: the error grows, the camera
    first moves away (to ~2.6x its start distance) and then into the target plane."""
    r = simulate(general, "ibvs-desired")
    assert not r.converged
    assert r.stop_reason == "crossed-target-plane"
    assert r.max_camera_distance_m > 2.0 * start_distance(general)
    assert max(r.feature_error_px[:-1]) > 3 * r.feature_error_px[0]


def test_pbvs_moves_the_camera_centre_on_a_straight_line(general):
    r = simulate(general, "pbvs")
    assert r.converged
    P = np.array(r.camera_positions)
    goal = general.w_T_cd[:3, 3]
    u = (goal - P[0]) / np.linalg.norm(goal - P[0])
    off = (P - P[0]) - np.outer((P - P[0]) @ u, u)
    assert np.abs(off).max() < 1e-9
    s = (P - P[0]) @ u
    assert np.all(np.diff(s) > 0)  # monotone along the line, no overshoot
    assert r.points_left_image  # and the course's warning: PBVS does not care about the image


def test_ptu_law_centres_what_a_pan_tilt_head_can(general):
    """A pan-tilt head cannot translate: it stops at the least-squares optimum (stall)."""
    r = simulate(general, "ptu", max_iterations=600)
    assert r.stop_reason == "stalled" and r.rank[-1] == 2
    P = np.array(r.camera_positions)
    assert np.allclose(P, P[0])  # never moves the camera centre
    uv = np.array(r.image_points)
    goal_centroid = general.desired_uv.mean(axis=0)
    off = np.linalg.norm(uv.mean(axis=1) - goal_centroid, axis=1)
    assert off[-1] < 0.1 * off[0]  # the image centroid is brought to the goal's
    assert len(r.qdot[0]) == 2
