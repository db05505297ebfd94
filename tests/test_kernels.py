"""The compiled kernels (vsd.control.kernels) against their numpy references on random
inputs: every law, the pseudo-inverse, the interaction matrix and theta-u give the same
result to 1e-12 (relative to the size of the reference's result, floor 1), the same rank,
and refuse the same inputs.

Least squares itself is sensitive to rounding as ``eps cond^2`` (the residual term): two
correct solvers of an (8,6) problem with condition 300 may differ by 1e-11.  So the bound is
``max(1e-12, 2 eps cond^2)`` with cond the reference's reported condition; measured here the
differences stay below 1.7e-16 cond^2, and below 1e-12 for every condition under ~75 (the
course cases: 6 to 105)."""

import numpy as np
import pytest

from vsd.control import laws as ref
from vsd.control import pinv as ref_pinv
from vsd.control.interaction import point_interaction_matrix
from vsd.control.kernels import geometry as kgeo
from vsd.control.kernels import linalg as klin
from vsd.control.kernels.laws import LAWS as COMPILED
from vsd.geometry.camera import transform_points
from vsd.geometry.se3 import hom, rot_from_thetau, thetau_from_rot
from vsd.sim.cases import builtin_case
from vsd.sim.closed_loop import IdealCamera, goal_for

TOL = 1e-12


EPS = np.finfo(float).eps


def close(a, b, cond: float = 1.0) -> bool:
    a, b = np.asarray(a, float), np.asarray(b, float)
    tol = max(TOL, 2.0 * EPS * cond * cond) if np.isfinite(cond) else TOL
    return a.shape == b.shape and float(np.max(np.abs(a - b), initial=0.0)) <= tol * max(
        1.0, float(np.max(np.abs(b), initial=0.0)))


def random_pose(rng, depth=(0.4, 1.5), angle=1.2):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    R = rot_from_thetau(axis * rng.uniform(0.0, angle))
    t = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(*depth)])
    return hom(R, t)


def random_points(rng, n):
    pts = np.zeros((n, 3))
    pts[:4, :2] = [[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]]
    pts[4:, :2] = rng.uniform(-0.1, 0.1, size=(n - 4, 2))
    pts[:, 2] = rng.uniform(-0.02, 0.02, size=n)
    return pts


def features_goal(rng, n):
    o_p = random_points(rng, n)
    cd_T_o = random_pose(rng, angle=0.3)
    c_T_o = random_pose(rng)
    p = transform_points(c_T_o, o_p)
    pd = transform_points(cd_T_o, o_p)
    J = rng.normal(size=(6, 2))
    goal = ref.Goal(xy=pd[:, :2] / pd[:, 2:], Z=pd[:, 2].copy(), cd_T_o=cd_T_o)
    feats = ref.Features(xy=p[:, :2] / p[:, 2:], Z=p[:, 2].copy(), c_T_o=c_T_o, c_J_q=J)
    return feats, goal


def same_output(name, feats, goal, gain, rcond=ref_pinv.RCOND):
    try:
        r = ref.LAWS[name](feats, goal, gain, rcond)
    except ref.LawInputError as exc:
        with pytest.raises(ref.LawInputError):
            COMPILED[name](feats, goal, gain, rcond)
        return str(exc)
    c = COMPILED[name](feats, goal, gain, rcond)
    cond = r.info.get("cond", 1.0)
    assert c.rank == r.rank, name
    assert close(c.v_c, r.v_c, cond), (name, c.v_c, r.v_c)
    assert close(c.error, r.error), name
    assert (c.qdot is None) == (r.qdot is None), name
    if r.qdot is not None:
        assert close(c.qdot, r.qdot, cond), name
    assert set(c.info) == set(r.info), name
    for k, v in r.info.items():
        assert abs(c.info[k] - v) <= 1e-9 * max(1.0, abs(v)), (name, k)
    return None


@pytest.mark.parametrize("name", list(ref.LAWS))
def test_every_law_matches_numpy_on_random_inputs(name):
    rng = np.random.default_rng(11)
    for _ in range(300):
        feats, goal = features_goal(rng, int(rng.integers(4, 9)))
        same_output(name, feats, goal, float(rng.uniform(0.1, 5.0)))


@pytest.mark.parametrize("name", list(ref.LAWS))
def test_every_law_matches_numpy_on_the_course_cases(name):
    J = np.zeros((6, 2))
    J[4, 0] = J[3, 1] = 1.0
    for case_name in ("general", "symmetric"):
        case = builtin_case(case_name)
        m = IdealCamera(case).measure(case.w_T_c0, 0)
        goal = goal_for(case)
        same_output(name, ref.Features(m.xy, m.Z, m.c_T_o, J), goal, 1.0)
        same_output(name, ref.Features(m.xy, m.Z, m.c_T_o, J), goal, 1.0, rcond=1e-18)


@pytest.mark.parametrize("name", list(ref.LAWS))
def test_refuses_what_the_reference_refuses(name):
    rng = np.random.default_rng(3)
    feats, goal = features_goal(rng, 4)
    bad_depth = ref.Features(feats.xy, np.array([0.5, -0.1, 0.5, 0.5]), feats.c_T_o, feats.c_J_q)
    no_pose = ref.Features(feats.xy, feats.Z, None, None)
    too_few = ref.Features(feats.xy[:3], feats.Z[:3], feats.c_T_o, feats.c_J_q)
    nan_depth = ref.Features(feats.xy, np.array([0.5, np.nan, 0.5, 0.5]), feats.c_T_o, feats.c_J_q)
    goal_no_pose = ref.Goal(goal.xy, goal.Z, None)
    refused = [same_output(name, f, g, 1.0) for f, g in
               [(bad_depth, goal), (no_pose, goal), (too_few, goal), (nan_depth, goal), (feats, goal_no_pose)]]
    assert any(r is not None for r in refused)


def random_matrix(rng, m, n, rank=None):
    A = rng.normal(size=(m, n)) * rng.uniform(0.1, 10.0)
    if rank is not None:
        U, s, Vt = np.linalg.svd(A, full_matrices=False)
        s[rank:] = 0.0
        A = (U * s) @ Vt
    return A


@pytest.mark.parametrize("shape", [(8, 6), (6, 6), (16, 6), (8, 4), (8, 3), (8, 2), (6, 2), (2, 6)])
def test_solve_pinv_and_pinv_rank_match_numpy(shape):
    rng = np.random.default_rng(shape[0] * 10 + shape[1])
    m, n = shape
    for trial in range(200):
        rank = None if trial % 3 else int(rng.integers(1, min(m, n) + 1))
        A = random_matrix(rng, m, n, rank)
        b = rng.normal(size=m)
        x_ref, r_ref, c_ref = ref_pinv.solve_pinv(A, b)
        x = np.zeros(n)
        r, c = klin.solve_pinv(A, b, ref_pinv.RCOND, x)
        assert r == r_ref
        assert close(x, x_ref, c_ref), (trial, x, x_ref)
        assert abs(c - c_ref) <= 1e-6 * c_ref
        P_ref, r2_ref, _ = ref_pinv.pinv_rank(A)
        P, r2, _ = klin.pinv_rank(A, ref_pinv.RCOND)
        assert r2 == r2_ref
        assert close(P, P_ref, c_ref)


def test_pinv_of_a_zero_or_non_finite_matrix():
    x = np.ones(6)
    assert klin.solve_pinv(np.zeros((8, 6)), np.ones(8), ref_pinv.RCOND, x) == (0, np.inf)
    assert not np.any(x)
    A = np.ones((8, 6))
    A[3, 2] = np.nan
    assert klin.solve_pinv(A, np.ones(8), ref_pinv.RCOND, x)[0] == -1


def test_interaction_matrix_and_thetau_match_numpy():
    rng = np.random.default_rng(5)
    for _ in range(200):
        n = int(rng.integers(1, 12))
        xy = rng.uniform(-1, 1, size=(n, 2))
        Z = rng.uniform(0.1, 3, size=n)
        assert np.array_equal(kgeo.point_interaction_matrix(xy, Z), point_interaction_matrix(xy, Z))
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        for theta in (rng.uniform(0, np.pi), np.pi - 1e-9, 1e-10, np.pi):
            R = rot_from_thetau(axis * theta)
            assert close(kgeo.thetau_from_rot(R), thetau_from_rot(R))
