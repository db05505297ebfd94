"""Interface-level simulated hardware for the contract suites: the sim arm and the sim camera
on a fake clock (advance() steps the clock, so these checks take milliseconds)."""

from __future__ import annotations

from contextlib import contextmanager

from tests.contract.harness import CameraImpl, RobotImpl
from vsd.config import load_config
from vsd.registry import DriverContext, camera_driver_class, robot_driver_class
from vsd.runtime.clock import FakeClock


@contextmanager
def make_sim_arm():
    cfg = load_config(None)
    clock = FakeClock()
    ctx = DriverContext(section="robot.options", clock_ns=clock.now_ns, config=cfg, extras={"clock": clock})
    yield robot_driver_class("sim-arm").from_config(cfg.robot.options, ctx), clock.advance


@contextmanager
def make_sim_camera():
    cfg = load_config(None)
    clock = FakeClock()
    pose = (0.0, cfg.sim.b_T_e0)
    ctx = DriverContext(section="camera.options", clock_ns=clock.now_ns, config=cfg,
                        pose_source=lambda: pose, extras={"clock": clock, "t0_ns": clock.now_ns()})
    yield camera_driver_class("sim").from_config(cfg.camera.options, ctx), clock.advance


ROBOT_IMPLEMENTATIONS = [RobotImpl(name="sim-arm", make=make_sim_arm, test_speed=0.05, motion_tolerance=0.1)]
CAMERA_IMPLEMENTATIONS = [CameraImpl(name="sim-camera", make=make_sim_camera)]
