"""The control step in closed loop on the simulated arm with an ideal, delayed camera (fake
clock: seconds of servoing in milliseconds)."""

import numpy as np
import pytest

from vsd.config import load_config
from vsd.geometry.camera import project, transform_points
from vsd.geometry.se3 import inv
from vsd.interfaces import RobotCommand
from vsd.registry import DriverContext, robot_driver_class
from vsd.runtime.clock import FakeClock
from vsd.runtime.controller import ServoController
from vsd.sim_drivers.world import SimWorld
from vsd.vision.measurement import Measurement

DT = 0.002


class Loop:
    """Control at 500 Hz; an exact camera at 30 Hz whose measurements arrive ``latency_s`` late."""

    def __init__(self, over=None, latency_s=0.06, fps=30.0):
        self.cfg = load_config(None, over or {})
        self.clock = FakeClock(start_ns=0)
        ctx = DriverContext("robot.options", self.clock.now_ns, self.cfg)
        self.arm = robot_driver_class("sim-arm").from_config(self.cfg.robot.options, ctx)
        self.arm.open()
        self.ctl = ServoController(self.cfg, self.arm.info)
        self.latency_s, self.frame_dt = latency_s, 1.0 / fps
        self.pending = []  # (available_s, Measurement)
        self.meas = None
        self.t = 0.0
        self.next_frame = 0.0
        self.commands = []
        self.hidden = lambda t: False
        self.world = SimWorld.from_config(self.cfg)

    def measure(self, t):
        s = self.arm.read_state()
        w_T_c = self.cfg.sim.w_T_b @ s.b_T_e @ self.cfg.robot.e_T_c
        c_T_o = inv(w_T_c) @ self.world.w_T_o(t)
        p = transform_points(c_T_o, self.cfg.target.points)
        valid = not self.hidden(t)
        return Measurement(valid=valid, seq=0, capture_s=t, done_s=t + self.latency_s,
                           points_px=project(self.cfg.camera.K, p), Z=p[:, 2], c_T_o=c_T_o)

    def run(self, seconds):
        for _ in range(int(round(seconds / DT))):
            if self.t >= self.next_frame - 1e-12:
                self.pending.append((self.t + self.latency_s, self.measure(self.t)))
                self.next_frame += self.frame_dt
            while self.pending and self.pending[0][0] <= self.t + 1e-12:
                self.meas = self.pending.pop(0)[1]
            s = self.arm.read_state()
            cmd = self.ctl.step(self.t, s, self.meas).copy()
            self.arm.write_command(RobotCommand("twist", cmd))
            self.commands.append(cmd)
            self.clock.advance(DT)
            self.t += DT
        return self

    def error_px(self):
        m = self.measure(self.t)
        return float(np.max(np.linalg.norm(m.points_px - self.ctl.goal_px, axis=1)))


@pytest.mark.parametrize("predict", [True, False])
def test_converges_despite_camera_latency(predict):
    loop = Loop({"control": {"predict": predict}}).run(8.0)
    assert loop.error_px() < 0.05
    assert loop.ctl.converged


def test_latency_compensation_makes_the_descent_smoother():
    """With 100 ms latency and a high gain, prediction keeps the feature error monotone."""
    over = {"control": {"gain": 4.0, "delay_aware": False}}
    errs = {}
    for predict in (True, False):
        loop = Loop({"control": {**over["control"], "predict": predict}}, latency_s=0.1)
        e = []
        for _ in range(40):
            loop.run(0.1)
            e.append(loop.error_px())
        errs[predict] = np.array(e)
    rises = {k: float(np.sum(np.clip(np.diff(v), 0, None))) for k, v in errs.items()}
    assert rises[True] < 0.2 * max(rises[False], 1e-9) or rises[True] < 0.05
    assert errs[True][-1] < 0.05


def test_delay_aware_clamp_engages_for_long_delays_without_prediction():
    loop = Loop({"control": {"gain": 50.0, "predict": False}}, latency_s=0.1).run(1.0)
    st = loop.ctl.status
    assert st.gain_clamped and st.gain < 50.0
    assert st.gain == pytest.approx(st.gain_bound)


def test_start_up_is_continuous():
    loop = Loop()
    while loop.ctl.status.mode != "servoing":
        loop.run(DT)
    # First servo cycle: the blended target equals the previous command (rest), not the law's jump.
    assert np.allclose(loop.ctl.last_target, 0.0, atol=1e-12)
    loop.run(0.5)  # after 5 time constants the blend has joined the law
    assert np.max(np.abs(loop.ctl.last_target)) > 0.01
    c = np.array(loop.commands)
    acc = np.diff(np.vstack([np.zeros(6), c]), axis=0) / DT
    assert np.all(np.abs(acc) <= loop.cfg.robot.limits.acceleration * (1 + 1e-3))


def test_stale_measurement_stops_smoothly_and_servo_resumes():
    loop = Loop()
    loop.hidden = lambda t: 1.0 <= t < 2.0
    loop.run(1.9)
    assert loop.ctl.status.mode == "target_lost"
    assert np.allclose(loop.commands[-1], 0.0)
    loop.run(6.0)
    assert loop.ctl.converged and loop.error_px() < 0.1


def test_queued_setpoints_apply_in_the_control_thread():
    loop = Loop().run(0.5)
    loop.ctl.submit("disable")
    loop.run(1.0)
    assert loop.ctl.status.mode == "disabled" and np.allclose(loop.commands[-1], 0.0)
    loop.ctl.submit("enable")
    loop.ctl.submit("law", "pbvs")
    loop.run(6.0)
    assert loop.ctl.law_name == "pbvs" and loop.ctl.converged
    loop.ctl.submit("stop")
    loop.run(0.01)
    assert loop.ctl.status.mode == "stopped"


def test_moving_target_is_followed_without_proportional_lag():
    rms = {}
    for mode in ("estimate", "none"):
        loop = Loop({"sim": {"target_motion": "circle", "motion_amplitude_m": 0.03, "motion_period_s": 8.0},
                     "control": {"target_motion": mode}}).run(6.0)
        e = []
        for _ in range(40):
            loop.run(0.1)
            e.append(loop.error_px())
        rms[mode] = float(np.sqrt(np.mean(np.square(e))))
    # A proportional law lags a target moving at ~32 px/s by ~v/lambda = 21 px; feeding the
    # estimated target velocity forward removes most of it.
    assert rms["none"] > 15.0
    assert rms["estimate"] < 0.35 * rms["none"]


def test_pose_history_lookup_matches_a_full_scan():
    from vsd.runtime.controller import PoseHistory

    rng = np.random.default_rng(0)
    h = PoseHistory(64)
    ts = np.cumsum(rng.uniform(0.0015, 0.0025, 300))  # irregular periods (jitter)
    for i, t in enumerate(ts):
        T = np.eye(4)
        T[0, 3] = i
        h.push(t, T)
        for q in rng.uniform(ts[max(0, i - 80)], t + 0.01, 5):
            older = [j for j in range(max(0, i - 63), i + 1) if ts[j] <= q]
            got = h.at(q)
            if not older:
                assert got is None
            else:
                assert got is not None and got[0, 3] == older[-1]
