"""The pan-tilt driver's options (``[robot.options]``), validated into :class:`PTUSettings`.

Every bad value is a ConfigError naming its key.  Units are in the names (``_ms``, ``_rad_s``);
arrays are per joint [pan, tilt].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vsd.config_reader import Section
from vsd.drivers import dynamixel_control_table as ct
from vsd.errors import ConfigError
from vsd.geometry import ptu as kin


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
    silent_after_ms: float  # no good cyclic reply for this long after the first miss: servo silent (fault)
    velocity_dither: bool  # error-feedback rounding of Goal Velocity to its 0.229 rpm unit
    torque_off_on_close: bool
    auto_reboot: bool
    max_reboots: int
    rate_hz: float
    reconnect: bool  # reopen a lost bus with backoff (False: a lost bus is a terminal fault)
    backoff_min_s: float
    backoff_max_s: float
    emulator: dict | None  # spawn `vsd emulate dynamixel` at `port` (development / CI)


def parse_settings(options: dict, section: str, rate_hz: float, limits=None) -> PTUSettings:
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
    backoff = s.vec("reconnect_backoff_s", 2, [0.2, 5.0], lo=0.01, hi=600.0)
    if backoff[0] > backoff[1]:
        raise ConfigError(s.key("reconnect_backoff_s"), "must be [min, max] with min <= max")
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
        # issue 10: every fault -> event and mode within 100 ms; the bridge of lost replies ends
        # here whatever missed_reads allows (the daemon's publishing takes the rest of 100 ms)
        silent_after_ms=s.float("silent_after_ms", 50.0, lo=5.0, hi=80.0),
        velocity_dither=s.bool("velocity_dither", True),
        torque_off_on_close=s.bool("torque_off_on_close", True),
        auto_reboot=s.bool("auto_reboot", False), max_reboots=s.int("max_reboots", 3, lo=0, hi=100),
        rate_hz=rate_hz, reconnect=s.bool("reconnect", True), backoff_min_s=float(backoff[0]),
        backoff_max_s=float(backoff[1]), emulator=emu)
    s.finish()
    return settings
