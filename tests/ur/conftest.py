"""Fixtures of the UR tests: an emulator process per module on its own 127.0.0.N address (the
ports are fixed; a free one in 127.0.0.100-163 is picked, so concurrent sessions do not collide),
killed by PID; a URArm opened against it."""

from __future__ import annotations

import time

import pytest

from vsd.config import load_config
from vsd.registry import DriverContext, robot_driver_class
from vsd.sim_drivers.ur_emulator.fault_port import FaultClient
from vsd.sim_drivers.ur_emulator.process import EmulatorProcess, free_loopback_address


def make_arm(address: str, series: str = "e-series", **options):
    cfg = load_config(None, {"robot": {"rate_hz": 500.0 if series == "e-series" else 125.0}})
    opts = {"host": address, "series": series, "speedl_acceleration": 2.0, "watchdog_hz": 10.0,
            "reconnect_backoff_s": [0.1, 0.5], "reenable_timeout_s": 8.0, **options}
    ctx = DriverContext(section="robot.options", clock_ns=time.monotonic_ns, config=cfg)
    return robot_driver_class("ur").from_config(opts, ctx)


class EmulatedUR:
    def __init__(self, address: str | None, args: list[str]):
        address = address or free_loopback_address(100, 64)
        self.address = address
        self.proc = EmulatorProcess(address, args)
        try:
            self.faults = FaultClient(address)
        except BaseException:
            self.proc.kill()
            raise

    def status(self) -> dict:
        return self.faults.call("status")

    def close(self) -> None:
        self.faults.close()
        self.proc.kill()


@pytest.fixture(scope="module")
def emulator(request):
    address, args = getattr(request.module, "EMULATOR", (None, []))
    emu = EmulatedUR(address, ["--unlock-delay", "0.4", *args])
    try:
        yield emu
    finally:
        emu.close()


@pytest.fixture(scope="module")
def arm(emulator):
    a = make_arm(emulator.address)
    a.open()
    try:
        yield a
    finally:
        a.close()
