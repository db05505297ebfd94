"""The Dynamixel X-series control table (Protocol 2.0) as data, with unit conversions.

Sources: ROBOTIS e-manual (XM430-W350, XL430-W250 pages) and the ``*.model`` files shipped
in dynamixel-sdk 4.1.0 (see shared/reference/dynamixel-zenoh-systemd-notes.md, section 1.5).
Used by the PTU driver (addresses, units, decoding) and by the emulator (layout, access
rights, ranges and factory defaults), so both sides agree on one table.

An :class:`Item` range bound is an int, or the name of another item ("Velocity Limit"), or
that name prefixed with "-" (the negated value of that item): Goal Velocity must lie in
[-Velocity Limit, +Velocity Limit].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

EEPROM_END = 64  # addresses below are EEPROM: writable only with torque off


@dataclass(frozen=True)
class Item:
    name: str
    address: int
    size: int  # bytes
    access: str  # "R" or "RW"
    default: int = 0
    lo: int | str | None = None
    hi: int | str | None = None
    signed: bool = False
    #: allowed discrete values (e.g. Operating Mode); None: any value in [lo, hi]
    choices: tuple[int, ...] | None = None

    @property
    def eeprom(self) -> bool:
        return self.address < EEPROM_END


# Hardware Error Status (70) bits, XM430/XL430 (bits 1, 6, 7 unused).
HW_ERROR_BITS = {
    0: "input voltage error",
    2: "overheating error",
    3: "motor encoder error",
    4: "electrical shock error",
    5: "overload error",
}

BAUD_CODES = {0: 9600, 1: 57600, 2: 115200, 3: 1_000_000, 4: 2_000_000, 5: 3_000_000,
              6: 4_000_000, 7: 4_500_000}

OPERATING_MODES = {"current": 0, "velocity": 1, "position": 3, "extended_position": 4,
                   "current_based_position": 5, "pwm": 16}

VELOCITY_UNIT_RAD_S = 0.229 * 2.0 * math.pi / 60.0  # 0.0239691 rad/s per unit
POSITION_UNIT_RAD = 2.0 * math.pi / 4096.0  # 0.00153398 rad per unit (0.088 deg)
POSITION_CENTER = 2048  # unit value of 0 rad
ACCELERATION_UNIT_RAD_S2 = 214.577 * 2.0 * math.pi / 3600.0  # rev/min^2 -> rad/s^2 (0.3745)
WATCHDOG_UNIT_S = 0.020
RETURN_DELAY_UNIT_S = 2e-6


def _common_items(velocity_limit: int, temperature_limit: int, max_voltage: int, min_voltage: int,
                  pwm_limit: int, current_limit: int | None) -> list[Item]:
    items = [
        Item("Model Number", 0, 2, "R"),
        Item("Model Information", 2, 4, "R"),
        Item("Firmware Version", 6, 1, "R", 45),
        Item("ID", 7, 1, "RW", 1, 0, 252),
        Item("Baud Rate", 8, 1, "RW", 1, 0, 7),
        Item("Return Delay Time", 9, 1, "RW", 250, 0, 254),
        Item("Drive Mode", 10, 1, "RW", 0, 0, 13),
        Item("Operating Mode", 11, 1, "RW", 3, choices=(1, 3, 4, 16) if current_limit is None
             else (0, 1, 3, 4, 5, 16)),
        Item("Secondary ID", 12, 1, "RW", 255, 0, 255),
        Item("Protocol Type", 13, 1, "RW", 2, choices=(1, 2)),
        Item("Homing Offset", 20, 4, "RW", 0, -1044479, 1044479, signed=True),
        Item("Moving Threshold", 24, 4, "RW", 10, 0, 1023),
        Item("Temperature Limit", 31, 1, "RW", temperature_limit, 0, 100),
        Item("Max Voltage Limit", 32, 2, "RW", max_voltage, 60, 160),
        Item("Min Voltage Limit", 34, 2, "RW", min_voltage, 60, 160),
        Item("PWM Limit", 36, 2, "RW", pwm_limit, 0, pwm_limit),
    ]
    if current_limit is not None:
        items.append(Item("Current Limit", 38, 2, "RW", current_limit, 0, current_limit))
    items += [
        Item("Velocity Limit", 44, 4, "RW", velocity_limit, 0, 1023),
        Item("Max Position Limit", 48, 4, "RW", 4095, 0, 4095),
        Item("Min Position Limit", 52, 4, "RW", 0, 0, 4095),
        Item("Startup Configuration", 60, 1, "RW", 0, 0, 3),
        Item("Shutdown", 63, 1, "RW", 52, 0, 255),
        # ---- RAM ----
        Item("Torque Enable", 64, 1, "RW", 0, 0, 1),
        Item("LED", 65, 1, "RW", 0, 0, 1),
        Item("Status Return Level", 68, 1, "RW", 2, 0, 2),
        Item("Registered Instruction", 69, 1, "R"),
        Item("Hardware Error Status", 70, 1, "R"),
        Item("Velocity I Gain", 76, 2, "RW", 1920, 0, 16383),
        Item("Velocity P Gain", 78, 2, "RW", 100, 0, 16383),
        Item("Position D Gain", 80, 2, "RW", 0, 0, 16383),
        Item("Position I Gain", 82, 2, "RW", 0, 0, 16383),
        Item("Position P Gain", 84, 2, "RW", 800, 0, 16383),
        Item("Feedforward 2nd Gain", 88, 2, "RW", 0, 0, 16383),
        Item("Feedforward 1st Gain", 90, 2, "RW", 0, 0, 16383),
        Item("Bus Watchdog", 98, 1, "RW", 0, -1, 127, signed=True),
        Item("Goal PWM", 100, 2, "RW", 0, "-PWM Limit", "PWM Limit", signed=True),
    ]
    if current_limit is not None:
        items.append(Item("Goal Current", 102, 2, "RW", 0, "-Current Limit", "Current Limit", signed=True))
    items += [
        Item("Goal Velocity", 104, 4, "RW", 0, "-Velocity Limit", "Velocity Limit", signed=True),
        Item("Profile Acceleration", 108, 4, "RW", 0, 0, 32767),
        Item("Profile Velocity", 112, 4, "RW", 0, 0, 32767),
        Item("Goal Position", 116, 4, "RW", 0, "Min Position Limit", "Max Position Limit", signed=True),
        Item("Realtime Tick", 120, 2, "R"),
        Item("Moving", 122, 1, "R"),
        Item("Moving Status", 123, 1, "R"),
        Item("Present PWM", 124, 2, "R", signed=True),
        Item("Present Current" if current_limit is not None else "Present Load", 126, 2, "R", signed=True),
        Item("Present Velocity", 128, 4, "R", signed=True),
        Item("Present Position", 132, 4, "R", signed=True),
        Item("Velocity Trajectory", 136, 4, "R", signed=True),
        Item("Position Trajectory", 140, 4, "R", signed=True),
        Item("Present Input Voltage", 144, 2, "R", 120),
        Item("Present Temperature", 146, 1, "R", 35),
        Item("Backup Ready", 147, 1, "R"),
    ]
    for k in range(28):
        items.append(Item(f"Indirect Address {k + 1}", 168 + 2 * k, 2, "RW", 224 + k, 64, 661))
    for k in range(28):
        items.append(Item(f"Indirect Data {k + 1}", 224 + k, 1, "RW", 0, 0, 255))
    return items


@dataclass(frozen=True)
class Model:
    name: str
    number: int
    items: tuple[Item, ...]

    def item(self, name: str) -> Item:
        for it in self.items:
            if it.name == name:
                return it
        raise KeyError(f"{self.name} has no control-table item {name!r}")

    @property
    def by_address(self) -> dict[int, Item]:
        return {it.address: it for it in self.items}

    @property
    def end(self) -> int:
        """One past the last defined address."""
        return max(it.address + it.size for it in self.items)


MODELS: dict[str, Model] = {
    "XM430-W350": Model("XM430-W350", 1020, tuple(_common_items(
        velocity_limit=200, temperature_limit=80, max_voltage=160, min_voltage=95,
        pwm_limit=885, current_limit=1193))),
    "XM430-W210": Model("XM430-W210", 1030, tuple(_common_items(
        velocity_limit=230, temperature_limit=80, max_voltage=160, min_voltage=95,
        pwm_limit=885, current_limit=1193))),
    "XL430-W250": Model("XL430-W250", 1060, tuple(_common_items(
        velocity_limit=265, temperature_limit=72, max_voltage=140, min_voltage=60,
        pwm_limit=885, current_limit=None))),
}

MODELS_BY_NUMBER: dict[int, Model] = {m.number: m for m in MODELS.values()}

# Addresses the PTU driver uses (identical across the X-series models above).
ADDR_MODEL_NUMBER = 0
ADDR_FIRMWARE = 6
ADDR_BAUD_RATE = 8
ADDR_RETURN_DELAY = 9
ADDR_OPERATING_MODE = 11
ADDR_VELOCITY_LIMIT = 44
ADDR_MAX_POSITION_LIMIT = 48
ADDR_MIN_POSITION_LIMIT = 52
ADDR_SHUTDOWN = 63
ADDR_TORQUE_ENABLE = 64
ADDR_STATUS_RETURN_LEVEL = 68
ADDR_HARDWARE_ERROR = 70
ADDR_BUS_WATCHDOG = 98
ADDR_GOAL_VELOCITY = 104
ADDR_PROFILE_ACCELERATION = 108
ADDR_PROFILE_VELOCITY = 112
ADDR_PRESENT_VELOCITY = 128
ADDR_PRESENT_POSITION = 132
ADDR_PRESENT_INPUT_VOLTAGE = 144
ADDR_PRESENT_TEMPERATURE = 146


def decode_hardware_error(bits: int) -> list[str]:
    """Hardware Error Status (70) -> human-readable fault names, lowest bit first."""
    names = [name for bit, name in sorted(HW_ERROR_BITS.items()) if bits & (1 << bit)]
    unknown = bits & ~sum(1 << b for b in HW_ERROR_BITS)
    if unknown:
        names.append(f"unknown hardware error bits 0x{unknown:02x}")
    return names


def baud_code(bps: int) -> int:
    for code, rate in BAUD_CODES.items():
        if rate == bps:
            return code
    raise ValueError(f"{bps} bps is not a Dynamixel X-series baud rate "
                     f"({', '.join(str(r) for r in BAUD_CODES.values())})")


def position_units_to_rad(units: int) -> float:
    return (units - POSITION_CENTER) * POSITION_UNIT_RAD


def rad_to_position_units(rad: float) -> int:
    return int(round(rad / POSITION_UNIT_RAD)) + POSITION_CENTER
