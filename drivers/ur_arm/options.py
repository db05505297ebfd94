"""``[robot.options]`` of the UR driver: parsed and checked before any connection opens.

Units: m/s, m/s^2 and rad/s^2 (speedL's accelerations), s, Hz.  See configs/ur-eseries.toml.
"""

from __future__ import annotations

import ipaddress
import math
from dataclasses import dataclass

import numpy as np

from vsd.config_reader import Section
from vsd.errors import ConfigError

JOINT_NAMES = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
CONTROL_RATE_HZ = {"e-series": 500.0, "cb3": 125.0}
# UR's own caps (safety-system defaults): a config must not ask for more than the arm can do.
TCP_SPEED_CAP = np.array([1.0, 1.0, 1.0, math.pi, math.pi, math.pi])
DEFAULT_LIMITS = (np.array([0.25] * 3 + [1.0] * 3), np.array([1.0] * 3 + [3.0] * 3),
                   np.array([20.0] * 3 + [60.0] * 3))


@dataclass(frozen=True)
class URSettings:
    host: str
    series: str
    command: str
    speedl_acceleration: float
    speedl_time: float
    stop_acceleration: float
    servo_lookahead_s: float
    servo_gain: float
    watchdog_hz: float
    connect_timeout_s: float
    reconnect: bool
    backoff_min_s: float
    backoff_max_s: float
    remote_control_check: bool
    upper_range_registers: bool
    reenable_timeout_s: float
    start_emulator: bool
    emulator_args: tuple[str, ...]
    rtde_thread_priority: int
    supervisor_priority: int
    max_state_age_s: float
    tcp_nodelay: bool
    rtde_process: bool
    rtde_thread_nice: int


def parse_settings(options: dict, section: str, max_acceleration: np.ndarray) -> URSettings:
    s = Section(options, section)
    host = s.str("host")
    if not host:
        raise ConfigError(s.key("host"), "must name the robot (IP address or host name)")
    backoff = s.vec("reconnect_backoff_s", 2, [0.2, 5.0], lo=0.01, hi=600.0)
    if backoff[0] > backoff[1]:
        raise ConfigError(s.key("reconnect_backoff_s"), "must be [min, max] with min <= max")
    settings = URSettings(
        host=host,
        series=s.str("series", "e-series", choices=("e-series", "cb3")),
        command=s.str("command", "speedl", choices=("speedl", "servol")),
        speedl_acceleration=s.float("speedl_acceleration", float(np.max(max_acceleration)),
                                    lo=0.0, lo_open=True, hi=40.0),
        speedl_time=s.float("speedl_time", 0.0, lo=0.0, hi=1.0),
        stop_acceleration=s.float("stop_acceleration", 4.0, lo=0.1, hi=40.0),
        servo_lookahead_s=s.float("servo_lookahead_s", 0.1, lo=0.03, hi=0.2),
        servo_gain=s.float("servo_gain", 300.0, lo=100.0, hi=2000.0),
        watchdog_hz=s.float("watchdog_hz", 10.0, lo=1.0, hi=500.0),
        connect_timeout_s=s.float("connect_timeout_s", 5.0, lo=0.1, hi=120.0),
        reconnect=s.bool("reconnect", True),
        backoff_min_s=float(backoff[0]),
        backoff_max_s=float(backoff[1]),
        remote_control_check=s.bool("remote_control_check", True),
        upper_range_registers=s.bool("upper_range_registers", False),
        reenable_timeout_s=s.float("reenable_timeout_s", 10.0, lo=0.1, hi=120.0),
        start_emulator=s.bool("start_emulator", False),
        emulator_args=tuple(s.str_list("emulator_args", [])),
        # ur-rtde's receive threads: 0 (SCHED_OTHER) unless set.  FIFO there removed every
        # watchdog trip of benchmarks/ur_load.py under load, but in the whole daemon on the
        # loaded 2-core machine the polling RT threads starved its vision process (link.py,
        # raise_threads): not a default.  -1: one below runtime.fifo_priority.
        rtde_thread_priority=s.int("rtde_thread_priority", 0, lo=-1, hi=98),
        # the supervisor (watchdog kicks of a halted arm, arming, halts from the control thread):
        # -1 (auto) = two below runtime.fifo_priority, 0 = SCHED_OTHER.  Measured: at SCHED_OTHER
        # under load its kicks were up to 198 ms apart (the 10 Hz watchdog tripped), at FIFO 20 ms.
        supervisor_priority=s.int("supervisor_priority", -1, lo=-1, hi=98),
        max_state_age_s=s.float("max_state_age_s", 0.1, lo=0.001, hi=2.0),
        tcp_nodelay=s.bool("tcp_nodelay", True),
        # ur-rtde in a child process (rtde_process.py: its own reconnect crashes it, measured
        # 6 of 8 dropped connections that a controller accepted again at once); false: in the
        # daemon's process, as before
        rtde_process=s.bool("rtde_process", True),
        # the nice value of ur-rtde's SCHED_OTHER threads in that process (every speedL and
        # blocking command waits for the script status they deliver, so under load they must
        # get the CPU soon after waking, without the FIFO that starved vision); 0: unchanged
        rtde_thread_nice=s.int("rtde_thread_nice", -10, lo=-20, hi=19),
    )
    s.finish()
    if settings.start_emulator:
        try:
            loopback = ipaddress.ip_address(host).is_loopback
        except ValueError:
            loopback = False
        if not loopback:
            raise ConfigError(s.key("start_emulator"), f"needs a loopback host (127.0.0.N), got {host!r}")
    return settings
