"""Pan-tilt kinematics (vsd.geometry.ptu) and the interface-level SimPTU."""

import math

import numpy as np
import pytest

from vsd.errors import ConfigError, Timeout
from vsd.geometry import ptu as kin
from vsd.geometry.se3 import inv, log_pose
from vsd.interfaces import RobotCommand
from vsd.registry import DriverContext
from vsd.runtime.clock import FakeClock
from vsd.sim_drivers.sim_ptu import SimPTU

pytestmark = pytest.mark.timeout(10)

GEOMS = [kin.PanTiltGeometry(), kin.PanTiltGeometry([0.01, -0.02, 0.05], [0.03, 0.01, 0.02])]


@pytest.mark.parametrize("geom", GEOMS)
def test_jacobian_matches_finite_differences_of_forward_kinematics(geom):
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.uniform(-2.5, 2.5, 2)
        J = kin.jacobian(q, geom)
        for i in range(2):
            dq = np.zeros(2)
            dq[i] = 1e-6
            # the body twist of e: log(e(q)^-1 e(q + dq)) / dq
            num = log_pose(inv(kin.forward(q, geom)) @ kin.forward(q + dq, geom)) / 1e-6
            assert np.allclose(num, J[:, i], atol=1e-5)


def test_forward_conventions():
    T = kin.forward(np.zeros(2), kin.PanTiltGeometry([0, 0, 0.05], [0.1, 0, 0]))
    assert np.allclose(T[:3, 3], [0.1, 0, 0.05]) and np.allclose(T[:3, :3], np.eye(3))
    T = kin.forward(np.array([math.pi / 2, 0.0]))  # pan +90 deg: x points to base +y
    assert np.allclose(T[:3, 0], [0, 1, 0])
    T = kin.forward(np.array([0.0, 0.3]))  # positive tilt pitches x down
    assert T[2, 0] < 0
    assert np.allclose(kin.E_R_C_FORWARD[:, 2], [1, 0, 0])  # the camera looks along e's x


def test_pointing_angles_point_x_at_the_point():
    geom = kin.PanTiltGeometry([0, 0, 0.05], [0.0, 0, 0])
    for p in ([1.0, 0.2, 0.3], [0.5, -0.7, -0.2], [-1.0, 0.1, 0.05]):
        q = kin.pointing_angles(np.array(p), geom)
        T = kin.forward(q, geom)
        d = np.array(p) - T[:3, 3]
        assert np.allclose(T[:3, 0], d / np.linalg.norm(d), atol=1e-9)


def test_base_twist_is_the_jacobian_rotated():
    q, dq = np.array([0.4, -0.2]), np.array([0.3, 0.1])
    geom = GEOMS[1]
    v_b = kin.base_twist(q, dq, geom)
    R = kin.forward(q, geom)[:3, :3]
    assert np.allclose(v_b[3:], R @ (kin.jacobian(q, geom) @ dq)[3:])
    assert np.allclose(v_b[3:], [0, 0, 0.3] + 0.1 * (kin.rot_z(0.4) @ [0, 1, 0]))


def _sim(**options):
    clock = FakeClock()
    ctx = DriverContext(section="robot.options", clock_ns=clock.now_ns, config=None)
    ptu = SimPTU.from_config(options, ctx)
    ptu.open()
    return ptu, clock


def test_sim_ptu_acceleration_limits_and_position_limits():
    ptu, clock = _sim(position_limits_deg=[[-10, 10], [-20, 20]])
    a = ptu.info.max_acceleration[0]
    ptu.write_command(RobotCommand("joint_velocity", np.array([1.0, 0.0])))
    clock.advance(0.05)
    s = ptu.read_state()
    assert s.dq[0] == pytest.approx(a * 0.05, rel=0.05)  # ramping at the acceleration limit
    for _ in range(100):
        ptu.write_command(RobotCommand("joint_velocity", np.array([1.0, 0.0])))
        clock.advance(0.01)
    s = ptu.read_state()
    assert s.q[0] == pytest.approx(math.radians(10)) and s.dq[0] == 0.0  # stopped at the bound
    ptu.write_command(RobotCommand("joint_velocity", np.array([-0.5, 0.0])))
    clock.advance(0.05)
    assert ptu.read_state().q[0] < math.radians(10)  # moving away is allowed
    assert ptu.jacobian(s.q).shape == (6, 2)


def test_sim_ptu_watchdog_and_feedback_faults():
    ptu, clock = _sim(watchdog_s=0.1)
    ptu.write_command(RobotCommand("joint_velocity", np.array([0.5, 0.0])))
    clock.advance(1.0)
    assert ptu.read_state().dq[0] == 0.0  # no command for 0.1 s: ramped to rest
    ptu, clock = _sim(feedback_offset_deg=[1.0, 0.0], feedback_noise_deg=0.1, feedback_lost_after_s=0.5)
    qs = np.array([ptu.read_state().q for _ in range(50)])
    assert qs[:, 0].mean() == pytest.approx(math.radians(1.0), abs=3e-4)
    assert qs[:, 0].std() == pytest.approx(math.radians(0.1), rel=0.3)
    clock.advance(0.6)
    with pytest.raises(Timeout):
        ptu.read_state()
    with pytest.raises(ConfigError, match="robot.options.initial_deg"):
        _sim(initial_deg=[0, 95])
