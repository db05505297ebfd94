"""Bringing servos to rest, the Bus Watchdog, hardware errors and reboots (functions on a
:class:`~.protocol.Bus`).

The Bus Watchdog (98) facts that shape this (notes 1.5): with torque on and N > 0, a servo that
gets no instruction packet for N x 20 ms stops and sets 98 to -1; its goals are then read-only
(writes get a Data Range Error) until 98 is written 0 -- and clearing it makes the servo resume
its old Goal Velocity.  So a tripped servo is brought to rest with torque off first, and an armed
one with Goal Velocity 0 before its watchdog is cleared.
"""

from __future__ import annotations

import time

from vsd.drivers import dynamixel_control_table as ct
from vsd.drivers.dynamixel_ptu.link import BusLost
from vsd.drivers.dynamixel_ptu.protocol import Bus
from vsd.errors import HardwareError, Timeout

REBOOT_TIMEOUT_S = 2.0


def rest(bus: Bus, dxl_id: int, keep_torque: bool) -> None:
    """Leave the servo at rest whatever its state: Goal Velocity 0 and Bus Watchdog off, torque
    on (holding, e.g. a tilt axis carrying a camera) if ``keep_torque`` and it had torque, else
    off.  Raises HardwareError when the servo cannot be reached or refuses."""
    wd = bus.read(dxl_id, ct.ADDR_BUS_WATCHDOG, 1, "Bus Watchdog", signed=True, note_alert=False)
    if wd != -1:
        try:
            bus.write(dxl_id, ct.ADDR_GOAL_VELOCITY, 4, 0, "Goal Velocity")
        except BusLost:
            raise
        except HardwareError:
            # refused: the watchdog tripped since the read (goals are read-only then)
            wd = bus.read(dxl_id, ct.ADDR_BUS_WATCHDOG, 1, "Bus Watchdog", signed=True, note_alert=False)
            if wd != -1:
                raise
    if wd == -1:
        bus.write(dxl_id, ct.ADDR_TORQUE_ENABLE, 1, 0, "Torque Enable")
        bus.write(dxl_id, ct.ADDR_BUS_WATCHDOG, 1, 0, "Bus Watchdog")
        bus.write(dxl_id, ct.ADDR_GOAL_VELOCITY, 4, 0, "Goal Velocity")
        if keep_torque:
            bus.write(dxl_id, ct.ADDR_TORQUE_ENABLE, 1, 1, "Torque Enable")
        return
    if wd != 0:
        bus.write(dxl_id, ct.ADDR_BUS_WATCHDOG, 1, 0, "Bus Watchdog")
    if not keep_torque:
        bus.write(dxl_id, ct.ADDR_TORQUE_ENABLE, 1, 0, "Torque Enable")


def arm_watchdog(bus: Bus, dxl_id: int, watchdog_ms: int) -> None:
    bus.write(dxl_id, ct.ADDR_BUS_WATCHDOG, 1, watchdog_ms // 20, "Bus Watchdog")


def hardware_error(bus: Bus, dxl_id: int) -> list[str]:
    """The servo's Hardware Error Status (70), decoded ([] when none)."""
    bits = bus.read(dxl_id, ct.ADDR_HARDWARE_ERROR, 1, "Hardware Error Status", note_alert=False)
    return ct.decode_hardware_error(bits) if bits else []


def reboot(bus: Bus, dxl_id: int) -> None:
    """Reboot and wait until the servo answers a ping again (raises Timeout after 2 s)."""
    bus.reboot(dxl_id)
    deadline = time.monotonic() + REBOOT_TIMEOUT_S
    time.sleep(0.05)
    while time.monotonic() < deadline:
        if bus.ping(dxl_id) is not None:
            return
    raise Timeout(f"dynamixel: {bus.joint(dxl_id)} (ID {dxl_id}) silent after reboot")
