"""One emulated X-series servo: its control table (EEPROM/RAM, access rights, ranges), the
instruction semantics that touch it, the Bus Watchdog, hardware errors, and first-order motor
dynamics in velocity and position modes.

Time is explicit: every call that depends on time takes ``now_s`` (seconds on any monotonic
clock), so the model is deterministic and testable without sleeping.

Motion model (per step of dt):
  1. the *profile* velocity ``v_p`` moves toward the target velocity with the Profile
     Acceleration (108) limit (0 = infinite), the target being Goal Velocity clamped to
     ±Velocity Limit (velocity mode), or a proportional position controller clamped to Profile
     Velocity / Velocity Limit (position modes);
  2. the motor follows ``v_p`` as a first-order lag, ``dv/dt = (v_p - v) / tau``, integrated
     exactly over dt (``v += (v_p - v)(1 - exp(-dt/tau))``);
  3. position integrates velocity (semi-implicit Euler with the new velocity).
Torque off lets the shaft coast to rest with ``coast_tau_s``.
"""

from __future__ import annotations

import math

from vsd.drivers.dynamixel_control_table import (
    ACCELERATION_UNIT_RAD_S2, BAUD_CODES, EEPROM_END, Item, Model, VELOCITY_UNIT_RAD_S,
    POSITION_UNIT_RAD, WATCHDOG_UNIT_S,
)
from vsd.sim_drivers.dynamixel_emulator.protocol import (
    ALERT, ERR_ACCESS, ERR_DATA_LENGTH, ERR_DATA_RANGE, ERR_NONE, ERR_RESULT_FAIL, from_le, le_bytes,
)

# velocity units/s gained per Profile Acceleration unit (both in servo units)
_ACCEL_TO_VEL_UNITS = ACCELERATION_UNIT_RAD_S2 / VELOCITY_UNIT_RAD_S
# position units/s per velocity unit
_VEL_TO_POS_UNITS = VELOCITY_UNIT_RAD_S / POSITION_UNIT_RAD
_GOAL_REGION = range(100, 120)  # Goal PWM .. Goal Position: read-only while the watchdog is tripped
_INDIRECT_ADDR = 168
_INDIRECT_DATA = 224
_INDIRECT_COUNT = 28


class Servo:
    """State of one servo.  ``hw_error_sticky``: injected error bits a reboot does not clear."""

    def __init__(self, model: Model, dxl_id: int, now_s: float = 0.0, *, tau_s: float = 0.012,
                 coast_tau_s: float = 0.05, position_gain_per_s: float = 12.0,
                 boot_time_s: float = 0.05, initial_position: int = 2048):
        self.model = model
        self.tau_s = tau_s
        self.coast_tau_s = coast_tau_s
        self.position_gain_per_s = position_gain_per_s
        self.boot_time_s = boot_time_s
        self.items = {it.address: it for it in model.items}
        self._byte_owner: dict[int, Item] = {}
        for it in model.items:
            for a in range(it.address, it.address + it.size):
                self._byte_owner[a] = it
        self.mem = bytearray(model.end)
        self.registered: tuple[int, bytes] | None = None
        self.hw_error_sticky = 0
        self.hw_error_injected = 0
        self.temperature_c = 35.0
        self.input_voltage_v = 12.0
        self.pos = float(initial_position)  # position units (float, multi-turn)
        self.vel = 0.0  # velocity units (actual)
        self.v_profile = 0.0
        self.last_packet_s = now_s
        self.last_step_s = now_s
        self.booting_until_s = now_s
        self._factory_defaults(keep_id=False, keep_baud=False)
        self.set_value("ID", dxl_id)

    # ------------------------------------------------------------------ registers
    def value(self, name: str) -> int:
        it = self.model.item(name)
        return from_le(self.mem[it.address:it.address + it.size], it.signed)

    def set_value(self, name: str, v: int) -> None:
        it = self.model.item(name)
        self.mem[it.address:it.address + it.size] = le_bytes(v, it.size)

    def _get(self, addr: int) -> int:
        it = self.items[addr]
        return from_le(self.mem[addr:addr + it.size], it.signed)

    @property
    def dxl_id(self) -> int:
        return self.mem[7]

    @property
    def baud_bps(self) -> int:
        return BAUD_CODES.get(self.mem[8], 57600)

    @property
    def return_delay_s(self) -> float:
        return self.mem[9] * 2e-6

    @property
    def status_return_level(self) -> int:
        return self.mem[68]

    @property
    def torque(self) -> bool:
        return self.mem[64] == 1

    @property
    def hardware_error(self) -> int:
        return self.mem[70]

    @property
    def watchdog_tripped(self) -> bool:
        return self.mem[98] == 0xFF

    def error_byte(self, err: int) -> int:
        return err | (ALERT if self.mem[70] else 0)

    def _factory_defaults(self, keep_id: bool, keep_baud: bool) -> None:
        old_id, old_baud = self.mem[7], self.mem[8]
        self.mem[:] = bytes(len(self.mem))
        for it in self.model.items:
            self.mem[it.address:it.address + it.size] = le_bytes(it.default, it.size)
        self.set_value("Model Number", self.model.number)
        if keep_id:
            self.mem[7] = old_id
        if keep_baud:
            self.mem[8] = old_baud
        self._ram_defaults()

    def _ram_defaults(self) -> None:
        for it in self.model.items:
            if it.address >= EEPROM_END:
                self.mem[it.address:it.address + it.size] = le_bytes(it.default, it.size)
        self.registered = None
        self.v_profile = 0.0
        self.refresh_present(0.0)

    def _bound(self, b, mem: bytearray) -> int | None:
        if b is None or isinstance(b, int):
            return b
        neg = b.startswith("-")
        it = self.model.item(b.lstrip("-"))
        v = from_le(mem[it.address:it.address + it.size], it.signed)
        return -v if neg else v

    # ------------------------------------------------------------------ instructions
    def touch(self, now_s: float) -> None:
        """An instruction packet involving this servo arrived (feeds the Bus Watchdog)."""
        self.last_packet_s = now_s

    def read(self, addr: int, length: int) -> tuple[int, bytes]:
        """(error number, data).  Undefined gaps inside the table read as 0."""
        if length < 1 or addr < 0 or addr + length > len(self.mem):
            return ERR_ACCESS, b""
        out = bytearray(self.mem[addr:addr + length])
        # indirect data reads the byte its indirect address points at
        for i in range(length):
            a = addr + i
            if _INDIRECT_DATA <= a < _INDIRECT_DATA + _INDIRECT_COUNT:
                k = a - _INDIRECT_DATA
                target = self.mem[_INDIRECT_ADDR + 2 * k] | (self.mem[_INDIRECT_ADDR + 2 * k + 1] << 8)
                if target < len(self.mem) and not (_INDIRECT_DATA <= target < _INDIRECT_DATA + _INDIRECT_COUNT):
                    out[i] = self.mem[target]
        return ERR_NONE, bytes(out)

    def check_write(self, addr: int, data: bytes) -> int:
        """Error number a write of ``data`` at ``addr`` would get (ERR_NONE if allowed)."""
        return self._write(addr, data, commit=False)

    def write(self, addr: int, data: bytes) -> int:
        return self._write(addr, data, commit=True)

    def _indirect_target(self, addr: int, data: bytes) -> int | None:
        targets = []
        for i in range(len(data)):
            k = addr + i - _INDIRECT_DATA
            targets.append(self.mem[_INDIRECT_ADDR + 2 * k] | (self.mem[_INDIRECT_ADDR + 2 * k + 1] << 8))
        if targets != list(range(targets[0], targets[0] + len(targets))):
            return None
        return targets[0]

    def _write(self, addr: int, data: bytes, commit: bool) -> int:
        n = len(data)
        if n < 1 or addr < 0 or addr + n > len(self.mem):
            return ERR_ACCESS
        if _INDIRECT_DATA <= addr and addr + n <= _INDIRECT_DATA + _INDIRECT_COUNT:
            target = self._indirect_target(addr, data)
            if target is None or _INDIRECT_DATA <= target < _INDIRECT_DATA + _INDIRECT_COUNT:
                return ERR_ACCESS
            return self._write(target, data, commit)
        covered: list[Item] = []
        a = addr
        while a < addr + n:
            it = self._byte_owner.get(a)
            if it is None:
                return ERR_ACCESS
            if it.address < addr or it.address + it.size > addr + n:
                return ERR_DATA_LENGTH  # the write cuts an item
            covered.append(it)
            a = it.address + it.size
        new = bytearray(self.mem)
        new[addr:addr + n] = data
        torque_on = self.torque
        for it in covered:
            if it.access != "RW":
                return ERR_ACCESS
            if it.eeprom and torque_on:
                return ERR_ACCESS
            v = from_le(new[it.address:it.address + it.size], it.signed)
            if it.address in _GOAL_REGION and self.watchdog_tripped:
                return ERR_DATA_RANGE
            if it.name == "Bus Watchdog" and self.watchdog_tripped and v != 0:
                return ERR_DATA_RANGE
            if it.name == "Torque Enable" and v == 1 and (self.mem[70] & self.mem[63]):
                return ERR_RESULT_FAIL
            lo, hi = self._bound(it.lo, new), self._bound(it.hi, new)
            if it.name == "Goal Position" and self.mem[11] != 3:
                lo, hi = -1048575, 1048575  # multi-turn modes ignore the position limits
            if it.name == "Bus Watchdog":
                lo = 0 if not self.watchdog_tripped else lo
            if it.choices is not None and v not in it.choices:
                return ERR_DATA_RANGE
            if (lo is not None and v < lo) or (hi is not None and v > hi):
                return ERR_DATA_RANGE
        if not commit:
            return ERR_NONE
        old_mode, old_torque = self.mem[11], self.mem[64]
        self.mem[:] = new
        if self.mem[11] != old_mode:
            # the e-manual: changing Operating Mode resets the profile and the gains
            for name in ("Profile Acceleration", "Profile Velocity", "Velocity I Gain", "Velocity P Gain",
                         "Position D Gain", "Position I Gain", "Position P Gain"):
                self.set_value(name, self.model.item(name).default)
        if self.mem[64] == 1 and old_torque == 0:
            self.set_value("Goal Position", int(round(self.pos)))
            self.v_profile = self.vel
        return ERR_NONE

    def reg_write(self, addr: int, data: bytes) -> int:
        err = self.check_write(addr, data)
        if err == ERR_NONE:
            self.registered = (addr, bytes(data))
            self.mem[69] = 1
        return err

    def action(self) -> int:
        if self.registered is None:
            return ERR_NONE
        addr, data = self.registered
        self.registered = None
        self.mem[69] = 0
        return self.write(addr, data)

    def reboot(self, now_s: float) -> None:
        """Soft reboot: RAM to defaults, errors cleared unless their cause persists."""
        self.pos = float(int(round(self.pos)) % 4096)  # the absolute encoder re-initialises one turn
        self.vel = 0.0
        self._ram_defaults()
        self.mem[70] = self.hw_error_sticky
        self.hw_error_injected = self.hw_error_sticky
        self._check_conditions()
        self.booting_until_s = now_s + self.boot_time_s
        self.last_packet_s = now_s

    def check_factory_reset(self, option: int) -> int:
        if option not in (0x01, 0x02, 0xFF):
            return ERR_DATA_RANGE
        if self.torque:
            return ERR_ACCESS
        return ERR_NONE

    def factory_reset(self, option: int, now_s: float) -> int:
        err = self.check_factory_reset(option)
        if err:
            return err
        self._factory_defaults(keep_id=option in (0x01, 0x02), keep_baud=option == 0x02)
        self.reboot(now_s)
        return ERR_NONE

    def clear_multi_turn(self) -> int:
        if abs(self.vel) > 0.5:
            return ERR_RESULT_FAIL
        self.pos = float(int(round(self.pos)) % 4096)
        self.refresh_present(0.0)
        return ERR_NONE

    # ------------------------------------------------------------------ faults
    def inject_hardware_error(self, bits: int, sticky: bool = False) -> None:
        self.hw_error_injected |= bits
        if sticky:
            self.hw_error_sticky |= bits
        self._raise_hw(bits)

    def clear_sticky(self) -> None:
        self.hw_error_sticky = 0

    def _raise_hw(self, bits: int) -> None:
        if not bits:
            return
        self.mem[70] |= bits
        if self.mem[70] & self.mem[63]:
            self.mem[64] = 0  # shutdown: torque off until REBOOT
            self.v_profile = 0.0

    def _check_conditions(self) -> None:
        bits = 0
        if self.temperature_c > self.mem[31]:
            bits |= 1 << 2
        lo, hi = self.value("Min Voltage Limit") / 10.0, self.value("Max Voltage Limit") / 10.0
        if not lo <= self.input_voltage_v <= hi:
            bits |= 1 << 0
        self._raise_hw(bits)

    # ------------------------------------------------------------------ dynamics
    def step(self, now_s: float) -> None:
        dt = now_s - self.last_step_s
        if dt <= 0.0:
            return
        self.last_step_s = now_s
        self._check_conditions()
        wd = self.mem[98]
        if self.torque and 0 < wd <= 127 and now_s - self.last_packet_s > wd * WATCHDOG_UNIT_S:
            self.mem[98] = 0xFF  # tripped: stop, goals read-only until 98 is written 0
        if self.torque:
            target, accel = self._target_velocity()
            if self.watchdog_tripped:
                target, accel = 0.0, 0.0
            if accel <= 0.0:
                self.v_profile = target
            else:
                dv = accel * dt
                self.v_profile += max(-dv, min(dv, target - self.v_profile))
            self.vel += (self.v_profile - self.vel) * (1.0 - math.exp(-dt / self.tau_s))
        else:
            self.v_profile = 0.0
            self.vel *= math.exp(-dt / self.coast_tau_s)
            if abs(self.vel) < 1e-3:
                self.vel = 0.0
        self.pos += self.vel * _VEL_TO_POS_UNITS * dt
        if self.torque and self.mem[11] == 3:
            lo, hi = self.value("Min Position Limit"), self.value("Max Position Limit")
            if self.pos < lo or self.pos > hi:
                self.pos = min(max(self.pos, lo), hi)
                self.vel = 0.0
        self.refresh_present(now_s)

    def _target_velocity(self) -> tuple[float, float]:
        """(target velocity, acceleration limit), both in velocity units (per s)."""
        vlim = float(self.value("Velocity Limit"))
        accel = self.value("Profile Acceleration") * _ACCEL_TO_VEL_UNITS
        mode = self.mem[11]
        if mode == 1:
            return max(-vlim, min(vlim, float(self.value("Goal Velocity")))), accel
        if mode in (3, 4, 5):
            goal = float(self.value("Goal Position"))
            if mode == 3:
                goal = min(max(goal, self.value("Min Position Limit")), self.value("Max Position Limit"))
            vmax = float(self.value("Profile Velocity")) or vlim
            vmax = min(vmax, vlim) if vlim > 0 else vmax
            v = self.position_gain_per_s * (goal - self.pos) / _VEL_TO_POS_UNITS
            return max(-vmax, min(vmax, v)), accel
        return 0.0, 0.0  # current / PWM modes: not modelled, hold still

    def refresh_present(self, now_s: float) -> None:
        self.set_value("Present Velocity", int(round(self.vel)))
        self.set_value("Present Position", int(round(self.pos)))
        self.set_value("Velocity Trajectory", int(round(self.v_profile)))
        self.set_value("Position Trajectory", int(round(self.pos)))
        self.set_value("Present PWM", int(max(-885, min(885, self.vel * 3.0))))
        self.set_value("Moving", 1 if abs(self.vel) > self.value("Moving Threshold") else 0)
        self.set_value("Realtime Tick", int(now_s * 1000.0) % 32768)
        self.set_value("Present Input Voltage", int(round(self.input_voltage_v * 10)))
        self.set_value("Present Temperature", int(round(self.temperature_c)))
