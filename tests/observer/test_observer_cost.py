"""The observer's per-cycle prediction on its cheap path (vsd/control/observer.py: the state term
by term, the pose on floats, the covariance propagated only when read) gives what the matrix
form gives: the transition and noise blocks bit for bit, the prediction to 1e-12."""

import numpy as np
import pytest

from vsd.control.observer import (ObserverParams, TargetObserver, axis_process_noise, axis_transition,
                                  process_noise, transition)
from vsd.geometry.se3 import hom, rot_from_thetau


@pytest.mark.parametrize("order", [2, 3])
def test_blocks_are_the_kronecker_products_bit_for_bit(order):
    q = np.array([2e-3] * 3 + [3e-4] * 3)
    for dt in (1e-4, 0.002, 0.033, 0.7):
        assert np.array_equal(transition(order, dt), np.kron(axis_transition(order, dt), np.eye(6)))
        assert np.array_equal(process_noise(order, dt, 2e-3, 3e-4), np.kron(axis_process_noise(order, dt), np.diag(q)))


@pytest.mark.parametrize("model", ["constant_velocity", "constant_acceleration"])
def test_prediction_matches_the_matrix_form(model):
    rng = np.random.default_rng(3)
    obs = TargetObserver(ObserverParams(model=model))
    R_meas = np.diag([1e-6] * 3 + [1e-5] * 3)
    worst = 0.0
    for k in range(40):
        t_cap = k / 30.0
        p = np.array([0.1 * t_cap, -0.05 * t_cap ** 2, 0.5])
        obs.update(t_cap, hom(rot_from_thetau([0.2 * t_cap, 0.1, -0.3]), p + rng.normal(0, 1e-3, 3)), R_meas)
        for lag in (0.0, 0.004, 0.02):  # dt = 0: the posterior itself
            now = t_cap + lag
            est = obs.predict(now)
            dt = now - obs.t_s
            F = transition(obs.order, dt)
            x = F @ obs.x if dt > 0.0 else obs.x
            P = F @ obs.P @ F.T + process_noise(obs.order, dt, obs.params.q_translation,
                                                obs.params.q_rotation) if dt > 0.0 else obs.P
            T = np.eye(4)
            T[:3, :3] = rot_from_thetau(x[3:6]) @ obs.R_ref
            T[:3, 3] = x[:3]
            worst = max(worst, np.max(np.abs(est.b_T_o - T)), np.max(np.abs(est.v - x[6:9])),
                        np.max(np.abs(est.w - x[9:12])), np.max(np.abs(est.P - P)) / np.max(np.abs(P)))
            if obs.order == 3:
                worst = max(worst, np.max(np.abs(est.a - x[12:15])))
    assert worst <= 1e-12


def test_covariance_is_the_one_at_the_prediction_even_after_an_update():
    obs = TargetObserver(ObserverParams())
    R_meas = np.eye(6) * 1e-6
    obs.update(0.0, np.eye(4), R_meas)
    est = obs.predict(0.02)
    F = transition(obs.order, 0.02)
    expected = F @ obs.P @ F.T + process_noise(obs.order, 0.02, obs.params.q_translation, obs.params.q_rotation)
    obs.update(0.033, hom(np.eye(3), [0.001, 0.0, 0.0]), R_meas)  # the posterior moves on
    obs.update(0.6, np.eye(4), R_meas)  # a gap: a restart writes P in place
    np.testing.assert_array_equal(est.P, expected)
