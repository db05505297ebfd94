"""The point interaction matrix against finite differences of the projection (the IBVS math)."""

import numpy as np

from vsd.control.interaction import point_interaction_matrix
from vsd.control.laws import Features, Goal, ibvs
from vsd.geometry.se3 import exp_twist


def project_xy(P):
    return P[:, :2] / P[:, 2:3]


def test_interaction_matrix_matches_finite_differences():
    rng = np.random.default_rng(0)
    P = np.column_stack([rng.uniform(-0.2, 0.2, (6, 2)), rng.uniform(0.3, 1.5, 6)])  # camera frame
    xy, Z = project_xy(P), P[:, 2]
    L = point_interaction_matrix(xy, Z)
    h = 1e-6
    for k in range(6):
        v = np.zeros(6)
        v[k] = 1.0
        # The camera moves by exp(v h): points seen from the moved camera are inv(M) P.
        M = exp_twist(v, h)
        P2 = (P - M[:3, 3]) @ M[:3, :3]  # = R^T (P - t)
        ds = (project_xy(P2) - xy).reshape(-1) / h
        np.testing.assert_allclose(ds, L[:, k], atol=1e-4)


def test_ibvs_step_reduces_the_error_like_exp_minus_lambda_t():
    rng = np.random.default_rng(1)
    P_goal = np.array([[-0.05, -0.05, 0.5], [0.05, -0.05, 0.5], [0.05, 0.05, 0.5], [-0.05, 0.05, 0.5]])
    goal = Goal(xy=project_xy(P_goal), Z=P_goal[:, 2])
    # A small offset from the goal: one Euler step of dt with gain lambda scales e by (1 - lambda dt).
    P = P_goal + rng.normal(0, 0.002, P_goal.shape)
    lam, dt = 1.0, 1e-3
    out = ibvs(Features(xy=project_xy(P), Z=P[:, 2]), goal, lam)
    M = exp_twist(out.v_c, dt)
    P2 = (P - M[:3, 3]) @ M[:3, :3]
    e0 = np.linalg.norm(project_xy(P) - goal.xy)
    e1 = np.linalg.norm(project_xy(P2) - goal.xy)
    assert e1 / e0 < 1.0
    assert abs(e1 / e0 - (1 - lam * dt)) < 2e-4
