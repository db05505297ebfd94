"""Fixtures of the UR tests: an emulator process per module on its own 127.0.0.N address (the
ports are fixed; a free one in 127.0.0.100-163 is picked, so concurrent sessions do not collide),
killed by PID; a URArm opened against it once per module (a ur-rtde connect/disconnect pair costs
about 1.5 s), and handed to each test in fresh state: the emulator reset (no fault, no program,
the arm at rest at its start pose), the arm re-enabled, and both checked (``fresh_state``), so a
test that ends in a fault (a watchdog trip on a loaded machine, a dropped link) cannot fail the
ones after it."""

from __future__ import annotations

import os
import threading
import time

import pytest

from vsd.config import load_config
from vsd.registry import DriverContext, robot_driver_class
from vsd.sim_drivers.ur_emulator.fault_port import FaultClient
from vsd.sim_drivers.ur_emulator.process import EmulatorProcess, free_loopback_address


def on_control_thread(fn, *args, priority: int = 80):
    """``fn(*args)`` on a new thread at SCHED_FIFO ``priority`` (if allowed), as the daemon's
    control thread runs (runtime.fifo_priority): a test's command loop on a SCHED_OTHER thread
    of a loaded machine pauses for 80-120 ms (measured), which the controller's 10 Hz watchdog
    rightly takes for a hung daemon.  Returns fn's result or raises its exception."""
    box: dict = {}

    def body():
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except (OSError, AttributeError):
            pass
        try:
            box["value"] = fn(*args)
        except BaseException as exc:  # handed to the caller
            box["error"] = exc

    t = threading.Thread(target=body, name="test-control")
    t.start()
    t.join()
    if "error" in box:
        raise box["error"]
    return box["value"]


def make_arm(address: str, series: str = "e-series", **options):
    cfg = load_config(None, {"robot": {"rate_hz": 500.0 if series == "e-series" else 125.0}})
    # ur-rtde's receive threads at SCHED_FIFO (79, below the test's control thread): on this
    # shared machine at SCHED_OTHER they starve for 100+ ms (benchmarks/ur_load.py); not the
    # daemon's default (see drivers/ur_arm/options.py)
    opts = {"host": address, "series": series, "speedl_acceleration": 2.0, "watchdog_hz": 10.0,
            "reconnect_backoff_s": [0.1, 0.5], "reenable_timeout_s": 8.0, "rtde_thread_priority": -1,
            **options}
    ctx = DriverContext(section="robot.options", clock_ns=time.monotonic_ns, config=cfg)
    return robot_driver_class("ur").from_config(opts, ctx)


class EmulatedUR:
    def __init__(self, address: str | None, args: list[str]):
        address = address or free_loopback_address(100, 64)
        self.address = address
        self.proc = EmulatorProcess(address, args)
        try:
            self.faults = FaultClient(address)
            self.q0 = self.status()["q"]  # the start pose (rad), for fresh_state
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
    # SCHED_FIFO 70 as in configs/ur-emulated.toml: a real controller's cycle is hard realtime
    # (at SCHED_OTHER on a loaded machine its cycle ran 16-32 ms late)
    emu = EmulatedUR(address, ["--unlock-delay", "0.4", "--rt-priority", "70", *args])
    try:
        yield emu
    finally:
        emu.close()


def fresh_state(arm, emu: EmulatedUR, timeout_s: float = 10.0) -> None:
    """Reset the emulator and re-enable ``arm``; AssertionError unless both are then as after a
    fresh start: controller PLAYING / NORMAL / RUNNING, no motion, no injected fault, the arm at
    its start pose, no watchdog trip; the driver "running" with no fault and no pending event."""
    emu.faults.call("reset")
    deadline = time.monotonic() + timeout_s
    while arm.read_state(0.1).mode == "disconnected":  # a dropped link: the supervisor is reconnecting
        assert time.monotonic() < deadline, "the driver did not reconnect after the reset"
        time.sleep(0.02)
    arm.halt()
    arm.reenable(max(1.0, deadline - time.monotonic()))
    arm.halt()  # a new script may pick up the last command left in the registers
    st = emu.status()
    assert (st["robot_mode"], st["safety_mode"], st["runtime_state"]) == ("RUNNING", "NORMAL", "PLAYING"), st
    assert st["motion"] is None and max(abs(x) for x in st["tcp_speed"]) == 0.0, st
    assert st["stats"]["watchdog_trips"] == 0 and not st["faults"]["stalled"], st
    assert st["faults"]["latency_s"] == st["faults"]["drop_rate"] == st["faults"]["input_latency_s"] == 0.0
    assert max(abs(a - b) for a, b in zip(st["q"], emu.q0)) < 1e-9, "the arm is not at its start pose"
    s = arm.read_state(0.1)
    assert s.mode == "running" and s.faults == (), (s.mode, s.faults)
    arm.pop_events()


@pytest.fixture(scope="module")
def module_arm(emulator):
    a = make_arm(emulator.address)
    a.open()
    try:
        yield a
    finally:
        a.close()


@pytest.fixture
def arm(module_arm, emulator):
    """The module's URArm, in fresh state for this test (see ``fresh_state``)."""
    fresh_state(module_arm, emulator)
    return module_arm
