"""The envelope's pure functions and the guard around a real ruckig limiter, in closed loop on an
integrated tool pose: toward each boundary with a command that pulls through it."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from vsd.config import load_config
from vsd.control import envelope as env
from vsd.control.limiter import VelocityLimiter
from vsd.control.safety import SafetyGuard
from vsd.errors import ConfigError
from vsd.geometry.se3 import hom, rot_from_thetau
from vsd.interfaces import RobotInfo

DT = 0.002
V = np.array([0.25, 0.25, 0.25, 1.0, 1.0, 1.0])
A = np.array([1.0, 1.0, 1.0, 3.0, 3.0, 3.0])
J = np.array([20.0, 20.0, 20.0, 60.0, 60.0, 60.0])


def test_braking_speed_inverts_the_stop_distance():
    for d in (1e-4, 0.01, 0.1, 1.0):
        v = env.braking_speed(d, 1.0, 20.0, 0.004)
        if v > 0:
            assert env.stop_distance(v, 1.0, 20.0, 0.004) == pytest.approx(d, rel=1e-9)
    assert env.braking_speed(0.0, 1.0, 20.0, 0.004) == 0.0
    assert env.braking_speed(-1.0, 1.0, 20.0, 0.004) == 0.0


def test_projection_removes_only_the_component_into_the_boundary():
    G = np.array([[0.0, 0.0, -1.0, 0, 0, 0]])  # z down toward a floor
    v, acted = env.project_onto_rows(np.array([0.1, 0.2, -0.3, 0, 0, 0]), G, np.array([0.0]))
    assert acted.all()
    np.testing.assert_allclose(v, [0.1, 0.2, 0.0, 0, 0, 0])
    v, acted = env.project_onto_rows(np.array([0.1, 0.2, 0.3, 0, 0, 0]), G, np.array([0.0]))
    assert not acted.any()  # away from it: untouched


def test_projection_satisfies_every_row_even_when_they_conflict():
    rng = np.random.default_rng(0)
    for _ in range(200):
        G = rng.normal(size=(5, 6))
        b = np.abs(rng.normal(size=5)) * 0.1
        v, _ = env.project_onto_rows(rng.normal(size=6), G, b)
        assert np.all(G @ v <= b + 1e-9)


def test_keepout_row_guards_a_separating_axis():
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([1.0, 1.0, 1.0])
    g, d = env.keepout_row(np.array([0.5, 0.5, 1.2]), lo, hi, np.zeros(3), 6, 1.0, 20.0, 0.004)
    np.testing.assert_array_equal(g[:3], [0, 0, -1])  # above the box: no moving down into it
    assert d == pytest.approx(0.2)


def test_tilt_row_rate_is_the_tilt_rate():
    ref = np.array([0.0, 0.0, -1.0])
    R = rot_from_thetau(np.array([0.3, 0.0, 0.0])) @ np.diag([1.0, -1.0, -1.0])  # tool down, tilted
    g, d = env.tilt_row(R, np.array([0.0, 0.0, 1.0]), ref, math.radians(45), 6)
    w = np.array([0.0, 0.0, 0.0, 0.2, -0.1, 0.05])
    theta = lambda RR: math.acos(np.clip((RR @ [0, 0, 1]) @ ref, -1, 1))  # noqa: E731
    h = 1e-6
    rate = (theta(rot_from_thetau(w[3:] * h) @ R) - theta(R)) / h
    assert g @ w == pytest.approx(rate, rel=1e-4)
    assert d == pytest.approx(math.radians(45) - theta(R))


def run_guard(safety: dict, v_goal: np.ndarray, p0=(0.5, 0.0, 0.5), seconds=3.0, q_fn=None):
    """Closed loop: the tool pose integrated from the limiter's output (what a speedL arm
    does); the law commands ``v_goal`` every cycle.  Returns (positions, commands, guard)."""
    cfg = load_config("configs/ur-emulated.toml", {"safety": safety})
    info = RobotInfo("t", "arm", "twist", tuple("abcdef"), 500.0, V, A, J,
                     joint_position_limits_rad=np.tile([-2 * math.pi, 2 * math.pi], (6, 1)))
    lim = VelocityLimiter(6, DT, V, A, J)
    guard = SafetyGuard(cfg, info, DT)
    T = hom(np.diag([1.0, -1.0, -1.0]), np.array(p0, float))
    ps, cmds = [], []
    for k in range(int(seconds / DT)):
        state = SimpleNamespace(b_T_e=T, q=np.zeros(6), dq=np.zeros(6))
        target = guard.constrain(v_goal.tolist(), state, lim)
        out = guard.check_output(lim.update(target, k * DT), lim).copy()
        cmds.append(out)
        T = T.copy()
        T[:3, 3] += out[:3] * DT
        T[:3, :3] = rot_from_thetau(out[3:] * DT) @ T[:3, :3]
        ps.append(T.copy())
    lim.release()
    return np.array(ps), np.array(cmds), guard


def accel_ok(cmds):
    acc = np.abs(np.diff(cmds, axis=0)) / DT
    return np.all(acc <= A * (1 + 1e-6) + 1e-9)


def test_workspace_face_stops_the_tool_within_the_limits():
    ps, cmds, guard = run_guard({"envelope": {"workspace_min": [0.0, -0.5, 0.4], "workspace_max": [1.0, 0.5, 1.0]}},
                                np.array([0.05, 0.0, -0.25, 0, 0, 0]))
    assert ps[:, 2, 3].min() >= 0.4
    assert ps[-1, 2, 3] == pytest.approx(0.4, abs=0.01)  # at the face, not stuck far from it
    assert ps[-1, 0, 3] > 0.6  # sliding along it goes on
    assert accel_ok(cmds)
    assert guard.overrides == 0
    assert guard.cycles_by_reason["workspace"] > 0


def test_keepout_box_is_not_entered():
    ps, cmds, guard = run_guard({"envelope": {"keepout": [{"min": [0.3, -0.2, 0.0], "max": [0.7, 0.2, 0.3]}]}},
                                np.array([0.0, 0.0, -0.25, 0, 0, 0]))
    assert ps[:, 2, 3].min() >= 0.3
    assert accel_ok(cmds) and guard.overrides == 0
    assert guard.cycles_by_reason["keepout"] > 0


def test_distance_from_start_is_bounded():
    ps, cmds, guard = run_guard({"envelope": {"max_distance_m": 0.2}}, np.array([0.2, 0.1, -0.1, 0, 0, 0]))
    assert np.linalg.norm(ps[:, :3, 3] - [0.5, 0.0, 0.5], axis=1).max() <= 0.2 + 1e-6  # (the sphere curves away)
    assert accel_ok(cmds) and guard.overrides == 0
    assert guard.cycles_by_reason["distance"] > 0


def test_tilt_is_bounded():
    ps, cmds, guard = run_guard({"envelope": {"max_tilt_deg": 30.0}}, np.array([0, 0, 0, 0.8, 0.3, 0.0]))
    z = ps[:, :3, 2]
    tilt = np.degrees(np.arccos(np.clip(z @ [0, 0, -1.0], -1, 1)))
    assert tilt.max() <= 30.0 + 1e-6  # (rounding: it reaches the boundary itself)
    assert tilt[-1] > 25.0
    assert accel_ok(cmds) and guard.overrides == 0
    assert guard.cycles_by_reason["tilt"] > 0


@pytest.mark.parametrize("safety, key", [
    ({"envelope": {"workspace_min": [0, 0, 0]}}, "safety.envelope.workspace_max"),
    ({"envelope": {"workspace_min": [0, 0, 1], "workspace_max": [1, 1, 0.5]}}, "safety.envelope.workspace_max"),
    ({"envelope": {"max_tilt_deg": -3}}, "safety.envelope.max_tilt_deg"),
    ({"envelope": {"keepout": [{"min": [0, 0, 0]}]}}, "safety.envelope.keepout[0].max"),
    ({"envelope": {"bogus": 1}}, "safety.envelope.bogus"),
    ({"joints": {"limits_deg": [[10, -10]]}}, "safety.joints.limits_deg"),
    ({"singularity": {"lower": 50, "hard": 40}}, "safety.singularity.hard"),
    ({"singularity": {}}, "safety.singularity"),
])
def test_bad_safety_config_is_one_line_naming_the_key(safety, key):
    with pytest.raises(ConfigError) as e:
        load_config("configs/ur-emulated.toml", {"safety": safety})
    assert str(e.value).startswith(key) or key in str(e.value)
    assert "\n" not in str(e.value)


def test_soft_bounds_vectorised_equals_the_scalar_one():
    rng = np.random.default_rng(1)
    d = rng.uniform(-0.1, 0.5, 50)
    m, vm = rng.uniform(0.01, 0.1, 50), rng.uniform(0.1, 1, 50)
    a, j = rng.uniform(0.5, 3, 50), rng.uniform(5, 60, 50)
    want = [env.soft_bound(*x, 0.004) for x in zip(d, m, vm, a, j)]
    np.testing.assert_allclose(env.soft_bounds(d, m, vm, a, j, 0.004), want, rtol=1e-12, atol=1e-15)


def test_a_row_past_its_boundary_moves_the_command_back_out_not_to_rest():
    # one row with b < 0 (past the boundary): the projection meets it exactly, to rounding; the
    # final check once read that rounding as "over" and stopped the command (494 of these 2000)
    rng = np.random.default_rng(0)
    for _ in range(2000):
        G = rng.normal(size=(1, 6))
        b = np.array([-abs(rng.normal()) * 0.1])
        v0 = rng.normal(size=6)
        v, acted = env.project_onto_rows(v0, G, b)
        if float(G[0] @ v0) > b[0]:  # it had to act: onto the row (moving back out at the bound's rate)
            assert acted[0]
            assert abs(float(G[0] @ v) - b[0]) <= 1e-12 * (1.0 + abs(b[0])), (G, b, v)
