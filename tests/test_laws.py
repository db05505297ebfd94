"""The control laws one evaluation at a time: the decay they impose, their failure modes."""

import math

import numpy as np
import pytest

from vsd.control.interaction import point_interaction_matrix
from vsd.control.laws import (CAMERA_LAWS, LAWS, Features, Goal, LawInputError, get_law)
from vsd.control.pinv import pinv_rank, solve_pinv
from vsd.geometry.camera import transform_points
from vsd.geometry.se3 import hom, inv, rot_from_thetau, thetau_from_rot
from vsd.sim.cases import builtin_case
from vsd.sim.closed_loop import IdealCamera, goal_for

ISSUE_LAWS = ["ibvs", "ibvs-desired", "ibvs-mean", "pbvs", "pbvs-object", "2.5d", "deguchi",
              "partitioned", "ptu"]


def features_at(case, w_T_c, c_J_q=None):
    m = IdealCamera(case).measure(w_T_c, 0)
    return Features(xy=m.xy, Z=m.Z, c_T_o=m.c_T_o, c_J_q=c_J_q)


def move(w_T_c, v, h):
    """The simulator's speedL hold of twist v for h seconds."""
    T = w_T_c.copy()
    T[:3, 3] += (T[:3, :3] @ v[:3]) * h
    T[:3, :3] = T[:3, :3] @ rot_from_thetau(v[3:] * h)
    return T


def test_registry_has_every_law_of_the_issue():
    assert sorted(LAWS) == sorted(ISSUE_LAWS)
    for name in ISSUE_LAWS:
        assert get_law(name) is LAWS[name]
    with pytest.raises(KeyError, match="known: 2.5d, deguchi"):
        get_law("nope")


# Relative size of the residual of e_dot = -lambda e at a small offset from the goal: the
# point laws are exact to first order, the partitioned law decouples v_z and w_z through the
# area and one segment, which matches the point error only approximately.
DECAY_TOLERANCE = {"partitioned": 0.1}


@pytest.mark.parametrize("name", CAMERA_LAWS)
def test_near_the_goal_each_law_makes_its_error_decay_at_rate_gain(name):
    case = builtin_case("general")
    goal = goal_for(case)
    law = get_law(name)
    rng = np.random.default_rng(3)
    gain = 0.7
    for _ in range(5):
        offset = hom(rot_from_thetau(rng.normal(0, 0.003, 3)), rng.normal(0, 0.003, 3))
        w_T_c = case.w_T_cd @ offset
        out = law(features_at(case, w_T_c), goal, gain)
        h = 1e-5
        out2 = law(features_at(case, move(w_T_c, out.v_c, h)), goal, gain)
        e_dot = (out2.error - out.error) / h
        residual = np.linalg.norm(e_dot + gain * out.error) / (gain * np.linalg.norm(out.error))
        assert residual < DECAY_TOLERANCE.get(name, 0.02), (name, residual)


def test_pbvs_object_sign_is_the_one_that_inverts_the_jacobian():
    """The slide's expression would make the translation error grow; ours shrinks it."""
    case = builtin_case("general")
    goal = goal_for(case)
    w_T_c = case.w_T_cd @ hom(rot_from_thetau(np.array([0.1, -0.2, 0.3])), [0.2, -0.1, 0.3])
    f = features_at(case, w_T_c)
    out = get_law("pbvs-object")(f, goal, 1.0)
    t_o, t_star = f.c_T_o[:3, 3], goal.cd_T_o[:3, 3]
    tu = thetau_from_rot(goal.cd_T_o[:3, :3] @ f.c_T_o[:3, :3].T)
    assert np.allclose(out.v_c[:3], (t_o - t_star) - np.cross(t_o, tu))
    assert np.allclose(out.v_c[3:], -tu)


def test_pbvs_commands_the_straight_line_to_the_goal():
    case = builtin_case("general")
    goal = goal_for(case)
    f = features_at(case, case.w_T_c0)
    out = get_law("pbvs")(f, goal, 2.0)
    v_w = case.w_T_c0[:3, :3] @ out.v_c[:3]  # camera velocity in the world
    to_goal = case.w_T_cd[:3, 3] - case.w_T_c0[:3, 3]
    assert np.allclose(v_w, 2.0 * to_goal, atol=1e-4)  # course's T0c_0 is given to 5 digits


def test_symmetric_case_singularities():
    case = builtin_case("symmetric")
    goal = goal_for(case)
    f = features_at(case, case.w_T_c0)
    # ibvs: a pure retreat along the optical axis
    v = get_law("ibvs")(f, goal, 1.0).v_c
    assert v[2] < -0.1 and np.allclose(np.delete(v, 2), 0.0, atol=1e-12)
    # ibvs-desired: a pure advance
    v = get_law("ibvs-desired")(f, goal, 1.0).v_c
    assert v[2] > 0.1 and np.allclose(np.delete(v, 2), 0.0, atol=1e-12)
    # ibvs-mean: the v_z and w_z columns cancel: rank 4, and the error is orthogonal to the
    # rest, whatever the threshold
    L_mean = 0.5 * (point_interaction_matrix(f.xy, f.Z) + goal.L)
    assert np.allclose(L_mean[:, [2, 5]], 0.0)
    for rcond in (1e-6, 1e-15):
        out = get_law("ibvs-mean")(f, goal, 1.0, rcond=rcond)
        assert out.rank == 4
        assert np.linalg.norm(out.v_c) < 1e-12


def test_laws_reject_inputs_they_cannot_use():
    case = builtin_case("general")
    goal = goal_for(case)
    f = features_at(case, case.w_T_c0)
    no_pose = Features(xy=f.xy, Z=f.Z)
    for name in ("pbvs", "pbvs-object", "2.5d", "deguchi"):
        with pytest.raises(LawInputError, match="pose"):
            get_law(name)(no_pose, goal, 1.0)
    bad_depth = Features(xy=f.xy, Z=np.array([1.0, -0.1, 1.0, 1.0]), c_T_o=f.c_T_o)
    for name in ("ibvs", "ibvs-mean", "2.5d", "deguchi", "partitioned", "ptu"):
        with pytest.raises(LawInputError, match="depth"):
            get_law(name)(bad_depth, goal, 1.0)
    nan_depth = Features(xy=f.xy, Z=np.array([1.0, np.nan, 1.0, 1.0]), c_T_o=f.c_T_o)
    with pytest.raises(LawInputError):
        get_law("ibvs")(nan_depth, goal, 1.0)
    with pytest.raises(LawInputError, match="c_J_q"):
        get_law("ptu")(f, goal, 1.0)
    with pytest.raises(LawInputError, match="points"):
        get_law("ibvs")(Features(xy=f.xy[:3], Z=f.Z[:3]), goal, 1.0)
    assert issubclass(LawInputError, ValueError)


def test_ptu_law_is_joint_space_ibvs():
    case = builtin_case("general")
    goal = goal_for(case)
    w_T_c = case.w_T_cd @ hom(rot_from_thetau(np.array([0.05, -0.08, 0.02])), [0.01, 0.0, 0.02])
    f = features_at(case, w_T_c)
    # a free camera (c_J_q = I) is plain IBVS
    out = get_law("ptu")(features_at(case, w_T_c, np.eye(6)), goal, 1.3)
    assert np.allclose(out.qdot, get_law("ibvs")(f, goal, 1.3).v_c)
    # a pan-tilt head: pan about camera y, tilt about camera x; the image error it can
    # remove (a rotation offset) shrinks, and v_c = c_J_q qdot
    J = np.zeros((6, 2))
    J[4, 0] = 1.0
    J[3, 1] = 1.0
    w_T_c = case.w_T_cd @ hom(rot_from_thetau(np.array([0.05, -0.08, 0.0])), [0, 0, 0])
    out = get_law("ptu")(features_at(case, w_T_c, J), goal, 1.0)
    assert out.qdot.shape == (2,) and out.rank == 2
    assert np.allclose(out.v_c, J @ out.qdot)
    after = get_law("ptu")(features_at(case, move(w_T_c, out.v_c, 0.1), J), goal, 1.0)
    assert np.linalg.norm(after.error) < 0.95 * np.linalg.norm(out.error)


def test_pinv_threshold_and_rank():
    rng = np.random.default_rng(0)
    U, _ = np.linalg.qr(rng.standard_normal((8, 8)))
    V, _ = np.linalg.qr(rng.standard_normal((6, 6)))
    s = np.array([3.0, 2.0, 1.0, 0.5, 1e-7, 1e-12])
    A = U[:, :6] * s @ V.T
    P, rank, cond = pinv_rank(A, 1e-6)
    assert rank == 4 and math.isclose(cond, 3.0 / 0.5)
    assert np.allclose(P, np.linalg.pinv(A, rcond=1e-6), atol=1e-8)
    assert pinv_rank(A, 1e-9)[1] == 5
    b = rng.standard_normal(8)
    x, rank2, _ = solve_pinv(A, b, 1e-6)
    assert rank2 == 4 and np.allclose(x, P @ b)
    assert pinv_rank(np.zeros((8, 6)))[1] == 0
