"""The target observer (vsd/control/observer.py): models, latency, gating, rotation."""

import numpy as np
import pytest

from vsd.control.observer import (ObserverParams, TargetObserver, axis_process_noise, covariance_in_base,
                                  pose_covariance_from_pixels, process_noise, transition)
from vsd.geometry.se3 import hom, rot_from_thetau, thetau_from_rot

SIGMA = np.array([0.5e-3] * 3 + [2e-3] * 3)  # m and rad
R_MEAS = np.diag(SIGMA**2)


def _noisy(rng, p, R):
    return hom(rot_from_thetau(rng.normal(0, SIGMA[3:])) @ R, p + rng.normal(0, SIGMA[:3]))


@pytest.mark.parametrize("order", [2, 3])
def test_transition_composes_and_noise_is_symmetric_positive(order):
    np.testing.assert_allclose(transition(order, 0.03) @ transition(order, 0.02), transition(order, 0.05),
                               atol=1e-15)
    Q = process_noise(order, 0.033, 0.1, 0.7)
    np.testing.assert_allclose(Q, Q.T)
    assert np.linalg.eigvalsh(Q).min() > 0.0
    # the exact integral: two half steps propagate to the same noise as one step
    F, q = transition(order, 0.01)[::6, ::6], axis_process_noise(order, 0.01)
    np.testing.assert_allclose(F @ q @ F.T + q, axis_process_noise(order, 0.02), rtol=1e-9, atol=1e-18)


def test_constant_velocity_with_latency_predicts_now():
    rng = np.random.default_rng(1)
    obs = TargetObserver(ObserverParams(model="constant_velocity", q_translation=1e-4, q_rotation=1e-2))
    v_true = np.array([0.1, -0.05, 0.0])
    R0 = rot_from_thetau([0.1, 0.2, 0.3])
    latency_s = 0.05
    for k in range(90):  # 3 s at 30 fps
        t_cap = k / 30.0
        assert obs.update(t_cap, _noisy(rng, v_true * t_cap, R0), R_MEAS)
    now = 89 / 30.0 + latency_s
    est = obs.predict(now)
    # the error is within the filter's own 3 sigma, and small
    sigma_v = np.sqrt(np.diag(est.P)[6:9])
    assert np.all(np.abs(est.v - v_true) <= 3 * sigma_v) and np.all(sigma_v < 5e-3)
    # predicted to now, not left at the capture time (the latency is 5 mm at 0.1 m/s)
    assert np.linalg.norm(est.b_T_o[:3, 3] - v_true * now) < 1e-3
    assert np.linalg.norm(thetau_from_rot(est.b_T_o[:3, :3] @ R0.T)) < 3 * np.sqrt(np.trace(est.P[3:6, 3:6]))
    assert obs.rejected == 0 and obs.accepted == 90
    # predict does not change the posterior
    again = obs.predict(now)
    np.testing.assert_array_equal(again.b_T_o, est.b_T_o)
    assert est.P.shape == (12, 12)


def test_constant_acceleration_has_less_lag_on_an_accelerating_target():
    errors = {}
    for model in ("constant_velocity", "constant_acceleration"):
        rng = np.random.default_rng(2)
        obs = TargetObserver(ObserverParams(model=model, q_translation=1e-2, initial_acceleration_sigma=2.0))
        a = np.array([0.2, 0.0, 0.0])
        for k in range(90):
            t = k / 30.0
            obs.update(t, _noisy(rng, 0.5 * a * t * t, np.eye(3)), R_MEAS)
        t_now = 89 / 30.0 + 0.05
        errors[model] = np.linalg.norm(obs.predict(t_now).b_T_o[:3, 3] - 0.5 * a * t_now**2)
    assert errors["constant_acceleration"] < 0.5 * errors["constant_velocity"]
    assert errors["constant_acceleration"] < 1e-3


def test_rotation_rate_is_estimated_in_the_base_frame():
    rng = np.random.default_rng(3)
    obs = TargetObserver(ObserverParams(q_rotation=1e-2))
    w_true = np.array([0.0, 0.0, 0.5])  # rad/s about b's z
    R0 = rot_from_thetau([0.3, 0.0, 0.0])
    for k in range(90):
        t = k / 30.0
        obs.update(t, _noisy(rng, np.zeros(3), rot_from_thetau(w_true * t) @ R0), R_MEAS)
    est = obs.predict(89 / 30.0)
    sigma_w = np.sqrt(np.diag(est.P)[9:12])
    assert np.all(np.abs(est.w - w_true) <= 3 * sigma_w) and np.all(sigma_w < 0.03)


def test_gate_rejects_and_counts_an_outlier_then_restarts_on_a_real_step():
    rng = np.random.default_rng(4)
    obs = TargetObserver(ObserverParams())
    for k in range(30):
        obs.update(k / 30.0, _noisy(rng, np.zeros(3), np.eye(3)), R_MEAS)
    before = obs.predict(1.0).b_T_o[:3, 3].copy()
    assert not obs.update(1.0, hom(np.eye(3), [0.01, 0.0, 0.0]), R_MEAS)  # 20 sigma away
    assert obs.rejected == 1
    np.testing.assert_array_equal(obs.predict(1.0).b_T_o[:3, 3], before)
    obs.update(31 / 30.0, _noisy(rng, np.zeros(3), np.eye(3)), R_MEAS)  # back to normal
    # a step of 5 cm: rejected twice, then the filter restarts at it
    results = [obs.update((32 + i) / 30.0, hom(np.eye(3), [0.05, 0, 0]), R_MEAS) for i in range(3)]
    assert results == [False, False, True] and obs.restarts == 1 and obs.rejected == 3
    assert np.linalg.norm(obs.predict(34 / 30.0).b_T_o[:3, 3] - [0.05, 0, 0]) < 1e-9


def test_no_gate_follows_the_outlier():
    obs = TargetObserver(ObserverParams(gate_chi2=0.0))
    for k in range(30):
        obs.update(k / 30.0, hom(np.eye(3), np.zeros(3)), R_MEAS)
    assert obs.update(1.0, hom(np.eye(3), [0.01, 0.0, 0.0]), R_MEAS)
    assert obs.predict(1.0).b_T_o[0, 3] > 1e-4


def test_bad_or_old_measurements_change_nothing():
    obs = TargetObserver(ObserverParams())
    obs.update(1.0, np.eye(4), R_MEAS)
    assert not obs.update(0.9, hom(np.eye(3), [1.0, 0, 0]), R_MEAS)  # older than the posterior
    bad = np.eye(4)
    bad[0, 3] = np.nan
    assert not obs.update(1.1, bad, R_MEAS)
    np.testing.assert_array_equal(obs.predict(1.0).b_T_o, np.eye(4))
    with pytest.raises(ValueError):
        TargetObserver(ObserverParams(model="jerky"))


def test_pose_covariance_from_pixels_matches_pnp_where_it_is_linear():
    import cv2

    from vsd.geometry.camera import project, transform_points

    K = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])
    pts = np.array([[-0.045, -0.045, 0], [0.045, -0.045, 0], [0.045, 0.045, 0], [-0.045, 0.045, 0]])
    c_T_o = hom(rot_from_thetau([0.1, -0.1, 0.3]), [0.01, -0.02, 0.45])
    C = pose_covariance_from_pixels(K, c_T_o, pts, 0.5)
    rng = np.random.default_rng(5)
    uv0 = project(K, transform_points(c_T_o, pts))
    err = []
    for _ in range(400):
        ok, rvec, tvec = cv2.solvePnP(pts, uv0 + rng.normal(0, 0.5, uv0.shape), K, None, flags=cv2.SOLVEPNP_IPPE)
        err.append(tvec.reshape(3) - c_T_o[:3, 3])
    emp = np.std(err, axis=0)
    # depth: first order holds (the lateral position is coupled to the poorly seen tilt: wider)
    assert emp[2] == pytest.approx(np.sqrt(C[2, 2]), rel=0.2)
    assert np.all(emp[:2] >= 0.8 * np.sqrt(np.diag(C)[:2]))
    # rotating into the base frame keeps it a covariance and moves the depth axis
    R = rot_from_thetau([0.0, np.pi / 2, 0.0])  # camera z along base x
    Cb = covariance_in_base(R, C)
    np.testing.assert_allclose(Cb[0, 0], C[2, 2])
    np.testing.assert_allclose(Cb, Cb.T, atol=1e-18)
    with pytest.raises(ValueError):  # one point: no pose
        pose_covariance_from_pixels(K, c_T_o, pts[:1], 0.5)
