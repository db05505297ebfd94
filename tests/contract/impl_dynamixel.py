"""Pan-tilt implementations for the robot contract suite.

* sim-ptu: the interface-level simulated PTU on a fake clock (milliseconds).
* dynamixel-emulated: the real DynamixelPTU driver, through the unmodified dynamixel-sdk, into
  ``vsd emulate dynamixel`` (a child process behind a pty), with the options of
  configs/ptu-emulated.toml; advance = PacedSleep (below).
* dynamixel-hardware: the same driver on real servos when ``VSD_DYNAMIXEL_PORT`` names the
  adapter (IDs from ``VSD_DYNAMIXEL_IDS``, default "1,2"); skipped otherwise.  It moves the
  servos slowly (0.25 rad/s for 1 s): make sure the unit can turn.

``advance`` of the emulated and real units is :class:`PacedSleep`: "let s seconds pass" on a
timeline, so a loaded machine's sleep overshoot (1-2 ms per 5 ms sleep at load 9 on 2 cores)
does not add up to 30 % more motion than the contract's v * t.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

from tests.contract.harness import RobotImpl
from vsd.config import load_config
from vsd.registry import DriverContext, robot_driver_class
from vsd.runtime.clock import FakeClock

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "ptu-emulated.toml"


class PacedSleep:
    """``advance(s)``: sleep until the previous target + s (so overshoots do not accumulate);
    the timeline restarts at now after a gap (the caller did other work for > 50 ms)."""

    def __init__(self):
        self.target = None

    def __call__(self, seconds: float) -> None:
        now = time.monotonic()
        if self.target is None or now - self.target > 0.05:
            self.target = now
        self.target += seconds
        delay = self.target - time.monotonic()
        if delay > 0:
            time.sleep(delay)


def _config():
    return load_config(CONFIG)


@contextmanager
def make_sim_ptu():
    cfg = _config()
    clock = FakeClock()
    ctx = DriverContext(section="robot.options", clock_ns=clock.now_ns, config=cfg, extras={"clock": clock})
    options = {"initial_deg": [6.0, -4.0], "tilt_offset_m": [0.0, 0.0, 0.05]}
    yield robot_driver_class("sim-ptu").from_config(options, ctx), clock.advance


@contextmanager
def make_emulated():
    from vsd.sim_drivers.dynamixel_emulator.launcher import EmulatorProcess

    cfg = _config()
    d = tempfile.mkdtemp(prefix="vsd-dxl-")
    emu = None
    try:
        link = f"{d}/ttyDXL"
        emu = EmulatorProcess(link, (1, 2), ["--rt-priority", "50"])
        options = dict(cfg.robot.options, port=link)
        options.pop("emulator", None)
        ctx = DriverContext(section="robot.options", clock_ns=time.monotonic_ns, config=cfg)
        yield robot_driver_class("dynamixel-ptu").from_config(options, ctx), PacedSleep()
    finally:
        if emu is not None:
            emu.stop()
        shutil.rmtree(d, ignore_errors=True)


@contextmanager
def make_hardware():
    cfg = _config()
    ids = [int(x) for x in os.environ.get("VSD_DYNAMIXEL_IDS", "1,2").split(",")]
    options = {"port": os.environ["VSD_DYNAMIXEL_PORT"], "ids": ids, "latency_timer_ms": 1.0}
    ctx = DriverContext(section="robot.options", clock_ns=time.monotonic_ns, config=cfg)
    yield robot_driver_class("dynamixel-ptu").from_config(options, ctx), PacedSleep()


ROBOT_IMPLEMENTATIONS = [
    RobotImpl(name="sim-ptu", make=make_sim_ptu, test_speed=0.25, motion_tolerance=0.1),
    # 0.25 rad/s is ~10 velocity units (0.024 rad/s each): quantisation stays below 3 %
    RobotImpl(name="dynamixel-emulated", make=make_emulated, test_speed=0.25, motion_tolerance=0.2),
    RobotImpl(name="dynamixel-hardware", make=make_hardware, test_speed=0.25, motion_tolerance=0.25,
              skip_reason=None if os.environ.get("VSD_DYNAMIXEL_PORT") else
              "set VSD_DYNAMIXEL_PORT=/dev/ttyUSB0 (and VSD_DYNAMIXEL_IDS) to run on real servos"),
]
