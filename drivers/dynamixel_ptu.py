"""A pan-tilt unit of two Dynamixel X-series servos (Protocol 2.0) through dynamixel-sdk.

What it does on ``open()`` (shared/reference/dynamixel-zenoh-systemd-notes.md, section 1):
  * opens the adapter with the SDK's ``PortHandler`` (a subclass that waits on the monotonic
    clock and blocks in ``select`` instead of busy-polling, and whose reply timeout uses the
    configured ``latency_timer_ms`` instead of the SDK's fixed 16 ms), takes an advisory lock
    so that a second process cannot share the bus;
  * finds the servos (ping, trying the configured baud rate first, then ``search_baudrates``,
    factory 57 600 included), checks the model number, and moves them to ``baudrate``;
  * torque off, clears a tripped Bus Watchdog, reboots a servo that reports a hardware error,
    sets Return Delay Time, Velocity operating mode, Profile Acceleration, Goal Velocity 0,
    reads Velocity Limit and Min/Max Position Limit from the servos' own control table,
    torque on.  The first motion command arms the Bus Watchdog (the hardware dead-man).
Every cycle: ``read_state`` is one sync read of Present Velocity + Present Position (128..135)
of both servos (the status error bytes are checked for the hardware Alert), ``write_command``
one sync write of Goal Velocity (104).  Hardware errors become faults and events, recovered by
``reenable()`` (reboot, reconfigure); a tripped Bus Watchdog is re-armed safely (torque off,
watchdog 0, goal 0, torque on, watchdog N).

SDK flaws handled here: outgoing packets are never byte-stuffed (every outgoing body is checked
for FF FF FD and such packets are stuffed and sent by this driver); timeouts on the wall clock
and a 36 ms busy-wait per missing reply (replaced, see ``_PortHandler``).

Joint conventions: q = direction * (present_position - 2048) * 2 pi / 4096 - zero_offset (rad),
per joint [pan, tilt]; kinematics in :mod:`vsd.geometry.ptu`.
"""

from __future__ import annotations

import fcntl
import math
import os
import select
import threading
import time
from dataclasses import dataclass, replace

import numpy as np

from vsd.config_reader import Section
from vsd.drivers import dynamixel_control_table as ct
from vsd.errors import ConfigError, HardwareError, SafetyStop, Timeout
from vsd.geometry import ptu as kin
from vsd.interfaces import RobotCommand, RobotInfo, RobotState

try:
    import dynamixel_sdk as sdk
except ImportError as exc:  # the registry turns this into DriverNotFound for this driver only
    raise ImportError(f"dynamixel-sdk is not installed ({exc}); pip install dynamixel-sdk") from exc

JOINTS = ("pan", "tilt")
HEALTH_PERIOD_NS = 1_000_000_000  # voltage and temperature, read once a second
TEMPERATURE_WARNING_C = 5
_ALERT = 0x80
_EVENT_LIMIT = 256


def dither(x: float, residual: float) -> tuple[int, float]:
    """Error-feedback rounding of ``x`` (servo units) -> (integer units, new residual).

    The Goal Velocity unit is 0.229 rpm (0.024 rad/s): plain rounding makes a dead band of half a
    unit and a steady error of up to that.  Carrying the rounding error to the next cycle makes
    the commands average to ``x`` over a few cycles (the servo's velocity loop low-passes the
    steps).  Exactly 0 stays 0 (halt is exact) and resets the residual.
    """
    if x == 0.0:
        return 0, 0.0
    x += residual
    u = int(round(x))
    return u, max(-0.5, min(0.5, x - u))


class _PortHandler(sdk.PortHandler):
    """The SDK's PortHandler with a monotonic clock, a configurable latency allowance and a
    blocking wait for reply bytes (no busy-polling of the ``timeout=0`` port)."""

    def __init__(self, port_name: str, latency_ms: float):
        super().__init__(port_name)
        self.latency_ms = latency_ms

    def getCurrentTime(self):  # noqa: N802 (SDK naming)
        return time.monotonic_ns() / 1e6

    def setPacketTimeout(self, packet_length):  # noqa: N802
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = self.tx_time_per_byte * packet_length + 2.0 * self.latency_ms + 2.0

    def readPort(self, length):  # noqa: N802
        ser = self.ser
        if ser.in_waiting == 0:
            remaining_ms = self.packet_timeout - (self.getCurrentTime() - self.packet_start_time)
            if remaining_ms > 0:
                select.select([ser.fileno()], [], [], min(remaining_ms, 50.0) / 1000.0)
        return ser.read(length)


@dataclass(frozen=True)
class PTUSettings:
    port: str
    ids: tuple[int, int]
    model: str
    baudrate: int
    search_baudrates: tuple[int, ...]
    set_baudrate: bool
    return_delay_us: int
    latency_timer_ms: float
    bus_watchdog_ms: int
    profile_acceleration_rad_s2: np.ndarray  # (2,)
    max_velocity_rad_s: np.ndarray  # (2,) conservative default, valid before open
    max_jerk_rad_s3: np.ndarray
    position_limits_rad: np.ndarray | None  # (2,2) narrows the servos' own limits
    limit_margin_rad: float
    directions: np.ndarray  # (2,) +1/-1
    zero_offsets_rad: np.ndarray  # (2,)
    geometry: kin.PanTiltGeometry
    retries: int
    missed_reads: int  # consecutive failed cyclic reads answered with the last state
    velocity_dither: bool  # error-feedback rounding of Goal Velocity to its 0.229 rpm unit
    torque_off_on_close: bool
    auto_reboot: bool
    max_reboots: int
    rate_hz: float
    emulator: dict | None  # spawn `vsd emulate dynamixel` at `port` (development / CI)


def _settings(options: dict, section: str, rate_hz: float, limits=None) -> PTUSettings:
    s = Section(options, section)
    port = s.str("port")
    if not port:
        raise ConfigError(s.key("port"), "must name the serial adapter (e.g. /dev/ttyUSB0)")
    ids_raw = s.raw("ids", [1, 2])
    if (not isinstance(ids_raw, list) or len(ids_raw) != 2
            or not all(isinstance(i, int) and not isinstance(i, bool) and 0 <= i <= 252 for i in ids_raw)
            or ids_raw[0] == ids_raw[1]):
        raise ConfigError(s.key("ids"), f"must be two distinct servo IDs [pan, tilt] in 0..252, got {ids_raw!r}")
    model = s.str("model", "XM430-W350", choices=list(ct.MODELS))
    bauds = sorted(ct.BAUD_CODES.values())
    baudrate = s.int("baudrate", 1_000_000)
    if baudrate not in bauds or baudrate == 4_500_000:
        raise ConfigError(s.key("baudrate"), f"must be one of {', '.join(map(str, bauds[:-1]))}, got {baudrate}")
    search = s.raw("search_baudrates", [57600, 1_000_000, 115200, 2_000_000, 3_000_000, 4_000_000, 9600])
    if not isinstance(search, list) or not all(b in bauds for b in search):
        raise ConfigError(s.key("search_baudrates"), f"must be a list of baud rates from {bauds}")
    wd = s.int("bus_watchdog_ms", 100, lo=0, hi=2540)
    if wd % 20:
        raise ConfigError(s.key("bus_watchdog_ms"), f"must be a multiple of 20 ms (0 disables), got {wd}")
    default_v = limits.velocity if limits is not None and len(limits.velocity) == 2 else [1.0, 1.0]
    default_a = limits.acceleration if limits is not None and len(limits.acceleration) == 2 else [8.0, 8.0]
    default_j = limits.jerk if limits is not None and len(limits.jerk) == 2 else [200.0, 200.0]
    max_v = s.vec("max_velocity_rad_s", 2, list(default_v), lo=0.0, lo_open=True, hi=30.0)
    acc = s.vec("profile_acceleration_rad_s2", 2, list(default_a), lo=0.0, lo_open=True, hi=1000.0)
    jerk = s.vec("max_jerk_rad_s3", 2, list(default_j), lo=0.0, lo_open=True, hi=1e5)
    lim = None
    if s.has("position_limits_deg"):
        lim = np.radians(s.array("position_limits_deg", (2, 2), lo=-180.0, hi=180.0))
        if np.any(lim[:, 0] >= lim[:, 1]):
            raise ConfigError(s.key("position_limits_deg"), "each row must be [min, max] with min < max")
    dirs = s.vec("directions", 2, [1.0, 1.0])
    if not np.all(np.isin(dirs, (-1.0, 1.0))):
        raise ConfigError(s.key("directions"), f"must be +1 or -1 per joint, got {dirs.tolist()}")
    geom = kin.PanTiltGeometry(tilt_offset_m=s.vec("tilt_offset_m", 3, [0.0, 0.0, 0.0], lo=-1.0, hi=1.0),
                               e_offset_m=s.vec("e_offset_m", 3, [0.0, 0.0, 0.0], lo=-1.0, hi=1.0))
    emu = s.raw("emulator", None)
    if emu is not None and not isinstance(emu, dict):
        raise ConfigError(s.key("emulator"), "must be a table (e.g. { ids = [1, 2] }) or absent")
    settings = PTUSettings(
        port=port, ids=(ids_raw[0], ids_raw[1]), model=model, baudrate=baudrate,
        search_baudrates=tuple(search), set_baudrate=s.bool("set_baudrate", True),
        return_delay_us=s.int("return_delay_us", 0, lo=0, hi=508),
        latency_timer_ms=s.float("latency_timer_ms", 1.0, lo=0.0, hi=100.0),
        bus_watchdog_ms=wd, profile_acceleration_rad_s2=acc, max_velocity_rad_s=max_v,
        max_jerk_rad_s3=jerk, position_limits_rad=lim,
        limit_margin_rad=math.radians(s.float("limit_margin_deg", 2.0, lo=0.0, hi=45.0)),
        directions=dirs, zero_offsets_rad=np.radians(s.vec("zero_offsets_deg", 2, [0.0, 0.0], lo=-180, hi=180)),
        geometry=geom, retries=s.int("retries", 2, lo=0, hi=10),
        missed_reads=s.int("missed_reads", 4, lo=0, hi=50),
        velocity_dither=s.bool("velocity_dither", True),
        torque_off_on_close=s.bool("torque_off_on_close", True),
        auto_reboot=s.bool("auto_reboot", False), max_reboots=s.int("max_reboots", 3, lo=0, hi=100),
        rate_hz=rate_hz, emulator=emu)
    s.finish()
    return settings


class DynamixelPTU:
    """The pan-tilt driver (RobotDriver, command space "joint_velocity", 2 joints)."""

    def __init__(self, settings: PTUSettings, clock_ns=time.monotonic_ns):
        self.settings = settings
        self._clock_ns = clock_ns
        st = settings
        lim = st.position_limits_rad if st.position_limits_rad is not None else np.array([[-math.pi, math.pi]] * 2)
        self.info = RobotInfo(
            name="dynamixel-ptu", kind="ptu", command_space="joint_velocity", joint_names=JOINTS,
            control_rate_hz=st.rate_hz, max_velocity=st.max_velocity_rad_s.copy(),
            max_acceleration=st.profile_acceleration_rad_s2.copy(), max_jerk=st.max_jerk_rad_s3.copy(),
            joint_position_limits_rad=lim.copy())
        self._lock = threading.RLock()
        self._port: _PortHandler | None = None
        self._ph = sdk.PacketHandler(2.0)
        self._emulator = None
        self._events: list[dict] = []
        self._events_lock = threading.Lock()
        self._faults: dict[int, list[str]] = {}
        self._last_tx_ns = 0
        self._last_state: RobotState | None = None
        self._vel_limit_units = [1023, 1023]
        self._reboots = 0
        self._armed: set[int] = set()
        self._recovering = False
        self._stale_handed_out = False
        self._state_gen = 0
        self._missed = 0
        self._residual = [0.0, 0.0]
        self._health_ns = 0
        self._temperature_limit_c = [80, 80]
        self._hot = set()
        #: latest [pan, tilt] supply voltage (V) and temperature (deg C), read about once a second
        self.health = {"input_voltage_v": [float("nan")] * 2, "temperature_c": [float("nan")] * 2}
        self.counters = {"cycles": 0, "rx_timeouts": 0, "rx_corrupt": 0, "retries": 0, "stuffed_tx": 0,
                         "hardware_errors": 0, "watchdog_trips": 0, "reboots": 0, "limit_clamps": 0,
                         "missed_reads": 0}

    @classmethod
    def from_config(cls, options: dict, context) -> "DynamixelPTU":
        cfg = getattr(context, "config", None)
        rate = cfg.robot.rate_hz if cfg is not None else 200.0
        limits = cfg.robot.limits if cfg is not None else None
        return cls(_settings(options, context.section, rate, limits), context.clock_ns)

    # ------------------------------------------------------------------ bus primitives
    def _fail(self, what: str, result: int, error: int = 0) -> HardwareError:
        if result == sdk.COMM_RX_TIMEOUT:
            self.counters["rx_timeouts"] += 1
            return Timeout(f"dynamixel: {what}: no reply ({self._ph.getTxRxResult(result)})")
        if result == sdk.COMM_RX_CORRUPT:
            self.counters["rx_corrupt"] += 1
        if result != sdk.COMM_SUCCESS:
            return HardwareError(f"dynamixel: {what}: {self._ph.getTxRxResult(result)}")
        return HardwareError(f"dynamixel: {what}: {self._ph.getRxPacketError(error)}")

    def _after_failure(self) -> None:
        # a late reply must not be taken for the answer to the next request
        time.sleep(0.001 + self.settings.latency_timer_ms / 1000.0)
        self._port.clearPort()

    def _tx_stuffed(self, dxl_id: int, instruction: int, params: list[int]) -> int:
        """Send a packet with correct byte stuffing (the SDK's txPacket drops it); returns a
        COMM_* result.  Uses the SDK's own addStuffing (whose return value is right) and CRC."""
        ph, port = self._ph, self._port
        n = len(params) + 3
        pkt = [0xFF, 0xFF, 0xFD, 0x00, dxl_id, n & 0xFF, n >> 8, instruction, *params, 0, 0]
        pkt = ph.addStuffing(pkt)
        total = len(pkt)
        crc = ph.updateCRC(0, pkt, total - 2)
        pkt[-2], pkt[-1] = crc & 0xFF, crc >> 8
        port.clearPort()
        self.counters["stuffed_tx"] += 1
        self._last_tx_ns = time.monotonic_ns()
        return sdk.COMM_SUCCESS if port.writePort(pkt) == total else sdk.COMM_TX_FAIL

    @staticmethod
    def _needs_stuffing(instruction: int, params: list[int]) -> bool:
        body = bytes([instruction, *params])
        return b"\xff\xff\xfd" in body

    def _write(self, dxl_id: int, addr: int, size: int, value: int, what: str) -> None:
        data = list(int(value & ((1 << (8 * size)) - 1)).to_bytes(size, "little"))
        params = [addr & 0xFF, addr >> 8, *data]
        last = None
        for attempt in range(self.settings.retries + 1):
            if attempt:
                self.counters["retries"] += 1
            if self._needs_stuffing(sdk.INST_WRITE, params):
                result = self._tx_stuffed(dxl_id, sdk.INST_WRITE, params)
                error = 0
                if result == sdk.COMM_SUCCESS:
                    self._port.setPacketTimeout(11)
                    while True:
                        rx, result = self._ph.rxPacket(self._port, False)
                        if result != sdk.COMM_SUCCESS or rx[sdk.PKT_ID] == dxl_id:
                            break
                    if result == sdk.COMM_SUCCESS:
                        error = rx[sdk.PKT_ERROR]
                self._port.is_using = False
            else:
                self._last_tx_ns = time.monotonic_ns()
                result, error = self._ph.writeTxRx(self._port, dxl_id, addr, size, data)
            if result == sdk.COMM_SUCCESS and not (error & 0x7F):
                self._note_alert(dxl_id, error)
                return
            last = self._fail(f"{self._joint(dxl_id)}: write {what} = {value}", result, error)
            if result == sdk.COMM_SUCCESS:
                break  # the servo answered and refused: retrying will not help
            self._after_failure()
        raise last

    def _read(self, dxl_id: int, addr: int, size: int, what: str, signed: bool = False,
              note_alert: bool = True) -> int:
        last = None
        for attempt in range(self.settings.retries + 1):
            if attempt:
                self.counters["retries"] += 1
            self._last_tx_ns = time.monotonic_ns()
            data, result, error = self._ph.readTxRx(self._port, dxl_id, addr, size)
            if result == sdk.COMM_SUCCESS and not (error & 0x7F) and len(data) == size:
                if note_alert:
                    self._note_alert(dxl_id, error)
                return int.from_bytes(bytes(data), "little", signed=signed)
            last = self._fail(f"{self._joint(dxl_id)}: read {what}", result, error)
            if result == sdk.COMM_SUCCESS:
                break
            self._after_failure()
        raise last

    def _sync_write_velocity(self, units: list[int]) -> None:
        params = []
        for dxl_id, u in zip(self.settings.ids, units):
            params += [dxl_id, *int(u & 0xFFFFFFFF).to_bytes(4, "little")]
        head = [ct.ADDR_GOAL_VELOCITY & 0xFF, ct.ADDR_GOAL_VELOCITY >> 8, 4, 0]
        if self._needs_stuffing(sdk.INST_SYNC_WRITE, head + params):
            result = self._tx_stuffed(sdk.BROADCAST_ID, sdk.INST_SYNC_WRITE, head + params)
        else:
            self._last_tx_ns = time.monotonic_ns()
            result = self._ph.syncWriteTxOnly(self._port, ct.ADDR_GOAL_VELOCITY, 4, params, len(params))
        self._port.is_using = False
        if result != sdk.COMM_SUCCESS:
            raise self._fail("sync write Goal Velocity", result)

    def _sync_read_motion(self) -> dict[int, tuple[int, int, int]]:
        """{id: (velocity units, position units, status error byte)} by one sync read of 128..135."""
        ids = self.settings.ids
        last = None
        # one retry at most inside a control cycle; missed_reads tolerates more across cycles
        for attempt in range(min(self.settings.retries, 1) + 1):
            if attempt:
                self.counters["retries"] += 1
            params = list(ids)
            self._last_tx_ns = time.monotonic_ns()
            result = self._ph.syncReadTx(self._port, ct.ADDR_PRESENT_VELOCITY, 8, params, len(params), False)
            out = {}
            if result == sdk.COMM_SUCCESS:
                for dxl_id in ids:
                    data, result, error = self._ph.readRx(self._port, dxl_id, 8)
                    if result != sdk.COMM_SUCCESS:
                        last = self._fail(f"{self._joint(dxl_id)} (ID {dxl_id}): sync read", result)
                        out = None
                        break
                    if error & 0x7F or len(data) != 8:
                        result = sdk.COMM_RX_CORRUPT if len(data) != 8 else sdk.COMM_SUCCESS
                        last = self._fail(f"{self._joint(dxl_id)}: sync read", result, error)
                        out = None
                        break
                    b = bytes(data)
                    out[dxl_id] = (int.from_bytes(b[:4], "little", signed=True),
                                   int.from_bytes(b[4:], "little", signed=True), error)
            self._port.is_using = False
            if out and len(out) == len(ids):
                return out
            if out is not None:
                last = self._fail("sync read Present Velocity/Position", result)
            self._after_failure()
        raise last

    # ------------------------------------------------------------------ events and faults
    def _event(self, kind: str, message: str, dxl_id: int | None = None) -> None:
        ev = {"event": kind, "reason": message, "stamp_ns": self._clock_ns(), "driver": "dynamixel-ptu"}
        if dxl_id is not None:
            ev["id"] = dxl_id
            ev["joint"] = self._joint(dxl_id)
        with self._events_lock:
            self._events.append(ev)
            del self._events[:-_EVENT_LIMIT]

    def pop_events(self) -> list[dict]:
        """Events since the last call (hardware errors, watchdog trips, recoveries), oldest first."""
        with self._events_lock:  # not the bus lock: the caller (telemetry) must never wait for the bus
            ev, self._events = self._events, []
        return ev

    def _note_alert(self, dxl_id: int, error: int) -> None:
        if error & _ALERT and dxl_id not in self._faults:
            self._check_hardware_error(dxl_id)

    def _check_hardware_error(self, dxl_id: int) -> None:
        bits = self._read(dxl_id, ct.ADDR_HARDWARE_ERROR, 1, "Hardware Error Status", note_alert=False)
        if not bits:
            return
        names = ct.decode_hardware_error(bits)
        self._faults[dxl_id] = names
        self.counters["hardware_errors"] += 1
        for name in names:
            self._event("hardware_error", f"{self._joint(dxl_id)} (ID {dxl_id}): {name}", dxl_id)

    @property
    def faults(self) -> tuple[str, ...]:
        return tuple(f"{self._joint(i)} (ID {i}): {n}" for i, names in sorted(self._faults.items()) for n in names)

    def _mode(self) -> str:
        if self._port is None:
            return "disconnected"
        # a tripped Bus Watchdog is re-armed on the spot (_check_watchdog_gap): no mode of its own
        return "fault" if self._faults else "running"

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        with self._lock:
            if self._port is not None:
                return
            st = self.settings
            if st.emulator is not None and not os.path.exists(st.port):
                self._start_emulator()
            if not os.path.exists(st.port):
                raise HardwareError(f"dynamixel: cannot open {st.port}: no such device")
            port = _PortHandler(st.port, st.latency_timer_ms)
            try:
                ok = port.openPort()
            except Exception as exc:  # pyserial raises SerialException / OSError
                self._stop_emulator()
                reason = getattr(exc, "strerror", None) or str(getattr(exc, "args", [exc])[-1])
                raise HardwareError(f"dynamixel: cannot open {st.port}: {reason}") from None
            if not ok:
                self._stop_emulator()
                raise HardwareError(f"dynamixel: cannot open {st.port}")
            self._port = port
            try:
                self._lock_port()
                self._find_servos()
                for dxl_id in st.ids:
                    self._configure(dxl_id, first=True)
                self._update_limits()
                self._last_state = None
                for attempt in range(self.settings.retries + 1):
                    try:
                        self._last_state = self._read_state_locked()
                        break
                    except HardwareError:
                        if attempt == self.settings.retries:
                            raise
            except BaseException:
                self._close_port()
                raise

    def _start_emulator(self) -> None:
        from vsd.sim_drivers.dynamixel_emulator.launcher import EmulatorProcess

        emu = dict(self.settings.emulator)
        ids = emu.pop("ids", list(self.settings.ids))
        if not isinstance(ids, list) or not all(isinstance(i, int) for i in ids):
            raise ConfigError("robot.options.emulator.ids", f"must be a list of servo IDs, got {ids!r}")
        args = []
        for k, v in emu.items():  # { initial_deg = ["1:6"], tau_ms = 12 } -> --initial-deg 1:6 --tau-ms 12
            for item in (v if isinstance(v, list) else [v]):
                args += [f"--{k.replace('_', '-')}", str(item)]
        try:
            self._emulator = EmulatorProcess(self.settings.port, ids, args)
        except (RuntimeError, OSError) as exc:
            raise HardwareError(f"dynamixel: robot.options.emulator: {exc}") from None

    def _stop_emulator(self) -> None:
        if self._emulator is not None:
            self._emulator.stop()
            self._emulator = None

    def _lock_port(self) -> None:
        try:
            fcntl.flock(self._port.ser.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise HardwareError(f"dynamixel: {self.settings.port} is in use by another process") from None

    def _set_host_baud(self, baud: int) -> None:
        if not self._port.setBaudRate(baud):
            raise HardwareError(f"dynamixel: the adapter refuses {baud} bps")
        self._lock_port()

    def _ping_all(self) -> dict[int, int] | None:
        models = {}
        for dxl_id in self.settings.ids:
            self._last_tx_ns = time.monotonic_ns()
            model, result, _ = self._ph.ping(self._port, dxl_id)
            if result != sdk.COMM_SUCCESS:
                # one retry: a single lost reply must not send us hunting at other baud rates
                self._after_failure()
                model, result, _ = self._ph.ping(self._port, dxl_id)
            if result != sdk.COMM_SUCCESS:
                return None if not models else models
            models[dxl_id] = model
        return models

    def _find_servos(self) -> None:
        st = self.settings
        found_at, models = None, None
        for baud in dict.fromkeys((st.baudrate, *st.search_baudrates)):
            self._set_host_baud(baud)
            models = self._ping_all()
            if models:
                found_at = baud
                break
        if not models or len(models) != 2:
            missing = [i for i in st.ids if not models or i not in models]
            tried = ", ".join(str(b) for b in dict.fromkeys((st.baudrate, *st.search_baudrates)))
            raise Timeout(f"dynamixel: no reply from servo ID {', '.join(map(str, missing))} on {st.port} "
                          f"(tried {tried} bps)")
        for dxl_id in st.ids:
            # Status Return Level 2 (RAM): a servo left at 0 or 1 would not answer our writes
            self._last_tx_ns = time.monotonic_ns()
            self._ph.write1ByteTxOnly(self._port, dxl_id, ct.ADDR_STATUS_RETURN_LEVEL, 2)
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
                self._write(dxl_id, ct.ADDR_TORQUE_ENABLE, 1, 0, "Torque Enable")
                self._write(dxl_id, ct.ADDR_BAUD_RATE, 1, ct.baud_code(st.baudrate), "Baud Rate")
            self._event("config", f"servos moved from {found_at} to {st.baudrate} bps")
            self._set_host_baud(st.baudrate)
            time.sleep(0.01)
            if len(self._ping_all() or {}) != 2:
                raise Timeout(f"dynamixel: servos silent after switching to {st.baudrate} bps")

    def _configure(self, dxl_id: int, first: bool = False) -> None:
        """Bring one servo to: velocity mode, our profile, goal 0, torque on (watchdog disarmed)."""
        st = self.settings
        self._write(dxl_id, ct.ADDR_TORQUE_ENABLE, 1, 0, "Torque Enable")
        if self._read(dxl_id, ct.ADDR_BUS_WATCHDOG, 1, "Bus Watchdog", signed=True) != 0:
            self._write(dxl_id, ct.ADDR_BUS_WATCHDOG, 1, 0, "Bus Watchdog")
        bits = self._read(dxl_id, ct.ADDR_HARDWARE_ERROR, 1, "Hardware Error Status", note_alert=False)
        if bits and first:
            names = ", ".join(ct.decode_hardware_error(bits))
            self._event("hardware_error", f"{self._joint(dxl_id)} (ID {dxl_id}): {names} at start-up; rebooting",
                        dxl_id)
            self._reboot(dxl_id)
            bits = self._read(dxl_id, ct.ADDR_HARDWARE_ERROR, 1, "Hardware Error Status", note_alert=False)
        if bits:
            raise HardwareError(f"dynamixel: {self._joint(dxl_id)} (ID {dxl_id}): "
                                f"{', '.join(ct.decode_hardware_error(bits))} persists after reboot")
        rdt = st.return_delay_us // 2
        if self._read(dxl_id, ct.ADDR_RETURN_DELAY, 1, "Return Delay Time") != rdt:
            self._write(dxl_id, ct.ADDR_RETURN_DELAY, 1, rdt, "Return Delay Time")
        # the operating mode first: changing it resets the profile (e-manual)
        if self._read(dxl_id, ct.ADDR_OPERATING_MODE, 1, "Operating Mode") != ct.OPERATING_MODES["velocity"]:
            self._write(dxl_id, ct.ADDR_OPERATING_MODE, 1, ct.OPERATING_MODES["velocity"], "Operating Mode")
        j = st.ids.index(dxl_id)
        acc_units = max(1, int(round(st.profile_acceleration_rad_s2[j] / ct.ACCELERATION_UNIT_RAD_S2)))
        self._write(dxl_id, ct.ADDR_PROFILE_ACCELERATION, 4, min(acc_units, 32767), "Profile Acceleration")
        self._write(dxl_id, ct.ADDR_GOAL_VELOCITY, 4, 0, "Goal Velocity")
        self._write(dxl_id, ct.ADDR_TORQUE_ENABLE, 1, 1, "Torque Enable")
        self._armed.discard(dxl_id)  # armed by the first command (see _arm_watchdog)
        self._faults.pop(dxl_id, None)

    def _arm_watchdog(self) -> None:
        """Arm the Bus Watchdog on the first motion command, not at open: between open and the
        first command the goal is 0 (nothing to guard), and a daemon's start-up (spawning its
        vision process takes seconds) would otherwise trip it before the loop runs."""
        st = self.settings
        for dxl_id in st.ids:
            if st.bus_watchdog_ms and dxl_id not in self._armed:
                self._write(dxl_id, ct.ADDR_BUS_WATCHDOG, 1, st.bus_watchdog_ms // 20, "Bus Watchdog")
            self._armed.add(dxl_id)

    def _disarm(self, dxl_id: int) -> None:
        """Bus Watchdog off and goal 0, keeping torque; a tripped watchdog is cleared with torque
        off first, or clearing it would resume the old Goal Velocity."""
        wd = self._read(dxl_id, ct.ADDR_BUS_WATCHDOG, 1, "Bus Watchdog", signed=True)
        if wd == -1:
            self._write(dxl_id, ct.ADDR_TORQUE_ENABLE, 1, 0, "Torque Enable")
        if wd != 0:
            self._write(dxl_id, ct.ADDR_BUS_WATCHDOG, 1, 0, "Bus Watchdog")
        self._write(dxl_id, ct.ADDR_GOAL_VELOCITY, 4, 0, "Goal Velocity")
        self._armed.discard(dxl_id)

    def _resume(self, dxl_id: int) -> None:
        """A healthy servo after a stop: watchdog disarmed, goal 0, torque on, keeping torque if
        it has it (a tilt axis must not drop the camera)."""
        self._disarm(dxl_id)
        if self._read(dxl_id, ct.ADDR_TORQUE_ENABLE, 1, "Torque Enable") != 1:
            self._write(dxl_id, ct.ADDR_TORQUE_ENABLE, 1, 1, "Torque Enable")
        self._armed.discard(dxl_id)
        self._faults.pop(dxl_id, None)

    def _check_health(self) -> None:
        """Supply voltage and temperature (sync read of 144..146); a warning event when a servo
        gets within TEMPERATURE_WARNING_C of its Temperature Limit (it shuts down there)."""
        ids = self.settings.ids
        try:
            self._last_tx_ns = time.monotonic_ns()
            if self._ph.syncReadTx(self._port, ct.ADDR_PRESENT_INPUT_VOLTAGE, 3, list(ids), 2, False) != sdk.COMM_SUCCESS:
                return
            for j, dxl_id in enumerate(ids):
                data, result, _ = self._ph.readRx(self._port, dxl_id, 3)
                if result != sdk.COMM_SUCCESS or len(data) != 3:
                    self._after_failure()
                    return
                volts, temp = (data[0] | data[1] << 8) / 10.0, data[2]
                self.health["input_voltage_v"][j] = volts
                self.health["temperature_c"][j] = float(temp)
                hot = temp >= self._temperature_limit_c[j] - TEMPERATURE_WARNING_C
                if hot and dxl_id not in self._hot:
                    self._event("warning", f"{self._joint(dxl_id)} (ID {dxl_id}) at {temp} C, limit "
                                           f"{self._temperature_limit_c[j]} C: it will shut down there", dxl_id)
                    self._hot.add(dxl_id)
                elif not hot:
                    self._hot.discard(dxl_id)
        finally:
            self._port.is_using = False

    def _update_limits(self) -> None:
        st = self.settings
        vmax, plim = [], []
        for j, dxl_id in enumerate(st.ids):
            self._temperature_limit_c[j] = self._read(dxl_id, 31, 1, "Temperature Limit")
            vl = self._read(dxl_id, ct.ADDR_VELOCITY_LIMIT, 4, "Velocity Limit")
            self._vel_limit_units[j] = vl
            vmax.append(min(float(st.max_velocity_rad_s[j]), vl * ct.VELOCITY_UNIT_RAD_S))
            lo_u = self._read(dxl_id, ct.ADDR_MIN_POSITION_LIMIT, 4, "Min Position Limit")
            hi_u = self._read(dxl_id, ct.ADDR_MAX_POSITION_LIMIT, 4, "Max Position Limit")
            ends = sorted(self._units_to_q(j, u) for u in (lo_u, hi_u))
            if st.position_limits_rad is not None:
                ends = [max(ends[0], st.position_limits_rad[j, 0]), min(ends[1], st.position_limits_rad[j, 1])]
            plim.append(ends)
            if vl == 0:
                self._event("config", f"{JOINTS[j]} (ID {dxl_id}): Velocity Limit is 0, the joint cannot move",
                            dxl_id)
        self.info = replace(self.info, max_velocity=np.maximum(np.array(vmax), 1e-9),
                            joint_position_limits_rad=np.array(plim))

    def _reboot(self, dxl_id: int) -> None:
        self.counters["reboots"] += 1
        self._last_tx_ns = time.monotonic_ns()
        result, error = self._ph.reboot(self._port, dxl_id)
        if result != sdk.COMM_SUCCESS:
            self._after_failure()
        deadline = time.monotonic() + 2.0
        time.sleep(0.05)
        while time.monotonic() < deadline:
            _, result, _ = self._ph.ping(self._port, dxl_id)
            if result == sdk.COMM_SUCCESS:
                return
            self._after_failure()
        raise Timeout(f"dynamixel: {self._joint(dxl_id)} (ID {dxl_id}) silent after reboot")

    def reenable(self) -> None:
        """Recover: reboot every servo with a hardware error, re-arm a tripped Bus Watchdog,
        reconfigure, torque on.  Raises HardwareError if an error persists after the reboot."""
        with self._lock:
            if self._port is None:
                raise HardwareError("dynamixel: reenable() before open()")
            self._recovering = True
            try:
                ids = self.settings.ids
                faulted = [i for i in ids
                           if self._read(i, ct.ADDR_HARDWARE_ERROR, 1, "Hardware Error Status", note_alert=False)]
                # disarm the healthy servos' Bus Watchdog first: the reboots below keep the bus
                # busy for longer than its period (the next command re-arms it)
                for dxl_id in ids:
                    if dxl_id not in faulted:
                        self._disarm(dxl_id)
                for dxl_id in faulted:
                    self._reboot(dxl_id)
                    self._configure(dxl_id)
                for dxl_id in ids:
                    if dxl_id not in faulted:
                        self._resume(dxl_id)
                self._faults.clear()
                self._residual = [0.0, 0.0]
                names = ", ".join(f"{self._joint(i)} (ID {i})" for i in faulted)
                self._event("recovered", f"rebooted {names} and reconfigured" if faulted else "reconfigured")
            finally:
                self._recovering = False
        if self._stale_handed_out:
            # another thread (the control loop) got "recovering" states meanwhile: return once it
            # has read a fresh state, so that no stale fault state can reach it after we return
            gen, deadline = self._state_gen, time.monotonic() + 0.2
            while self._state_gen == gen and time.monotonic() < deadline:
                time.sleep(0.001)
            self._stale_handed_out = False

    def close(self) -> None:
        with self._lock:
            if self._port is None:
                self._stop_emulator()
                return
            self.halt()
            for dxl_id in self.settings.ids:
                try:
                    self._write(dxl_id, ct.ADDR_BUS_WATCHDOG, 1, 0, "Bus Watchdog")
                    if self.settings.torque_off_on_close:
                        self._write(dxl_id, ct.ADDR_TORQUE_ENABLE, 1, 0, "Torque Enable")
                except HardwareError:
                    pass  # closing: a silent servo must not keep the port open
            self._close_port()

    def _close_port(self) -> None:
        try:
            if self._port is not None:
                self._port.closePort()
        except Exception:
            pass
        self._port = None
        self._stop_emulator()

    # ------------------------------------------------------------------ cycle
    def _units_to_q(self, j: int, units: int) -> float:
        st = self.settings
        return float(st.directions[j] * ct.position_units_to_rad(units) - st.zero_offsets_rad[j])

    def read_state(self, timeout_s: float = 0.05) -> RobotState:
        if not self._lock.acquire(timeout=max(timeout_s, 0.001)):
            # reenable() owns the bus (rebooting, reconfiguring): report the unit as faulted and
            # still, without waiting for it (the control loop keeps its period)
            s = self._last_state
            if self._recovering and s is not None:
                self._stale_handed_out = True
                return replace(s, stamp_ns=self._clock_ns(), dq=np.zeros(2), v_b=np.zeros(6), mode="fault",
                               faults=self.faults + ("recovering (servo reboot in progress)",))
            raise Timeout(f"dynamixel: bus busy for more than {timeout_s:g} s")
        try:
            if self._port is None:
                raise HardwareError("dynamixel: read_state before open()")
            return self._read_state_locked()
        finally:
            self._lock.release()

    def _read_state_locked(self) -> RobotState:
        st = self.settings
        self._check_watchdog_gap()
        t0 = self._clock_ns()
        try:
            data = self._sync_read_motion()
        except HardwareError:
            # a lost or damaged reply: the last state (with its own, older stamp) for up to
            # missed_reads cycles in a row, then the error; the commands keep flowing meanwhile
            # and the Bus Watchdog stays the dead-man
            self._missed += 1
            self.counters["missed_reads"] += 1
            if self._missed <= st.missed_reads and self._last_state is not None:
                return self._last_state
            raise
        self._missed = 0
        t1 = self._clock_ns()
        if t1 - self._health_ns >= HEALTH_PERIOD_NS:
            self._health_ns = t1
            self._check_health()
        for dxl_id, (_, _, err) in data.items():
            if err & _ALERT and dxl_id not in self._faults:
                self._check_hardware_error(dxl_id)
        if self._faults and st.auto_reboot and self._reboots < st.max_reboots:
            self._reboots += 1
            self._event("recovering", f"auto reboot {self._reboots}/{st.max_reboots}")
            self.reenable()
        q = np.array([self._units_to_q(j, data[i][1]) for j, i in enumerate(st.ids)])
        dq = np.array([st.directions[j] * data[i][0] * ct.VELOCITY_UNIT_RAD_S for j, i in enumerate(st.ids)])
        self.counters["cycles"] += 1
        self._state_gen += 1
        state = RobotState(stamp_ns=(t0 + t1) // 2, q=q, dq=dq, b_T_e=kin.forward(q, st.geometry),
                           v_b=kin.base_twist(q, dq, st.geometry), mode=self._mode(), faults=self.faults)
        self._last_state = state
        return state

    def _check_watchdog_gap(self) -> None:
        """If the bus was silent longer than the Bus Watchdog period, the servos have stopped:
        read 98 and, when tripped, re-arm it safely (goal 0 first) and report it."""
        st = self.settings
        if not st.bus_watchdog_ms or self._last_tx_ns == 0 or not self._armed:
            return
        gap_ms = (time.monotonic_ns() - self._last_tx_ns) / 1e6
        if gap_ms < 0.8 * st.bus_watchdog_ms:
            return
        tripped = [i for i in st.ids if i in self._armed
                   and self._read(i, ct.ADDR_BUS_WATCHDOG, 1, "Bus Watchdog", signed=True) == -1]
        if not tripped:
            return
        self.counters["watchdog_trips"] += 1
        self._event("watchdog", f"bus watchdog tripped after {gap_ms:.0f} ms without packets "
                                f"(limit {st.bus_watchdog_ms} ms): servos stopped; re-arming")
        for dxl_id in tripped:
            if dxl_id in self._faults:
                continue
            # torque off first: clearing 98 would otherwise resume the old Goal Velocity
            self._write(dxl_id, ct.ADDR_TORQUE_ENABLE, 1, 0, "Torque Enable")
            self._write(dxl_id, ct.ADDR_BUS_WATCHDOG, 1, 0, "Bus Watchdog")
            self._write(dxl_id, ct.ADDR_GOAL_VELOCITY, 4, 0, "Goal Velocity")
            self._write(dxl_id, ct.ADDR_TORQUE_ENABLE, 1, 1, "Torque Enable")
            self._write(dxl_id, ct.ADDR_BUS_WATCHDOG, 1, st.bus_watchdog_ms // 20, "Bus Watchdog")

    def write_command(self, cmd: RobotCommand) -> None:
        if cmd.kind != "joint_velocity":
            raise ValueError(f"dynamixel-ptu takes joint velocities, got a {cmd.kind!r} command")
        v = np.asarray(cmd.values, dtype=float)
        if v.shape != (2,) or not np.all(np.isfinite(v)):
            raise ValueError(f"dynamixel-ptu: joint velocity must be 2 finite values [pan, tilt] (rad/s), got {cmd.values!r}")
        if not self._lock.acquire(timeout=0.05):
            raise HardwareError("dynamixel: recovering (reenable in progress)" if self._recovering
                                else "dynamixel: bus busy")
        try:
            if self._port is None:
                raise HardwareError("dynamixel: write_command before open()")
            mode = self._mode()
            if mode == "fault":
                raise HardwareError(f"dynamixel: {'; '.join(self.faults)}; call reenable()")
            if mode != "running":
                raise SafetyStop(f"dynamixel: {mode}")
            if len(self._armed) != 2:
                self._arm_watchdog()
            v = self._limit(v)
            st = self.settings
            units = []
            for j in range(2):
                x = st.directions[j] * v[j] / ct.VELOCITY_UNIT_RAD_S
                if st.velocity_dither:
                    u, self._residual[j] = dither(x, self._residual[j])
                else:
                    u = int(round(x))
                lim = self._vel_limit_units[j]
                units.append(max(-lim, min(lim, u)))
            self._sync_write_velocity(units)
        finally:
            self._lock.release()

    def _limit(self, v: np.ndarray) -> np.ndarray:
        """Clamp to the velocity limits, and near a position limit allow only what can still
        stop before it (v <= sqrt(2 a d)); moving away from a bound is always allowed."""
        v = np.clip(v, -self.info.max_velocity, self.info.max_velocity)
        s = self._last_state
        if s is None:
            return v
        lim = self.info.joint_position_limits_rad
        a = 0.8 * self.info.max_acceleration  # brake below the servo's own profile acceleration
        lead_s = 2.0 / self.settings.rate_hz  # the state is up to a cycle old, the next one a cycle away
        out = v.copy()
        for j in range(2):
            lo, hi = lim[j, 0] + self.settings.limit_margin_rad, lim[j, 1] - self.settings.limit_margin_rad
            q = s.q[j] + s.dq[j] * lead_s
            if out[j] > 0:
                out[j] = min(out[j], math.sqrt(2.0 * a[j] * max(0.0, hi - q)))
            elif out[j] < 0:
                out[j] = max(out[j], -math.sqrt(2.0 * a[j] * max(0.0, q - lo)))
        if np.any(out != v):
            self.counters["limit_clamps"] += 1
        return out

    def halt(self) -> None:
        try:
            if not self._lock.acquire(timeout=0.05):
                return  # reenable() owns the bus: torque is off there, nothing moves
            try:
                if self._port is not None:
                    self._sync_write_velocity([0, 0])
            finally:
                self._lock.release()
        except Exception:  # halt never raises; the Bus Watchdog is the backstop
            pass

    def _joint(self, dxl_id: int) -> str:
        """The joint name of a servo ID, for messages ("pan", "tilt")."""
        try:
            return JOINTS[self.settings.ids.index(dxl_id)]
        except ValueError:
            return f"ID {dxl_id}"

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """(6,2) e_J_q of the tilt link in its own frame (see vsd.geometry.ptu)."""
        return kin.jacobian(np.asarray(q, float), self.settings.geometry)

    def forward(self, q: np.ndarray) -> np.ndarray:
        return kin.forward(np.asarray(q, float), self.settings.geometry)

