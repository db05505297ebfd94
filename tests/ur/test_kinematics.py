"""The emulator's arm model: DH forward kinematics, Jacobian, IK, speedL/stopL/moveL semantics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vsd.geometry.se3 import hom, rpy_to_rot, thetau_from_rot
from vsd.sim_drivers.ur_emulator.arm import ArmModel, JointLimit, trapezoid
from vsd.sim_drivers.ur_emulator.kinematics import HOME_Q, MODELS, forward, inverse, jacobian

pytestmark = pytest.mark.timeout(30)


def test_ur5e_forward_kinematics_matches_the_dh_table_by_hand():
    m = MODELS["ur5e"]
    # q = 0: the arm stretched along -x, the flange at (a2 + a3, -(d4 + d6), d1 - d5)
    T = forward(m, np.zeros(6))
    assert T[:3, 3] == pytest.approx([m.a[1] + m.a[2], -(m.d[3] + m.d[5]), m.d[0] - m.d[4]], abs=1e-12)
    # home [0, -90, 90, -90, -90, 0] deg: upper arm up, forearm back, tool pointing down
    T = forward(m, HOME_Q)
    assert T[:3, 3] == pytest.approx([m.a[2] - m.d[4], -m.d[3], m.d[0] - m.a[1] - m.d[5]], abs=1e-12)
    assert T[:3, 2] == pytest.approx([0.0, 0.0, -1.0], abs=1e-12)


@pytest.mark.parametrize("name", ["ur5e", "ur10e", "ur5"])
def test_jacobian_matches_finite_differences(name):
    rng = np.random.default_rng(3)
    m = MODELS[name]
    q = HOME_Q + rng.uniform(-0.5, 0.5, 6)
    J, T = jacobian(m, q)
    h = 1e-6
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = h
        T2 = forward(m, q + dq)
        assert (T2[:3, 3] - T[:3, 3]) / h == pytest.approx(J[:3, i], abs=1e-5)
        w = thetau_from_rot(T2[:3, :3] @ T[:3, :3].T) / h
        assert w == pytest.approx(J[3:, i], abs=1e-5)


def test_inverse_kinematics_reaches_the_default_start_pose():
    goal = hom(rpy_to_rot(np.radians([190.0, 8.0, 115.0])), [0.50, -0.04, 0.60])
    q, residual = inverse(MODELS["ur5e"], goal)
    assert residual < 1e-8
    assert np.allclose(forward(MODELS["ur5e"], q), goal, atol=1e-7)


def test_speedl_ramps_at_a_then_holds_and_stopl_decelerates():
    arm = ArmModel(MODELS["ur5e"], inverse(MODELS["ur5e"], hom(np.diag([1.0, -1.0, -1.0]), [0.4, 0.1, 0.4]))[0])
    dt, a = 0.002, 0.5
    p0 = arm.b_T_tcp[:3, 3].copy()
    arm.speedl(np.array([0.05, 0.0, 0.0, 0.0, 0.0, 0.0]), a)
    for _ in range(50):  # 0.1 s: exactly the ramp time 0.05 / 0.5
        arm.step(dt)
    assert arm.tcp_speed[0] == pytest.approx(0.05, rel=1e-3)
    for _ in range(450):
        arm.step(dt)
    # 0.5 * a * t_ramp^2 + v * (1 - t_ramp)
    assert arm.b_T_tcp[0, 3] - p0[0] == pytest.approx(0.0025 + 0.045, rel=2e-3)
    assert np.abs(arm.b_T_tcp[1:3, 3] - p0[1:3]).max() < 1e-5
    arm.stopl(2.0)
    steps = 0
    while not arm.done:
        arm.step(dt)
        steps += 1
    assert steps == pytest.approx(0.05 / 2.0 / dt, abs=2)
    assert np.abs(arm.dq).max() == 0.0


def test_angular_speedl_is_about_base_axes():
    arm = ArmModel(MODELS["ur5e"], inverse(MODELS["ur5e"], hom(np.diag([1.0, -1.0, -1.0]), [0.4, 0.1, 0.4]))[0])
    R0 = arm.b_T_tcp[:3, :3].copy()
    p0 = arm.b_T_tcp[:3, 3].copy()
    arm.speedl(np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.2]), 100.0)
    for _ in range(500):
        arm.step(0.002)
    dR = arm.b_T_tcp[:3, :3] @ R0.T
    assert thetau_from_rot(dR) == pytest.approx([0.0, 0.0, 0.2], abs=2e-3)
    assert np.linalg.norm(arm.b_T_tcp[:3, 3] - p0) < 1e-4  # rotation about the TCP point


def test_joint_speed_limit_scales_the_motion_and_joint_limit_raises():
    m = MODELS["ur5e"]
    arm = ArmModel(m, inverse(m, hom(np.diag([1.0, -1.0, -1.0]), [0.4, 0.1, 0.4]))[0])
    arm.speedl(np.array([0.0, 0.0, 0.0, 0.0, 0.0, 20.0]), 1000.0)
    for _ in range(20):
        arm.step(0.002)
    assert np.abs(arm.dq).max() <= max(m.joint_speed_max) + 1e-9
    assert arm.speed_scaling < 1.0
    arm2 = ArmModel(m, np.array([0.0, -1.5, 1.5, -1.5, -1.5, 2 * math.pi - 0.001]))
    arm2.speedj(np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.0]), 100.0)
    with pytest.raises(JointLimit):
        for _ in range(100):
            arm2.step(0.002)


def test_movel_arrives_on_a_straight_line_in_the_trapezoid_time():
    m = MODELS["ur5e"]
    start = hom(np.diag([1.0, -1.0, -1.0]), [0.4, 0.1, 0.4])
    arm = ArmModel(m, inverse(m, start)[0])
    goal = start.copy()
    goal[:3, 3] += [0.0, 0.1, -0.05]
    arm.movel(goal, 0.1, 0.5)
    t_acc, t_cruise, _ = trapezoid(float(np.linalg.norm([0.0, 0.1, -0.05])), 0.1, 0.5)
    steps, worst = 0, 0.0
    d = goal[:3, 3] - start[:3, 3]
    while not arm.done and steps < 5000:
        arm.step(0.002)
        steps += 1
        r = arm.b_T_tcp[:3, 3] - start[:3, 3]
        worst = max(worst, float(np.linalg.norm(r - d * (r @ d) / (d @ d))))
    assert steps * 0.002 == pytest.approx(2 * t_acc + t_cruise, abs=0.01)
    assert np.allclose(arm.b_T_tcp, goal, atol=1e-5)
    assert worst < 1e-5
