"""The joint guard on the UR emulator's own arm model, offline (no network, no load): a twist that
drives the elbow into its limit, the joint state read up to 5 control periods late.  The elbow
stays inside its limit and the commands keep the limiter's acceleration limit (without the
guard the same twist takes the elbow to 102 deg)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from vsd.config import load_config
from vsd.control.limiter import VelocityLimiter
from vsd.control.safety import SafetyGuard
from vsd.interfaces import RobotInfo
from vsd.sim_drivers.ur_emulator.arm import ArmModel
from vsd.sim_drivers.ur_emulator.kinematics import MODELS

DT = 0.002
V = np.array([0.25] * 3 + [1.0] * 3)
A = np.array([1.0] * 3 + [3.0] * 3)
J = np.array([20.0] * 3 + [60.0] * 3)
Q0 = np.array([2.837, -1.529, 1.235, -1.24, -1.791, 2.417])  # configs/ur-emulated.toml's start


@pytest.mark.parametrize("lag_periods", [0, 5])
def test_elbow_stays_inside_its_limit(lag_periods):
    limits = [[-360.0, 360.0]] * 6
    limits[2] = [-360.0, 80.0]
    cfg = load_config("configs/ur-emulated.toml", {"safety": {"joints": {"kinematics": "ur5e", "limits_deg": limits}}})
    info = RobotInfo("t", "arm", "twist", tuple("abcdef"), 500.0, V, A, J,
                     joint_position_limits_rad=np.tile([-2 * math.pi, 2 * math.pi], (6, 1)))
    lim = VelocityLimiter(6, DT, V, A, J)
    guard = SafetyGuard(cfg, info, DT)
    arm = ArmModel(MODELS["ur5e"], Q0.copy())
    seen, cmds, q3 = [], [], []
    for k in range(2000):
        seen.append((arm.q.copy(), arm.dq.copy(), arm.b_T_tcp.copy()))
        q, dq, T = seen[max(0, len(seen) - 1 - lag_periods)]
        state = SimpleNamespace(b_T_e=T, q=q, dq=dq)
        target = guard.constrain([0.05, 0.05, -0.2, 0.0, 0.0, 0.2], state, lim)  # pulls the elbow open
        out = guard.check_output(lim.update(target, k * DT), lim).copy()
        arm.speedl(out, 3.0)
        arm.step(DT)
        cmds.append(out)
        q3.append(arm.q[2])
    lim.release()
    assert guard.cycles_by_reason["joint"] > 0
    assert max(q3) <= math.radians(80.0)
    assert max(q3) > math.radians(79.5)  # it went to the limit
    acc = np.abs(np.diff(np.array(cmds), axis=0)) / DT
    assert np.all(acc <= A * (1 + 1e-6) + 1e-9)
