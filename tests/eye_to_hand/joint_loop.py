"""A kinematic UR5e in closed loop with the ServoController (fake time, no I/O): the joints
integrate ``qdot = J_b^-1 v_b`` of the commanded TCP twist, the camera on the flange (or fixed,
the target then on the flange) sees four target points exactly (30 Hz, no latency).  For the joint-limit secondary task's tests."""

from __future__ import annotations

import numpy as np

from vsd.config import load_config
from vsd.geometry.camera import project, transform_points
from vsd.geometry.se3 import hom, inv, rpy_to_rot
from vsd.interfaces import RobotInfo, RobotState
from vsd.runtime.controller import ServoController
from vsd.sim_drivers.ur_emulator.kinematics import MODELS, forward, jacobian
from vsd.vision.measurement import Measurement

DT = 0.01  # a 100 Hz control loop: few steps per test
MODEL = MODELS["ur5e"]
Q_GOAL = np.array([0.2, -1.7, 1.7, -1.6, -1.57, 0.25])
#: the start: every joint a little off the goal's (wrist 3 well below it)
Q_START = Q_GOAL + np.array([0.08, 0.06, -0.08, 0.1, 0.08, -0.35])


#: the target on the tool when the camera is fixed (it faces back along the tool's z axis)
E_T_O = hom(rpy_to_rot(np.radians([180.0, 0.0, 0.0])), [0.0, 0.0, 0.05])


def overrides(avoid: dict | None, limits_deg, mount: str = "hand") -> dict:
    over = {"control": {"law": "ibvs", "gain": 1.0, "target_motion": "none", "startup_time_constant_s": 0.0},
            "robot": {"rate_hz": 1.0 / DT, "limits": {"velocity": [1.0] * 3 + [3.0] * 3, "acceleration": [20.0] * 3 + [60.0] * 3,
                                 "jerk": [500.0] * 3 + [1500.0] * 3}},
            "safety": {"joints": {"limits_deg": limits_deg, "kinematics": "ur5e"}}}
    if avoid is not None:
        over["control"]["joint_limit_avoidance"] = avoid
    if mount == "fixed":  # the camera stands where it sees the goal with the arm at Q_GOAL
        cd_T_o = load_config(None).goal.cd_T_o
        over["robot"]["camera_mount"] = "fixed"
        over["robot"]["b_T_c"] = (forward(MODEL, Q_GOAL) @ E_T_O @ inv(cd_T_o)).tolist()
        over["sim"] = {"e_T_o": E_T_O.tolist()}
    return over


class JointLoop:
    def __init__(self, avoid: dict | None, limits_deg, q0=Q_START, mount: str = "hand"):
        self.cfg = cfg = load_config(None, overrides(avoid, limits_deg, mount))
        lim = cfg.robot.limits
        info = RobotInfo(name="ur5e-model", kind="arm", command_space="twist",
                         joint_names=tuple(f"q{i}" for i in range(6)), control_rate_hz=1.0 / DT,
                         max_velocity=lim.velocity, max_acceleration=lim.acceleration, max_jerk=lim.jerk)
        self.ctl = ServoController(cfg, info, kernels="numpy")
        self.q = np.array(q0, float)
        self.e_T_c = cfg.robot.e_T_c
        self.b_T_o = forward(MODEL, Q_GOAL) @ self.e_T_c @ cfg.goal.cd_T_o  # the goal is reachable at Q_GOAL
        self.fixed = cfg.robot.b_T_c if mount == "fixed" else None
        self.t = 0.0
        self.meas = None
        self.next_frame = 0.0
        self.error_norm_px: list[float] = []  # ||s - s*|| per frame
        self.q_log: list[np.ndarray] = []

    def run(self, seconds: float) -> "JointLoop":
        K = self.cfg.camera.K
        pts = self.cfg.target.points
        for _ in range(int(round(seconds / DT))):
            b_T_e = forward(MODEL, self.q)
            if self.t >= self.next_frame - 1e-12:
                c_T_o = (inv(b_T_e @ self.e_T_c) @ self.b_T_o if self.fixed is None
                         else inv(self.fixed) @ b_T_e @ E_T_O)
                p = transform_points(c_T_o, pts)
                uv = project(K, p)
                self.meas = Measurement(valid=True, seq=0, capture_s=self.t, done_s=self.t, points_px=uv,
                                        Z=p[:, 2].copy(), c_T_o=c_T_o)
                self.error_norm_px.append(float(np.linalg.norm(uv - self.ctl.goal_px)))
                self.q_log.append(self.q.copy())
                self.next_frame += 1.0 / 30.0
            state = RobotState(stamp_ns=int(self.t * 1e9), q=self.q.copy(), dq=np.zeros(6), b_T_e=b_T_e,
                               v_b=np.zeros(6))
            v_b = self.ctl.step(self.t, state, self.meas).copy()
            J_b, _ = jacobian(MODEL, self.q)
            self.q = self.q + np.linalg.solve(J_b, v_b) * DT
            self.t += DT
        return self
