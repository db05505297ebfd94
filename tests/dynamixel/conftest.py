import shutil
import tempfile
import time

import numpy as np
import pytest

from vsd.interfaces import RobotCommand
from vsd.registry import DriverContext
from vsd.sim_drivers.dynamixel_emulator.launcher import EmulatorProcess


@pytest.fixture
def link():
    d = tempfile.mkdtemp(prefix="vsd-dxl-")  # short path: AF_UNIX names are limited to 108 bytes
    try:
        yield f"{d}/ttyDXL"
    finally:
        shutil.rmtree(d, ignore_errors=True)


@pytest.fixture
def emulator(link, request):
    marker = request.node.get_closest_marker("emulator_args")
    # SCHED_FIFO like hardware (which a loaded PC cannot delay); falls back with a warning
    args = ["--rt-priority", "50", *(marker.args if marker else ())]
    emu = EmulatorProcess(link, (1, 2), args)
    try:
        yield emu
    finally:
        emu.stop()


def make_ptu(port, **options):
    from vsd.drivers.dynamixel_ptu import DynamixelPTU

    # 5 ms latency allowance (reply timeout ~12 ms): the emulator is a user process on a shared
    # 2-core machine; a real FTDI adapter with latency_timer 1 uses the 1 ms default.  For the
    # same reason lost replies are bridged for the longest silent_after_ms (80 ms; default 50)
    options = {"port": port, "latency_timer_ms": 5.0, "silent_after_ms": 80.0, **options}
    return DynamixelPTU.from_config(options, DriverContext("robot.options", time.monotonic_ns))


def pytest_configure(config):
    config.addinivalue_line("markers", "emulator_args(*args): extra command-line arguments of the emulator")


def jv(pan, tilt):
    """A joint-velocity command (rad/s) for the pan and tilt servos."""
    return RobotCommand("joint_velocity", np.array([pan, tilt], float))


def drive(ptu, v, seconds, period_s=0.01):
    """Command ``v`` (or nothing, with None) at 1/period_s for ``seconds``, like the daemon's
    read-then-write cycle; returns the last state."""
    end = time.monotonic() + seconds
    state = ptu.read_state(0.05)
    while time.monotonic() < end:
        state = ptu.read_state(0.05)
        if v is not None:
            ptu.write_command(jv(*v))
        time.sleep(period_s)
    return state
