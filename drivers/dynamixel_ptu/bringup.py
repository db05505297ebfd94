"""Finding the servos and configuring them (open, reenable, after a reconnect).

Find: ping both IDs at the configured baud rate, then at ``search_baudrates`` (factory 57 600
included), check the model number, move them to ``baudrate``.  Configure one servo: torque off,
Bus Watchdog cleared, a hardware error rebooted (at open), Return Delay Time, Velocity operating
mode (before the profile: changing it resets the profile), Profile Acceleration, the cyclic
block's Indirect Addresses, Goal Velocity 0, torque on.  The watchdog is armed by the first
motion command (see the driver).
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

from vsd.drivers import dynamixel_control_table as ct
from vsd.drivers.dynamixel_ptu import link, safety
from vsd.drivers.dynamixel_ptu.protocol import ADDR_INDIRECT_ADDRESS_1, Bus, cyclic_indirect_params
from vsd.drivers.dynamixel_ptu.settings import PTUSettings
from vsd.errors import HardwareError, Timeout

Event = Callable[..., None]  # event(kind, message, dxl_id=None)


def _ping_all(bus: Bus, ids) -> dict[int, int]:
    """{id: model number} of the servos that answer a ping (one retry each)."""
    models = {}
    for dxl_id in ids:
        model = bus.ping(dxl_id)
        if model is not None:
            models[dxl_id] = model
    return models


def find_servos(bus: Bus, st: PTUSettings, event: Event) -> None:
    """Both servos answering at ``st.baudrate`` with the configured model, or HardwareError."""
    found_at, models = None, {}
    bauds = tuple(dict.fromkeys((st.baudrate, *st.search_baudrates)))
    for baud in bauds:
        link.set_baud(bus.port, st.port, baud)
        models = _ping_all(bus, st.ids)
        if models:
            found_at = baud
            break
    for _ in range(3):  # one servo answered: the baud rate is right, a lost ping is not a missing servo
        if not models or len(models) == 2:
            break
        models.update((i, m) for i in st.ids if i not in models and (m := bus.ping(i)) is not None)
    if len(models) != 2:
        missing = [i for i in st.ids if i not in models]
        raise Timeout(f"dynamixel: no reply from servo ID {', '.join(map(str, missing))} on {st.port} "
                      f"(tried {', '.join(map(str, bauds))} bps)")
    for dxl_id in st.ids:
        # Status Return Level 2 (RAM): a servo left at 0 or 1 would not answer our writes
        bus.write1_no_reply(dxl_id, ct.ADDR_STATUS_RETURN_LEVEL, 2)
    time.sleep(0.002)
    want = ct.MODELS[st.model]
    for dxl_id, number in models.items():
        if number != want.number:
            got = ct.MODELS_BY_NUMBER.get(number)
            raise HardwareError(f"dynamixel: servo ID {dxl_id} is model {number}"
                                f"{f' ({got.name})' if got else ''}, expected {want.name} ({want.number})")
    if found_at != st.baudrate:
        if not st.set_baudrate:
            raise HardwareError(f"dynamixel: servos answer at {found_at} bps, not the configured "
                                f"{st.baudrate} (set_baudrate = false)")
        for dxl_id in st.ids:
            bus.write(dxl_id, ct.ADDR_TORQUE_ENABLE, 1, 0, "Torque Enable")
            bus.write(dxl_id, ct.ADDR_BAUD_RATE, 1, ct.baud_code(st.baudrate), "Baud Rate")
        event("config", f"servos moved from {found_at} to {st.baudrate} bps")
        link.set_baud(bus.port, st.port, st.baudrate)
        time.sleep(0.01)
        if len(_ping_all(bus, st.ids)) != 2:
            raise Timeout(f"dynamixel: servos silent after switching to {st.baudrate} bps")


def configure(bus: Bus, st: PTUSettings, dxl_id: int, event: Event, first: bool = False) -> None:
    """Velocity mode, our profile, the cyclic block, goal 0, torque on (watchdog disarmed).
    ``first``: a hardware error found here is rebooted (at open); otherwise it is an error."""
    name = f"{bus.joint(dxl_id)} (ID {dxl_id})"
    bus.write(dxl_id, ct.ADDR_TORQUE_ENABLE, 1, 0, "Torque Enable")
    if bus.read(dxl_id, ct.ADDR_BUS_WATCHDOG, 1, "Bus Watchdog", signed=True) != 0:
        bus.write(dxl_id, ct.ADDR_BUS_WATCHDOG, 1, 0, "Bus Watchdog")
    faults = safety.hardware_error(bus, dxl_id)
    if faults and first:
        event("hardware_error", f"{name}: {', '.join(faults)} at start-up; rebooting", dxl_id)
        bus.counters["reboots"] += 1
        safety.reboot(bus, dxl_id)
        faults = safety.hardware_error(bus, dxl_id)
    if faults:
        raise HardwareError(f"dynamixel: {name}: {', '.join(faults)} persists after reboot")
    rdt = st.return_delay_us // 2
    if bus.read(dxl_id, ct.ADDR_RETURN_DELAY, 1, "Return Delay Time") != rdt:
        bus.write(dxl_id, ct.ADDR_RETURN_DELAY, 1, rdt, "Return Delay Time")
    # the operating mode first: changing it resets the profile (e-manual)
    if bus.read(dxl_id, ct.ADDR_OPERATING_MODE, 1, "Operating Mode") != ct.OPERATING_MODES["velocity"]:
        bus.write(dxl_id, ct.ADDR_OPERATING_MODE, 1, ct.OPERATING_MODES["velocity"], "Operating Mode")
    j = st.ids.index(dxl_id)
    acc_units = max(1, int(round(st.profile_acceleration_rad_s2[j] / ct.ACCELERATION_UNIT_RAD_S2)))
    bus.write(dxl_id, ct.ADDR_PROFILE_ACCELERATION, 4, min(acc_units, 32767), "Profile Acceleration")
    ensure_cyclic_block(bus, dxl_id)
    bus.write(dxl_id, ct.ADDR_GOAL_VELOCITY, 4, 0, "Goal Velocity")
    bus.write(dxl_id, ct.ADDR_TORQUE_ENABLE, 1, 1, "Torque Enable")


def ensure_cyclic_block(bus: Bus, dxl_id: int) -> None:
    """Indirect Address 1..13 set up for the cyclic block (written only when they differ: a
    servo that kept its power after a lost bus still has them)."""
    want = cyclic_indirect_params()
    if list(bus.read_block(dxl_id, ADDR_INDIRECT_ADDRESS_1, len(want), "Indirect Address")) != want:
        bus.write_block(dxl_id, ADDR_INDIRECT_ADDRESS_1, want, "Indirect Address 1..13")


def units_to_q(st: PTUSettings, j: int, units: int) -> float:
    """Joint angle (rad) of servo position ``units`` for joint j."""
    return float(st.directions[j] * ct.position_units_to_rad(units) - st.zero_offsets_rad[j])


def read_limits(bus: Bus, st: PTUSettings, event: Event):
    """From the servos' own control table -> (Velocity Limit units [2], Temperature Limit C [2],
    max velocity rad/s (2,), joint position limits rad (2,2)), narrowed by the config."""
    vel_units, temp_c, vmax, plim = [], [], [], []
    for j, dxl_id in enumerate(st.ids):
        temp_c.append(bus.read(dxl_id, 31, 1, "Temperature Limit"))
        vl = bus.read(dxl_id, ct.ADDR_VELOCITY_LIMIT, 4, "Velocity Limit")
        vel_units.append(vl)
        vmax.append(min(float(st.max_velocity_rad_s[j]), vl * ct.VELOCITY_UNIT_RAD_S))
        lo_u = bus.read(dxl_id, ct.ADDR_MIN_POSITION_LIMIT, 4, "Min Position Limit")
        hi_u = bus.read(dxl_id, ct.ADDR_MAX_POSITION_LIMIT, 4, "Max Position Limit")
        ends = sorted(units_to_q(st, j, u) for u in (lo_u, hi_u))
        if st.position_limits_rad is not None:
            ends = [max(ends[0], st.position_limits_rad[j, 0]), min(ends[1], st.position_limits_rad[j, 1])]
        plim.append(ends)
        if vl == 0:
            event("config", f"{bus.joint(dxl_id)} (ID {dxl_id}): Velocity Limit is 0, the joint cannot move", dxl_id)
    return vel_units, temp_c, np.maximum(np.array(vmax), 1e-9), np.array(plim)

