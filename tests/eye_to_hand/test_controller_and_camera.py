"""Eye-to-hand in the control step (ServoController with robot.camera_mount = "fixed") on the
simulated arm, and the simulated camera rendering the target the tool carries."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np

from vsd.config import load_config
from vsd.geometry.camera import project, transform_points
from vsd.geometry.se3 import inv
from vsd.interfaces import CameraInfo, Frame
from vsd.registry import DriverContext, camera_driver_class
from vsd.runtime.clock import FakeClock
from vsd.vision.measurement import Measurement
from vsd.vision.processing import Processor

from tests.test_controller import Loop

E2H = Path(__file__).resolve().parents[2] / "configs" / "sim-eye-to-hand.toml"


class WorldLoop(Loop):
    """tests.test_controller.Loop measuring through the simulated world (either mount)."""

    def measure(self, t):
        s = self.arm.read_state()
        c_T_o = inv(self.world.w_T_c(s.b_T_e, self.cfg.robot.e_T_c)) @ self.world.w_T_o_at(t, s.b_T_e)
        p = transform_points(c_T_o, self.cfg.target.points)
        return Measurement(valid=not self.hidden(t), seq=0, capture_s=t, done_s=t + self.latency_s,
                           points_px=project(self.cfg.camera.K, p), Z=p[:, 2], c_T_o=c_T_o)


def e2h_overrides(**control):
    over = tomllib.loads(E2H.read_text())
    over["control"].update(control)
    return over


def test_fixed_camera_servo_converges_like_the_hand_on_the_same_relative_start():
    hand = WorldLoop({"control": {"target_motion": "none"}})
    fixed = WorldLoop(e2h_overrides())
    assert fixed.ctl.mount.fixed and fixed.ctl.kernels == "numpy"
    start = fixed.error_px()
    assert abs(start - hand.error_px()) < 0.5 and start > 50  # the same relative start
    errs = {"hand": [], "fixed": []}
    for _ in range(12):
        for name, loop in (("hand", hand), ("fixed", fixed)):
            loop.run(0.5)
            errs[name].append(loop.error_px())
    assert fixed.ctl.converged and hand.ctl.converged
    assert errs["fixed"][-1] < 0.1
    # the same descent to within a few pixels (the limits act on different tool twists)
    assert np.max(np.abs(np.subtract(errs["fixed"], errs["hand"]))) < 0.1 * start


def test_fixed_camera_with_the_wrong_sign_runs_away():
    """Control for the sign: the opposite tool twist (the camera's own) drives the error up."""
    loop = WorldLoop(e2h_overrides())
    start = loop.error_px()
    loop.ctl.mount = _Negated(loop.ctl.mount)
    loop.run(1.0)
    assert loop.error_px() > start


class _Negated:
    """The fixed mount with the tool twist's sign flipped."""

    fixed = True

    def __init__(self, mount):
        self._m = mount

    def tool_twist_base(self, v_c, b_T_e):
        return -self._m.tool_twist_base(v_c, b_T_e)

    def features_motion(self, b_T_e_now, b_T_e_cap):
        return self._m.features_motion(b_T_e_now, b_T_e_cap)


def test_sim_camera_renders_the_target_on_the_tool_from_the_fixed_camera():
    cfg = load_config(E2H)
    clock = FakeClock()
    pose = [(0, cfg.sim.b_T_e0)]
    ctx = DriverContext(section="camera.options", clock_ns=clock.now_ns, config=cfg,
                        pose_source=lambda: pose[0], extras={"clock": clock, "t0_ns": clock.now_ns()})
    cam = camera_driver_class("sim").from_config({"noise_sigma": 0.0}, ctx)
    proc = Processor(cfg, CameraInfo(cfg.camera.width, cfg.camera.height, cfg.camera.fps, cfg.camera.K), t0_ns=0)
    cam.open()
    try:
        for dx in (0.0, 0.03):  # the tool moves the target across the fixed camera's image
            b_T_e = cfg.sim.b_T_e0.copy()
            b_T_e[:3, 3] += [dx, 0.0, 0.0]
            pose[0] = (0, b_T_e)
            frame = cam.read(timeout_s=1.0)
            m = proc.process(Frame(image=frame.image, seq=frame.seq, stamp_ns=frame.stamp_ns))
            c_T_o = inv(cfg.robot.b_T_c) @ b_T_e @ cfg.sim.e_T_o
            truth = project(cfg.camera.K, transform_points(c_T_o, cfg.target.points))
            assert m.valid
            assert np.max(np.linalg.norm(m.points_px - truth, axis=1)) < 0.5
    finally:
        cam.close()
