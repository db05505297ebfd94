"""theta-u, its Jacobians and the camera-to-robot twist transforms, checked numerically."""

import math

import numpy as np
import pytest

from vsd.geometry.se3 import (camera_twist_in_base, camera_twist_to_end_effector, hom, inv,
                              rot_from_thetau, rotate_twist, thetau_from_rot, thetau_jacobian,
                              thetau_jacobian_body, transform_twist, twist_transform)

RNG = np.random.default_rng(7)


def random_unit():
    u = RNG.standard_normal(3)
    return u / np.linalg.norm(u)


@pytest.mark.parametrize("theta", [0.0, 1e-10, 1e-5, 0.3, 1.0, 2.0, 2.4, 2.5, 3.0,
                                   math.pi - 1e-3, math.pi - 1e-6, math.pi - 1e-9])
def test_thetau_round_trip_including_near_pi(theta):
    for _ in range(20):
        tu = theta * random_unit()
        back = thetau_from_rot(rot_from_thetau(tu))
        assert np.allclose(back, tu, atol=1e-9), (theta, tu, back)


def test_thetau_at_exactly_pi_gives_the_same_rotation():
    for _ in range(20):
        u = random_unit()
        R = rot_from_thetau(math.pi * u)
        tu = thetau_from_rot(R)
        assert abs(np.linalg.norm(tu) - math.pi) < 1e-9
        assert np.allclose(rot_from_thetau(tu), R, atol=1e-9)
        assert abs(abs(float(tu @ u)) - math.pi) < 1e-9  # axis is +-u
    # a 180 deg rotation about the optical axis (the course's symmetric case)
    tu = thetau_from_rot(np.diag([-1.0, -1.0, 1.0]))
    assert np.allclose(np.abs(tu), [0, 0, math.pi])


def test_course_jacobian_is_for_the_fixed_frame_and_body_jacobian_for_the_moving_one():
    h = 1e-7
    for theta in (0.2, 1.4, 2.8):
        tu = theta * random_unit()
        R = rot_from_thetau(tu)
        w = RNG.standard_normal(3)
        d_fixed = (thetau_from_rot(rot_from_thetau(w * h) @ R) - tu) / h   # dR = [w]x R
        d_body = (thetau_from_rot(R @ rot_from_thetau(w * h)) - tu) / h    # dR = R [w]x
        assert np.allclose(d_fixed, thetau_jacobian(tu) @ w, atol=1e-5)
        assert np.allclose(d_body, thetau_jacobian_body(tu) @ w, atol=1e-5)
        # both leave theta u itself unchanged, which is what makes w = -lambda theta u exact
        assert np.allclose(thetau_jacobian(tu) @ tu, tu)
        assert np.allclose(thetau_jacobian_body(tu) @ tu, tu)


def test_camera_twist_to_flange_and_base_matches_a_finite_rigid_motion():
    e_T_c = hom(rot_from_thetau(np.array([0.3, -0.2, 1.1])), [0.02, -0.05, 0.1])
    b_T_e = hom(rot_from_thetau(np.array([2.0, 0.4, -0.3])), [0.4, 0.1, 0.5])
    v_c = np.array([0.1, -0.2, 0.05, 0.3, -0.1, 0.4])
    h = 1e-6
    # move the camera by v_c for h (in its own frame), keeping the camera rigidly on the flange
    c_T_c2 = hom(rot_from_thetau(v_c[3:] * h), v_c[:3] * h)
    b_T_c = b_T_e @ e_T_c
    b_T_e2 = b_T_c @ c_T_c2 @ inv(e_T_c)
    # flange twist in the flange frame
    e_T_e2 = inv(b_T_e) @ b_T_e2
    v_e_fd = np.concatenate([e_T_e2[:3, 3], thetau_from_rot(e_T_e2[:3, :3])]) / h
    assert np.allclose(camera_twist_to_end_effector(e_T_c, v_c), v_e_fd, atol=1e-5)
    # base-frame twist at the flange origin (speedL)
    v_b_fd = np.concatenate([b_T_e2[:3, 3] - b_T_e[:3, 3],
                             thetau_from_rot(b_T_e2[:3, :3] @ b_T_e[:3, :3].T)]) / h
    assert np.allclose(camera_twist_in_base(b_T_e, e_T_c, v_c), v_b_fd, atol=1e-5)
    assert np.allclose(transform_twist(e_T_c, v_c), twist_transform(e_T_c) @ v_c)
    assert np.allclose(rotate_twist(b_T_e[:3, :3], v_c)[3:], b_T_e[:3, :3] @ v_c[3:])
