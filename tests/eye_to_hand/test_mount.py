"""Eye-to-hand mapping (vsd/control/mount.py): the sign and the frames checked by finite
differences against the relative motion a camera twist produces, for both mounts."""

from __future__ import annotations

import numpy as np
import pytest

from vsd.control.mount import Mount
from vsd.geometry.se3 import exp_twist, hom, inv, rot_from_thetau

DT = 1e-6


def random_pose(rng, scale=0.5):
    return hom(rot_from_thetau(rng.uniform(-1.5, 1.5, 3)), rng.uniform(-scale, scale, 3))


def speedl_hold(b_T_e, v_b, dt):
    """The tool holding a base-frame TCP twist (speedL): origin moves with v, turns about base axes."""
    T = b_T_e.copy()
    T[:3, 3] += v_b[:3] * dt
    T[:3, :3] = rot_from_thetau(v_b[3:] * dt) @ T[:3, :3]
    return T


def relative_rate_of_camera_twist(c_T_o, v_c):
    """d/dt c_T_o for a camera moving with body twist v_c past a still target (finite difference)."""
    return (inv(exp_twist(v_c, DT)) @ c_T_o - c_T_o) / DT


@pytest.mark.parametrize("seed", range(5))
def test_fixed_camera_tool_twist_moves_the_target_as_the_camera_twist_would(seed):
    rng = np.random.default_rng(seed)
    b_T_c, b_T_e, e_T_o = random_pose(rng, 1.0), random_pose(rng, 1.0), random_pose(rng, 0.2)
    v_c = rng.normal(size=6)
    mount = Mount("fixed", np.eye(4), b_T_c)
    c_T_o = inv(b_T_c) @ b_T_e @ e_T_o
    b_T_e2 = speedl_hold(b_T_e, mount.tool_twist_base(v_c, b_T_e), DT)
    rate = (inv(b_T_c) @ b_T_e2 @ e_T_o - c_T_o) / DT
    assert np.allclose(rate, relative_rate_of_camera_twist(c_T_o, v_c), atol=1e-4)
    # the opposite sign (the camera's twist applied to the tool) moves the features the other way
    b_T_e3 = speedl_hold(b_T_e, -mount.tool_twist_base(v_c, b_T_e), DT)
    assert not np.allclose((inv(b_T_c) @ b_T_e3 @ e_T_o - c_T_o) / DT,
                           relative_rate_of_camera_twist(c_T_o, v_c), atol=1e-2)


@pytest.mark.parametrize("seed", range(3))
def test_hand_camera_tool_twist_is_the_camera_motion(seed):
    rng = np.random.default_rng(10 + seed)
    e_T_c, b_T_e, b_T_o = random_pose(rng, 0.1), random_pose(rng, 1.0), random_pose(rng, 1.0)
    v_c = rng.normal(size=6)
    mount = Mount("hand", e_T_c)
    c_T_o = inv(b_T_e @ e_T_c) @ b_T_o
    b_T_e2 = speedl_hold(b_T_e, mount.tool_twist_base(v_c, b_T_e), DT)
    rate = (inv(b_T_e2 @ e_T_c) @ b_T_o - c_T_o) / DT
    assert np.allclose(rate, relative_rate_of_camera_twist(c_T_o, v_c), atol=1e-4)


@pytest.mark.parametrize("kind", ["hand", "fixed"])
def test_camera_jacobian_gives_the_equivalent_camera_twist(kind):
    rng = np.random.default_rng(3)
    e_T_c, b_T_c, b_T_e, e_T_o = (random_pose(rng, 0.1), random_pose(rng, 1.0), random_pose(rng, 1.0),
                                  random_pose(rng, 0.2))
    mount = Mount(kind, e_T_c, b_T_c if kind == "fixed" else None)
    e_J_q = rng.normal(size=(6, 4))  # any tool Jacobian: the tool's body twist is e_J_q qdot
    qdot = rng.normal(size=4)
    v_e = e_J_q @ qdot
    b_T_e2 = b_T_e @ exp_twist(v_e, DT)
    if kind == "fixed":
        c_T_o, c_T_o2 = inv(b_T_c) @ b_T_e @ e_T_o, inv(b_T_c) @ b_T_e2 @ e_T_o
    else:
        b_T_o = random_pose(rng, 1.0)
        c_T_o, c_T_o2 = inv(b_T_e @ e_T_c) @ b_T_o, inv(b_T_e2 @ e_T_c) @ b_T_o
    v_c = mount.camera_jacobian(e_J_q, b_T_e) @ qdot
    assert np.allclose((c_T_o2 - c_T_o) / DT, relative_rate_of_camera_twist(c_T_o, v_c), atol=1e-4)


@pytest.mark.parametrize("kind", ["hand", "fixed"])
def test_features_motion_and_goal_tool_pose(kind):
    rng = np.random.default_rng(4)
    e_T_c, b_T_c, e_T_o, b_T_o = (random_pose(rng, 0.1), random_pose(rng, 1.0), random_pose(rng, 0.2),
                                  random_pose(rng, 1.0))
    mount = Mount(kind, e_T_c, b_T_c if kind == "fixed" else None)

    def c_T_o_at(b_T_e):
        return inv(mount.b_T_c_at(b_T_e)) @ (b_T_e @ e_T_o if kind == "fixed" else b_T_o)

    b_T_e_cap, b_T_e_now = random_pose(rng, 1.0), random_pose(rng, 1.0)
    M = mount.features_motion(b_T_e_now, b_T_e_cap)
    assert np.allclose(M @ c_T_o_at(b_T_e_cap), c_T_o_at(b_T_e_now), atol=1e-9)
    cd_T_o = random_pose(rng, 0.3)
    goal = mount.goal_tool_pose(b_T_e_now, c_T_o_at(b_T_e_now), cd_T_o)
    assert np.allclose(c_T_o_at(goal), cd_T_o, atol=1e-9)


def test_a_fixed_mount_needs_its_camera_pose():
    with pytest.raises(ValueError, match="b_T_c"):
        Mount("fixed", np.eye(4))
    with pytest.raises(ValueError, match="hand, fixed"):
        Mount("ceiling", np.eye(4))
