"""The joint guard with a stale reading, offline: a pan-tilt unit at 200 Hz driven into its pan
limit while its driver bridges missed reads with the last reading (the Dynamixel driver does so
for up to 80 ms, ``silent_after_ms``; each bridged reading keeps its own, older stamp).  Told the
reading's age, the guard predicts over it: the pan stays inside its limit, the commands keep the
limiter's acceleration limit and no cycle needs an "override".  Told nothing (age 0) the same
freeze carries the pan past the limit: the case that failed the daemon test
tests/safety/test_ptu_joint_limits.py under load."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vsd.config import load_config
from vsd.control.limiter import VelocityLimiter
from vsd.control.safety import SafetyGuard
from vsd.interfaces import RobotInfo, RobotState

RATE_HZ = 200.0
DT = 1.0 / RATE_HZ
V, A, J = np.array([1.0, 1.0]), np.array([8.0, 8.0]), np.array([200.0, 200.0])
PAN_MIN_DEG = 3.0


def drive(freeze_from: int, freeze_cycles: int, tell_age: bool, kernels: bool = False) -> dict:
    cfg = load_config("configs/ptu-emulated.toml",
                      {"safety": {"joints": {"limits_deg": [[PAN_MIN_DEG, 150.0], [-60.0, 60.0]]}}})
    info = RobotInfo(name="t", kind="ptu", command_space="joint_velocity", joint_names=("pan", "tilt"),
                     control_rate_hz=RATE_HZ, max_velocity=V, max_acceleration=A, max_jerk=J,
                     joint_position_limits_rad=np.radians([[-150.0, 150.0], [-60.0, 60.0]]))
    lim = VelocityLimiter(2, DT, V, A, J)
    guard = SafetyGuard(cfg, info, DT)
    if kernels:
        guard.use_compiled()
    q, dq = np.radians([40.0, 0.0]), np.zeros(2)
    reading = None
    pan, cmds = [], []
    try:
        for k in range(600):
            now_ns = int(round(k * DT * 1e9))
            if reading is None or not (freeze_from <= k < freeze_from + freeze_cycles):
                reading = RobotState(stamp_ns=now_ns, q=q.copy(), dq=dq.copy(), b_T_e=np.eye(4), v_b=np.zeros(6))
            age_s = (now_ns - reading.stamp_ns) * 1e-9 if tell_age else 0.0
            target = guard.constrain([-1.0, 0.0], reading, lim, age_s)  # full speed into the pan limit
            out = guard.check_output(lim.update(target, k * DT), lim).copy()
            dq = out  # the servo follows its goal velocity within the period (ideal)
            q = q + out * DT
            pan.append(q[0])
            cmds.append(out)
    finally:
        lim.release()
    return {"pan_min_deg": math.degrees(min(pan)), "overrides": guard.overrides,
            "acc": np.abs(np.diff(np.array(cmds), axis=0)) / DT, "joint_cycles": guard.cycles_by_reason["joint"]}


# the freeze starts while the pan brakes into its margin (5 deg): from the approach at 1 rad/s
# (40 -> 8 deg takes ~0.56 s = 112 cycles) to the last degree before the limit
@pytest.mark.parametrize("freeze_from", [90, 110, 125, 140, 160])
@pytest.mark.parametrize("kernels", [False, True])
def test_a_bridged_reading_of_80_ms_does_not_carry_the_pan_past_its_limit(freeze_from, kernels):
    r = drive(freeze_from, 16, tell_age=True, kernels=kernels)
    assert r["joint_cycles"] > 0
    assert r["pan_min_deg"] >= PAN_MIN_DEG - 1e-9, r["pan_min_deg"]
    assert r["pan_min_deg"] < PAN_MIN_DEG + 0.5  # it went to the limit
    assert r["overrides"] == 0
    assert np.all(r["acc"] <= A * (1 + 1e-6) + 1e-9)


def test_without_the_age_the_same_freeze_passes_the_limit():
    worst = min(drive(f, 16, tell_age=False)["pan_min_deg"] for f in (90, 110, 125, 140, 160))
    assert worst < PAN_MIN_DEG - 0.1, worst
