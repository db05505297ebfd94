"""The UR driver in the robot contract suite: against the emulated controller (always), and
against a real arm when ``VSD_UR_HOST`` names one (``VSD_UR_SERIES`` = e-series | cb3).

``make()`` starts the emulator as its own process on a free 127.0.0.N in 164-195 (the ports
are fixed; concurrent sessions must not share an address; ur-rtde's constructors hold
the GIL, so it cannot live in the test process), yields an unopened URArm and a real-time ``advance``,
and kills the emulator by PID on exit.
"""

from __future__ import annotations

import os
import time
from contextlib import contextmanager

from tests.contract.harness import RobotImpl
from vsd.config import load_config
from vsd.registry import DriverContext, robot_driver_class



class Pacer:
    """``advance(seconds)`` for a real-time robot: sleeps to absolute deadlines, so N calls of
    dt take N*dt of wall time (plain ``time.sleep`` would add each call's own overhead); after
    a pause of more than 50 ms it starts over from now."""

    def __init__(self):
        self.t_next = None

    def __call__(self, seconds: float) -> None:
        now = time.monotonic()
        if self.t_next is None or now > self.t_next + 0.05:
            self.t_next = now
        self.t_next += seconds
        time.sleep(max(0.0, self.t_next - now))


def _arm(host: str, series: str, **options):
    cfg = load_config(None, {"robot": {"rate_hz": 500.0 if series == "e-series" else 125.0}})
    # ur-rtde's receive threads at SCHED_FIFO below the daemon's control thread (as tests/ur):
    # at SCHED_OTHER on a loaded machine they starve for 100+ ms (benchmarks/ur_load.py)
    opts = {"host": host, "series": series, "speedl_acceleration": 2.0, "rtde_thread_priority": -1, **options}
    ctx = DriverContext(section="robot.options", clock_ns=time.monotonic_ns, config=cfg)
    return robot_driver_class("ur").from_config(opts, ctx)


@contextmanager
def make_emulated_ur():
    from vsd.sim_drivers.ur_emulator.process import emulator_process, free_loopback_address

    address = free_loopback_address(164, 32)
    with emulator_process(address, ["--rt-priority", "70"]):  # realtime, as a real controller
        arm = _arm(address, "e-series")
        try:
            yield arm, Pacer()
        finally:
            arm.close()


@contextmanager
def make_real_ur():
    arm = _arm(os.environ["VSD_UR_HOST"], os.environ.get("VSD_UR_SERIES", "e-series"))
    try:
        yield arm, Pacer()
    finally:
        arm.close()


ROBOT_IMPLEMENTATIONS = [
    RobotImpl(name="ur-emulated", make=make_emulated_ur, test_speed=0.02, motion_tolerance=0.35),
    RobotImpl(name="ur-real", make=make_real_ur, test_speed=0.01, motion_tolerance=0.35,
              skip_reason=None if os.environ.get("VSD_UR_HOST") else "VSD_UR_HOST is not set (no real UR arm)"),
]
