"""The safety guard's compiled path (vsd/control/kernels/guard.py) against its numpy reference
(vsd/control/safety.py): two guards with their own limiters see the same robot states, cycle by
cycle, on trajectories that press on every kind of boundary (with late readings, so the output
check clips and overrides too); their targets and outputs agree to 1e-12, and so do the
reasons, counters and closest distances."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from vsd.config import load_config
from vsd.control import envelope as env
from vsd.control.limiter import VelocityLimiter
from vsd.control.safety import SafetyGuard
from vsd.geometry.se3 import rot_from_thetau
from vsd.interfaces import RobotInfo

pytest.importorskip("numba")

DT = 0.002
V = np.array([0.25] * 3 + [1.0] * 3)
A = np.array([1.0] * 3 + [3.0] * 3)
J = np.array([20.0] * 3 + [60.0] * 3)
TOL = 1e-12


def _pair(cfg, info, n, v, a, j):
    guards = [SafetyGuard(cfg, info, DT), SafetyGuard(cfg, info, DT)]
    guards[1].use_compiled()
    return guards, VelocityLimiter(n, DT, v, a, j)


class _Probe:
    """What check_output reads and writes of a limiter, on a copy of its output (so both guards
    check the very same limiter state; the reference's guard then drives the real one)."""

    def __init__(self, lim, out):
        self.limits_hit, self.max_acceleration, self.velocity = lim.limits_hit, lim.max_acceleration, out.copy()

    def reset(self, velocity):
        self.velocity = np.array(velocity, dtype=float)


def _step_both(guards, lim, target, state, k, diffs):
    """One cycle: both guards constrain the same target for the same state and limiter, the
    limiter steps on the reference's target, both check that same output.  Appends the cycle's
    largest difference (targets and outputs); returns the reference's output."""
    ref, fast = guards
    t_fast = np.array(fast.constrain(list(target), state, lim))
    t_ref = np.array(ref.constrain(list(target), state, lim))
    assert ref.reasons == fast.reasons, (k, env.reason_names(ref.reasons), env.reason_names(fast.reasons))
    u = lim.update(t_ref.tolist(), k * DT).copy()
    o_fast = fast.check_output(u.copy(), _Probe(lim, u)).copy()
    o_ref = ref.check_output(u.copy(), lim).copy()
    assert ref.reasons == fast.reasons, (k, env.reason_names(ref.reasons), env.reason_names(fast.reasons))
    diffs.append(max(np.max(np.abs(t_fast - t_ref)), np.max(np.abs(o_fast - o_ref))))
    return o_ref


def _same_summaries(guards, md_tol=1e-9):
    a, b = (g.summary() for g in guards)
    assert a["cycles_by_reason"] == b["cycles_by_reason"]
    assert (a["overrides"], a["clips"]) == (b["overrides"], b["clips"])
    assert a["min_distance"].keys() == b["min_distance"].keys()
    for k, d in a["min_distance"].items():
        assert abs(b["min_distance"][k] - d) <= md_tol, (k, d, b["min_distance"][k])
    return a


def test_envelope_rows_match_the_reference():
    cfg = load_config(None, {"safety": {"envelope": {
        "workspace_min": [0.2, -0.4, 0.1], "workspace_max": [0.45, 0.4, 0.8],
        "keepout": [{"min": [0.3, -0.3, 0.3], "max": [0.5, -0.05, 0.7]}],
        "max_tilt_deg": 12.0, "max_distance_m": 0.12}}})
    info = RobotInfo("t", "arm", "twist", tuple("abcdef"), 500.0, V, A, J)
    guards, lim = _pair(cfg, info, 6, V, A, J)
    p = np.array([0.4, 0.0, 0.5])
    R = rot_from_thetau([math.pi, 0.0, 0.0])  # tool down
    seen, diffs = [], []
    schedule = [[0.1, 0.0, 0.0, 0.0, 0.0, 0.0], [0.0, -0.1, 0.0, 0.3, 0.0, 0.0],
                [-0.1, 0.05, 0.1, 0.0, 0.4, 0.0], [0.05, -0.1, -0.2, -0.3, 0.0, 0.2]]
    for k in range(2400):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, p
        seen.append(T)
        state = SimpleNamespace(b_T_e=seen[max(0, k - 3 * (k // 600 % 2))])  # every other phase 3 periods late
        out = _step_both(guards, lim, schedule[k // 600], state, k, diffs)
        p = p + out[:3] * DT
        R = rot_from_thetau(out[3:] * DT) @ R
    lim.release()
    s = _same_summaries(guards, md_tol=1e-6)  # acos near a zero tilt: 1e-16 in the cosine is 1e-8 rad
    assert max(diffs) <= TOL
    for reason in ("workspace", "keepout", "tilt", "distance"):
        assert s["cycles_by_reason"][reason] > 0, s
    assert s["clips"] > 0 and s["overrides"] > 0, s  # the late readings: the output check acted


def test_joint_rows_and_singularity_on_the_ur_model_match_the_reference():
    from vsd.sim_drivers.ur_emulator.arm import ArmModel
    from vsd.sim_drivers.ur_emulator.kinematics import MODELS

    limits = [[-360.0, 360.0]] * 6
    limits[2] = [-360.0, 80.0]
    cfg = load_config("configs/ur-emulated.toml", {"safety": {"joints": {"kinematics": "ur5e", "limits_deg": limits},
                                                              "singularity": {"lower": 12.0, "hard": 40.0}}})
    info = RobotInfo("t", "arm", "twist", tuple("abcdef"), 500.0, V, A, J,
                     joint_position_limits_rad=np.tile([-2 * math.pi, 2 * math.pi], (6, 1)))
    guards, lim = _pair(cfg, info, 6, V, A, J)
    arm = ArmModel(MODELS["ur5e"], np.array([2.837, -1.529, 1.235, -1.24, -1.791, 2.417]))
    seen, diffs = [], []
    for k in range(1500):
        seen.append((arm.q.copy(), arm.dq.copy(), arm.b_T_tcp.copy()))
        q, dq, T = seen[max(0, len(seen) - 1 - 5)]  # read 5 periods late: the output check acts
        out = _step_both(guards, lim, [0.05, 0.05, -0.2, 0.0, 0.0, 0.2], SimpleNamespace(b_T_e=T, q=q, dq=dq),
                         k, diffs)
        arm.speedl(out, 3.0)
        arm.step(DT)
    lim.release()
    s = _same_summaries(guards)
    assert max(diffs) <= TOL
    assert s["cycles_by_reason"]["joint"] > 0 and s["cycles_by_reason"]["singularity"] > 0, s
    assert abs(guards[0].cond - guards[1].cond) <= 1e-12 * guards[0].cond


def test_arm_model_matches_the_emulators_kinematics():
    from vsd.control.kernels import guard as kg
    from vsd.sim_drivers.ur_emulator.kinematics import MODELS, jacobian

    rng = np.random.default_rng(5)
    for name, model in MODELS.items():
        dh = kg.pack_dh(model)
        for q in [rng.uniform(-math.pi, math.pi, 6) for _ in range(50)] + [np.zeros(6)]:
            J_ref, T_ref = jacobian(model, q)
            J, T, J_inv = np.zeros((6, 6)), np.zeros((4, 4)), np.zeros((6, 6))
            cond = kg.ur_inverse_jacobian(dh, q, J, T, J_inv)
            np.testing.assert_allclose(J, J_ref, rtol=0, atol=1e-14)
            np.testing.assert_allclose(T, T_ref, rtol=0, atol=1e-14)
            try:
                J_inv_ref = np.linalg.solve(J_ref, np.eye(6))
            except np.linalg.LinAlgError:
                assert cond == math.inf
                continue
            cond_ref = np.linalg.norm(J_ref) * np.linalg.norm(J_inv_ref)
            if cond_ref > 1e8:  # numerically singular (q = 0: the arm stretched out): both huge
                assert cond > 1e6, (name, q, cond, cond_ref)
                continue
            assert abs(cond - cond_ref) <= 1e-12 * cond_ref * cond_ref, (name, q, cond, cond_ref)
            np.testing.assert_allclose(J_inv, J_inv_ref, rtol=0, atol=1e-14 * cond_ref * np.max(np.abs(J_inv_ref)))
            assert kg.ur_condition(dh, q) == cond


def test_joint_velocity_robot_rows_match_the_reference():
    cfg = load_config("configs/ptu-emulated.toml", {"safety": {"joints": {"limits_deg": [[2.0, 150.0], [-60.0, 5.0]]}}})
    v, a, j = np.array([1.0, 1.0]), np.array([8.0, 8.0]), np.array([200.0, 200.0])
    info = RobotInfo("t", "ptu", "joint_velocity", ("pan", "tilt"), 500.0, v, a, j)
    guards, lim = _pair(cfg, info, 2, v, a, j)
    q, seen, diffs = np.radians([6.0, -4.0]), [], []
    dq = np.zeros(2)
    for k in range(1000):
        seen.append((q.copy(), dq.copy()))
        qs, dqs = seen[max(0, k - 4 * (k // 250 % 2))]
        out = _step_both(guards, lim, [-0.5, 0.6] if k < 500 else [0.3, -0.2], SimpleNamespace(
            b_T_e=np.eye(4), q=qs, dq=dqs), k, diffs)
        dq = out.copy()
        q = q + out * DT
    lim.release()
    s = _same_summaries(guards)
    assert max(diffs) <= TOL
    assert s["cycles_by_reason"]["joint"] > 0, s


def test_reason_bits_agree_with_the_envelope():
    from vsd.control.kernels import guard as kg

    assert (kg._WORKSPACE, kg._KEEPOUT, kg._TILT, kg._DISTANCE, kg._JOINT) == tuple(
        env.REASON_BITS[r] for r in ("workspace", "keepout", "tilt", "distance", "joint"))
