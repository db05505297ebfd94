"""Universal Robots arm through ur-rtde (RTDEControlInterface + RTDEReceiveInterface).

Commands: a base-frame TCP twist ``[vx, vy, vz, wx, wy, wz]`` (m/s, rad/s; the linear
velocity of the TCP point) sent with ``speedL`` every control cycle (``command = "servol"``
integrates it into a servoL target pose instead).  speedL latches the velocity on the robot,
so the driver arms the RTDE watchdog before the first non-zero command (``watchdog_hz``: the control script stops
the program when no command arrives for 1/f s) and calls ``speedStop`` on every exit path.

State: ``b_T_e`` is the robot's TCP pose (``actual_TCP_pose``, rotation vector), ``v_b``
``actual_TCP_speed``, ``q``/``dq`` the joints.  ``mode`` follows robot mode, safety mode and
program state: protective stop / emergency stop / program stopped / disconnected halt the arm
(write_command raises SafetyStop or HardwareError) and motion comes back only through an
explicit ``reenable()`` (unlock the protective stop on the dashboard, power on and release
the brakes after an emergency stop has been released, re-upload the control script).

Threads: ur-rtde's constructors hold the GIL and can block (ur-rtde-notes.md section 6), so
they run in a helper thread with a deadline (``open``) or in the background supervisor
thread that reconnects with exponential backoff -- never in ``write_command``.  A raw-socket
probe of the RTDE port precedes every constructor so a dead or silent controller costs a
bounded connect timeout, not a frozen interpreter.  (A controller that completes the
handshake and then never streams would still freeze ur-rtde's constructor; that residual
risk is ur-rtde's.)

Options (``[robot.options]``): host (required), series "e-series" | "cb3", command,
speedl_acceleration, speedl_time, stop_acceleration, servo_lookahead_s, servo_gain,
watchdog_hz, connect_timeout_s, reconnect, reconnect_backoff_s [min, max],
remote_control_check, upper_range_registers, reenable_timeout_s, rtde_thread_priority,
max_state_age_s, tcp_nodelay, start_emulator,
emulator_args.  See configs/ur-eseries.toml.
"""

from __future__ import annotations

import collections
import ipaddress
import logging
import math
import socket
import struct
import threading
import time
from dataclasses import dataclass

import numpy as np

from vsd.config_reader import Section
from vsd.errors import ConfigError, HardwareError, SafetyStop, Timeout
from vsd.geometry.se3 import exp_twist, hom, log_pose, rot_from_thetau
from vsd.interfaces import RobotCommand, RobotInfo, RobotState

log = logging.getLogger("vsd.drivers.ur")

JOINT_NAMES = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
CONTROL_RATE_HZ = {"e-series": 500.0, "cb3": 125.0}
# UR's own caps (safety-system defaults): a config must not ask for more than the arm can do.
_TCP_SPEED_CAP = np.array([1.0, 1.0, 1.0, math.pi, math.pi, math.pi])
_DEFAULT_LIMITS = (np.array([0.25] * 3 + [1.0] * 3), np.array([1.0] * 3 + [3.0] * 3),
                   np.array([20.0] * 3 + [60.0] * 3))

# UR enumerations (ur-rtde-notes.md section 3)
ROBOT_MODE_RUNNING, ROBOT_MODE_POWER_OFF, ROBOT_MODE_IDLE = 7, 3, 5
SAFETY_NORMAL, SAFETY_REDUCED, SAFETY_PROTECTIVE, SAFETY_SAFEGUARD = 1, 2, 3, 5
SAFETY_ESTOPS = (6, 7)
RUNTIME_PLAYING = 2


def mode_from_status(connected: bool, robot_mode: int, safety_mode: int, runtime_state: int,
                     latch: str | None) -> tuple[str, tuple[str, ...]]:
    """Map the robot's status to a vsd.interfaces.ROBOT_MODES entry and fault strings.

    ``latch``: the reason the driver still refuses motion (cleared by ``reenable()``), or None.
    """
    if not connected:
        return "disconnected", ("RTDE connection lost",)
    if safety_mode in SAFETY_ESTOPS:
        return "emergency_stop", (f"emergency stop (safety mode {safety_mode})",)
    if safety_mode in (SAFETY_PROTECTIVE, SAFETY_SAFEGUARD, 12, 13):
        return "protective_stop", (f"protective/safeguard stop (safety mode {safety_mode})",)
    if safety_mode not in (SAFETY_NORMAL, SAFETY_REDUCED):
        return "fault", (f"safety fault (safety mode {safety_mode})",)
    if robot_mode != ROBOT_MODE_RUNNING:
        return "idle", (f"robot not running (robot mode {robot_mode})",)
    if runtime_state != RUNTIME_PLAYING:
        return "program_stopped", (f"control script not running (runtime state {runtime_state})",)
    if latch is not None:
        return "idle", (f"re-enable required: {latch}",)
    return "running", ()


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
    max_state_age_s: float
    tcp_nodelay: bool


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
        rtde_thread_priority=s.int("rtde_thread_priority", 0, lo=0, hi=98),
        max_state_age_s=s.float("max_state_age_s", 0.1, lo=0.001, hi=2.0),
        tcp_nodelay=s.bool("tcp_nodelay", True),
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


def probe_rtde(host: str, timeout_s: float) -> None:
    """Raw-socket check that the RTDE server answers the handshake *and streams* (HardwareError
    if not), within ``timeout_s``.

    ur-rtde's constructors hold the GIL and wait without a timeout for the first data package,
    so a controller that accepts but never streams would freeze the whole interpreter; this
    probe (protocol v2, a one-field output recipe at 10 Hz, start, one data package) catches
    it before ur-rtde is called.
    """
    deadline = time.monotonic() + timeout_s

    def package(sock, buf: bytearray) -> tuple[int, bytes]:
        while True:
            if len(buf) >= 3:
                size, ptype = struct.unpack_from(">HB", buf)
                if len(buf) >= size:
                    payload = bytes(buf[3:size])
                    del buf[:size]
                    return ptype, payload
            sock.settimeout(max(0.001, deadline - time.monotonic()))
            chunk = sock.recv(4096)
            if not chunk:
                raise ConnectionError("connection closed")
            buf += chunk

    def request(sock, buf, ptype: str, payload: bytes) -> bytes:
        sock.sendall(struct.pack(">HB", len(payload) + 3, ord(ptype)) + payload)
        rtype, reply = package(sock, buf)
        if rtype != ord(ptype) or not reply or reply[0] == 0:
            raise ConnectionError(f"{ptype} request refused ({chr(rtype)} {reply[:40]!r})")
        return reply

    try:
        with socket.create_connection((host, 30004), timeout=timeout_s) as sock:
            buf = bytearray()
            request(sock, buf, "V", struct.pack(">H", 2))
            request(sock, buf, "O", struct.pack(">d", 10.0) + b"timestamp")
            request(sock, buf, "S", b"")
            while True:
                ptype, _ = package(sock, buf)
                if ptype == ord("U"):
                    return
    except (OSError, ConnectionError, struct.error) as exc:
        raise HardwareError(f"ur: the RTDE server at {host}:30004 does not answer and stream: {exc}") from None


def _on_fifo_thread() -> bool:
    """True on a SCHED_FIFO/SCHED_RR thread (Linux: pid 0 is the calling thread)."""
    import os

    try:
        return os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR)
    except (OSError, AttributeError):
        return False


def _thread_ids() -> set[int]:
    import os

    try:
        return {int(t) for t in os.listdir("/proc/self/task")}
    except OSError:
        return set()


def _raise_threads(tids: set[int], priority: int) -> None:
    """SCHED_FIFO for ur-rtde's own receive threads (1.6.5 leaves them SCHED_OTHER).  Off by
    default: those threads poll the socket, so at FIFO they take a whole core; only for a PC
    with a core to spare.  Without the right to do so: unchanged."""
    import os

    if priority <= 0:
        return
    for tid in tids:
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
        except (OSError, AttributeError):
            log.info("ur: cannot raise ur-rtde thread %d to SCHED_FIFO %d", tid, priority)
            return


def _fds() -> set[int]:
    import os

    try:
        return {int(f) for f in os.listdir("/proc/self/fd")}
    except OSError:
        return set()


def _disable_nagle(fds: set[int], port: int) -> int:
    """TCP_NODELAY on the new sockets connected to ``port``: ur-rtde 1.6.5 leaves Nagle on for
    its RTDE sockets, so a command waits for the controller's ACK (piggybacked on its next data
    package): up to one controller period of added latency (measured with vsd bench ur)."""
    import os

    done = 0
    for fd in fds:
        try:
            s = socket.socket(fileno=os.dup(fd))
        except OSError:
            continue  # not a socket
        try:
            if s.type == socket.SOCK_STREAM and s.getpeername()[1] == port:
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                done += 1
        except (OSError, IndexError, TypeError):
            pass
        finally:
            s.close()  # closes the duplicate only
    return done


class _Link:
    """One connected pair of ur-rtde interfaces."""

    def __init__(self, control, receive):
        self.control = control
        self.receive = receive

    def connected(self) -> bool:
        try:
            return bool(self.receive.isConnected()) and bool(self.control.isConnected())
        except Exception:
            return False

    def dispose(self) -> None:
        """Disconnect both interfaces in parallel (each ur-rtde disconnect sleeps 0.5 s, with
        the GIL released).  The objects themselves must not be destroyed while the daemon runs:
        ur-rtde's destructor disconnects again and holds the GIL for those 0.5 s, freezing every
        thread, so the driver keeps retired links until ``close()``."""
        def _off(obj):
            try:
                obj.disconnect()
            except Exception:
                pass

        threads = [threading.Thread(target=_off, args=(o,), daemon=True)
                   for o in (self.control, self.receive) if o is not None]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=3.0)


class URArm:
    """RobotDriver for a UR e-Series or CB3 arm (see the module docstring)."""

    def __init__(self, info: RobotInfo, settings: URSettings, clock_ns=time.monotonic_ns,
                 config_source: str | None = None):
        self.info = info
        self.settings = settings
        self._config_source = config_source  # handed to a started emulator for its start pose
        self._clock_ns = clock_ns
        self._period_ns = int(round(1e9 / info.control_rate_hz))
        self._link: _Link | None = None
        self._link_lock = threading.Lock()  # swaps of _link
        # ur-rtde's control interface is not safe for concurrent commands from two threads
        # (the control thread's speedL and the supervisor's watchdog kicks)
        self._cmd_lock = threading.Lock()
        # True after a successful halt() until the next command: the arm is at rest, so the
        # supervisor may keep the watchdog fed (a daemon pausing its commands must not stop the
        # program; a dead process still does, and a latched velocity is never kept alive)
        self._halted = True
        # The watchdog is armed right before the first non-zero command of each control script
        # (not at connect: the daemon's start-up may hold the GIL longer than 1/f while the arm
        # is at rest, and a tripped watchdog needs a re-enable; a latched zero speed is harmless)
        self._watchdog_armed = False
        # Arming happens in the supervisor thread: setWatchdog is a blocking ur-rtde command
        # that busy-waits for the script's reply, which ur-rtde's own SCHED_OTHER receive thread
        # must deliver -- from a SCHED_FIFO control thread that is a priority inversion (measured:
        # 50-110 ms stalls and tripped watchdogs with the other core busy)
        self._arm_request = threading.Event()
        self._halt_request = threading.Event()  # halt() from a SCHED_FIFO thread, done here
        self._wake = threading.Event()
        self._latch: str | None = None
        self._open = False
        self._stop = threading.Event()
        self._supervisor: threading.Thread | None = None
        self._emulator = None
        self._last_v = [0.0] * 6  # the last commanded twist (plain floats, see _limited)
        self._vmax = [float(x) for x in info.max_velocity]
        self._dv_max = [float(x) * self._period_ns * 1e-9 for x in info.max_acceleration]
        self._status_cache: tuple = (None, 0, None, "", ())  # (link, stamp, latch, mode, faults)
        self._last_cmd_ns = 0
        self._servo_target: np.ndarray | None = None
        self._last_ts = None
        self._last_ts_ns = 0
        self._last_state: RobotState | None = None
        self._retired: list[_Link] = []  # disconnected links, destroyed in close() (see _Link.dispose)
        self.events: collections.deque = collections.deque(maxlen=100)
        self.counters = {"commands": 0, "clipped_velocity": 0, "clipped_acceleration": 0,
                         "reconnects": 0, "disconnects": 0, "busy_skips": 0,
                         "waiting_for_watchdog": 0}

    # -- construction ---------------------------------------------------------------------
    @classmethod
    def from_config(cls, options: dict, context) -> "URArm":
        cfg = getattr(context, "config", None)
        if cfg is not None:
            lim = cfg.robot.limits
            limits = (lim.velocity, lim.acceleration, lim.jerk)
            if lim.velocity.shape != (6,):
                raise ConfigError("robot.axes", "must be 6 for a UR arm (a base-frame TCP twist)")
        else:
            limits = _DEFAULT_LIMITS
        over = np.nonzero(limits[0] > _TCP_SPEED_CAP)[0]
        if over.size:
            raise ConfigError("robot.limits.velocity",
                              f"axis {int(over[0])} exceeds the UR's own cap {_TCP_SPEED_CAP[over[0]]:.3g}")
        settings = parse_settings(options, context.section, limits[1])
        fifo = getattr(getattr(cfg, "runtime", None), "fifo_priority", 0)
        if fifo and settings.rtde_thread_priority >= fifo:
            raise ConfigError(f"{context.section}.rtde_thread_priority",
                              f"must be below runtime.fifo_priority ({fifo}): the control thread comes first")
        rate = CONTROL_RATE_HZ[settings.series]
        if cfg is not None and cfg.robot.rate_hz > rate:
            raise ConfigError("robot.rate_hz", f"must be <= {rate:g} for a UR {settings.series} "
                              f"(its control cycle), got {cfg.robot.rate_hz:g}")
        info = RobotInfo(name="ur", kind="arm", command_space="twist", joint_names=JOINT_NAMES,
                         control_rate_hz=rate, max_velocity=np.array(limits[0], float),
                         max_acceleration=np.array(limits[1], float), max_jerk=np.array(limits[2], float),
                         twist_frame="base",
                         joint_position_limits_rad=np.tile([-2 * math.pi, 2 * math.pi], (6, 1)))
        source = getattr(cfg, "source", None)
        if source is not None and source.startswith("<"):
            source = None  # the embedded default: the emulator's own default pose
        return cls(info, settings, getattr(context, "clock_ns", time.monotonic_ns), source)

    def _event(self, event: str, reason: str, level: int = logging.WARNING) -> None:
        """Record a driver event (drained by the daemon through ``pop_events``) and log it."""
        self.events.append({"event": event, "reason": reason, "host": self.settings.host})
        log.log(level, "ur %s: %s: %s", self.settings.host, event, reason)

    def pop_events(self) -> list[dict]:
        """Driver events since the last call (JSON-friendly dicts with "event" and "reason")."""
        out = []
        while self.events:
            out.append(self.events.popleft())
        return out

    def _flags(self) -> int:
        import rtde_control

        F = rtde_control.RTDEControlInterface.Flags
        flags = int(F.FLAG_UPLOAD_SCRIPT)
        if self.settings.upper_range_registers:
            flags |= int(F.FLAG_UPPER_RANGE_REGISTERS)
        if not self.settings.remote_control_check:
            flags |= int(F.FLAG_DISABLE_REMOTE_CONTROL_CHECK)
        return flags

    def _construct(self) -> _Link:
        """Build and arm one link.  Blocking, holds the GIL inside ur-rtde: helper threads only."""
        import rtde_control
        import rtde_receive

        st = self.settings
        probe_rtde(st.host, min(0.8 * st.connect_timeout_s, 2.0))  # inside the connect deadline
        freq = CONTROL_RATE_HZ[st.series]
        threads_before = _thread_ids()
        fds_before = _fds()
        try:
            receive = rtde_receive.RTDEReceiveInterface(st.host, freq, [], False, st.upper_range_registers, 0)
        except RuntimeError as exc:
            raise HardwareError(f"ur: RTDE receive interface to {st.host}: {exc}") from None
        try:
            control = rtde_control.RTDEControlInterface(st.host, freq, self._flags())
        except (RuntimeError, ValueError) as exc:
            try:
                receive.disconnect()
            except Exception:
                pass
            self._retired.append(_Link(None, receive))
            raise HardwareError(f"ur: RTDE control interface to {st.host}: {exc}") from None
        _raise_threads(_thread_ids() - threads_before, st.rtde_thread_priority)
        if st.tcp_nodelay:
            _disable_nagle(_fds() - fds_before, 30004)
        return _Link(control, receive)

    def _construct_bounded(self, timeout_s: float) -> _Link:
        """``_construct`` in a helper thread with a deadline; a late success is disposed of."""
        box: dict = {}
        done = threading.Event()
        abandoned = threading.Event()

        def work():
            try:
                box["link"] = self._construct()
            except Exception as exc:
                box["error"] = exc
            done.set()
            if abandoned.is_set() and "link" in box:
                box["link"].dispose()
                self._retired.append(box.pop("link"))

        threading.Thread(target=work, name="ur-connect", daemon=True).start()
        if not done.wait(timeout_s):
            abandoned.set()
            if "link" in box:  # finished between the wait and the flag
                box["link"].dispose()
                self._retired.append(box.pop("link"))
            raise Timeout(f"ur: connecting to {self.settings.host} took longer than {timeout_s:g} s")
        if "error" in box:
            err = box["error"]
            raise err if isinstance(err, HardwareError) else HardwareError(f"ur: {err}")
        return box["link"]

    # -- lifecycle ---------------------------------------------------------------------------
    def open(self) -> None:
        if self._open:
            return
        st = self.settings
        if st.start_emulator and self._emulator is None:
            from vsd.sim_drivers.ur_emulator.process import EmulatorProcess

            args = ["--controller-version", "5.11" if st.series == "e-series" else "3.15"]
            if self._config_source and not {"--q", "--tcp-pose", "--config"} & set(st.emulator_args):
                args += ["--config", self._config_source]
            self._emulator = EmulatorProcess(st.host, [*args, *st.emulator_args])
        try:
            link = self._construct_bounded(st.connect_timeout_s)
        except BaseException:
            self._kill_emulator()
            raise
        with self._link_lock:
            self._link = link
        self._latch = None
        self._last_v = [0.0] * 6
        self._servo_target = None
        self._last_ts = None
        self._halted = True
        self._watchdog_armed = False
        self._open = True
        self._stop.clear()
        self._wake.clear()
        self._arm_request.clear()
        self._halt_request.clear()
        self._supervisor = threading.Thread(target=self._supervise, name="ur-supervisor", daemon=True)
        self._supervisor.start()
        self._event("connected", f"{st.series}, {self.info.control_rate_hz:g} Hz; watchdog {st.watchdog_hz:g} Hz "
                    "armed with the first motion", logging.INFO)

    def close(self) -> None:
        if not self._open:
            self._kill_emulator()
            return
        self.halt(wait=True)
        self._open = False
        self._stop.set()
        self._wake.set()
        if self._supervisor is not None:
            self._supervisor.join(timeout=5.0)
        with self._link_lock:
            link, self._link = self._link, None
        if link is not None:
            try:
                if link.control.isProgramRunning():
                    link.control.stopScript()  # the arm is at rest; leave no program behind
            except Exception:
                pass
            link.dispose()
            self._retired.append(link)
        # Destroying ur-rtde objects costs 0.5 s each with the GIL held; the arm is at rest now.
        self._retired.clear()
        del link
        self._kill_emulator()
        self._event("closed", "speedStop, control script stopped, disconnected", logging.INFO)

    def _kill_emulator(self) -> None:
        if self._emulator is not None:
            self._emulator.kill()
            self._emulator = None

    # -- supervisor: disconnect detection and reconnect with backoff --------------------
    def _supervise(self) -> None:
        st = self.settings
        backoff = st.backoff_min_s
        interval_s = min(0.02, 0.25 / st.watchdog_hz)
        while not self._stop.is_set():
            self._wake.wait(interval_s)
            self._wake.clear()
            if self._stop.is_set():
                return
            link = self._link
            if link is not None:
                if link.connected():
                    if self._halt_request.is_set():
                        self._halt_now(block=True)
                    elif self._arm_request.is_set():
                        self._arm_watchdog(link)
                    elif self._halted:
                        self._kick(link)
                    continue
                with self._link_lock:
                    self._link = None
                self._latch = "connection lost"
                self.counters["disconnects"] += 1
                self._event("disconnected", "RTDE connection lost; halted by the controller's watchdog, "
                            "reconnecting with backoff")
                link.dispose()
                self._retired.append(link)
                backoff = st.backoff_min_s
            if not st.reconnect:
                continue
            try:
                new = self._construct_bounded(st.connect_timeout_s)
            except HardwareError as exc:
                self._event("reconnect_failed", f"{exc}; next try in {backoff:.2g} s", logging.INFO)
                if self._stop.wait(backoff):
                    return
                backoff = min(backoff * 2.0, st.backoff_max_s)
                continue
            if self._stop.is_set():
                new.dispose()
                self._retired.append(new)
                return
            with self._link_lock:
                self._link = new
            self._halted = True  # a fresh control script, the arm at rest
            self._watchdog_armed = False
            self._last_ts = None
            self.counters["reconnects"] += 1
            self._event("reconnected", "motion needs an explicit re-enable")

    def _arm_watchdog(self, link: _Link) -> None:
        """setWatchdog off the control thread; the control thread skips commands meanwhile."""
        with self._cmd_lock:
            try:
                if not self._watchdog_armed:
                    if link.control.setWatchdog(self.settings.watchdog_hz):
                        # let the script's "ready" reach ur-rtde before the next speedL, so the
                        # control thread's realtime command does not spin waiting for it
                        time.sleep(3 * self._period_ns * 1e-9)
                        self._watchdog_armed = True
                    else:
                        self._event("watchdog_failed", "setWatchdog refused (control script not running)")
            except Exception as exc:
                self._event("watchdog_failed", f"setWatchdog: {exc}")
            finally:
                self._arm_request.clear()

    def _kick(self, link: _Link) -> None:
        with self._cmd_lock:
            if not self._halted:
                return
            try:
                if link.control.isProgramRunning():
                    link.control.kickWatchdog()
            except Exception:
                pass

    # -- state -----------------------------------------------------------------------------
    def _status(self, link: _Link | None) -> tuple[str, tuple[str, ...]]:
        if link is None:
            return mode_from_status(False, 0, 0, 0, self._latch)
        r = link.receive
        return mode_from_status(True, r.getRobotMode(), r.getSafetyMode(), r.getRuntimeState(), self._latch)

    def read_state(self, timeout_s: float = 0.1) -> RobotState:
        """The newest state the RTDE stream delivered, without waiting while it is fresh.

        ``stamp_ns`` is when the driver first saw that sample, so its age is visible.  A
        sample older than ``max_state_age_s`` (a stalled stream) makes it wait up to
        ``timeout_s`` for a new one and then raise Timeout.  Shorter gaps are normal jitter of
        an RTDE stream and not a fault (the controller's watchdog and ur-rtde's own 2.5 s
        receive timeout guard the link).  A lost connection is reported as mode
        "disconnected" with the last known pose (the supervisor is already reconnecting).
        """
        if not self._open:
            raise HardwareError("ur: read_state before open()")
        link = self._link
        if link is None:
            return self._disconnected_state()
        max_age_ns = int(self.settings.max_state_age_s * 1e9)
        try:
            r = link.receive
            deadline = None
            while True:
                ts = r.getTimestamp()
                now = self._clock_ns()
                if ts != self._last_ts:
                    self._last_ts, self._last_ts_ns = ts, now
                    break
                if now - self._last_ts_ns <= max_age_ns:
                    break
                if deadline is None:
                    deadline = now + int(timeout_s * 1e9)
                elif now >= deadline:
                    if not link.connected():
                        return self._disconnected_state()
                    raise Timeout(f"ur: no RTDE data for {(now - self._last_ts_ns) * 1e-9:.3f} s")
                time.sleep(0.0002)
            pose = np.asarray(r.getActualTCPPose(), dtype=float)
            speed = np.asarray(r.getActualTCPSpeed(), dtype=float)
            q = np.asarray(r.getActualQ(), dtype=float)
            dq = np.asarray(r.getActualQd(), dtype=float)
            mode, faults = self._status(link)
            self._status_cache = (link, self._clock_ns(), self._latch, mode, faults)
        except (RuntimeError, ValueError) as exc:
            raise HardwareError(f"ur: reading state: {exc}") from None
        state = RobotState(stamp_ns=self._last_ts_ns, q=q, dq=dq,
                           b_T_e=hom(rot_from_thetau(pose[3:]), pose[:3]), v_b=speed,
                           mode=mode, faults=faults)
        self._last_state = state
        return state

    def _disconnected_state(self) -> RobotState:
        last = self._last_state
        mode, faults = mode_from_status(False, 0, 0, 0, self._latch)
        if last is None:
            return RobotState(stamp_ns=self._clock_ns(), q=np.zeros(6), dq=np.zeros(6), b_T_e=np.eye(4),
                              v_b=np.zeros(6), mode=mode, faults=faults)
        return RobotState(stamp_ns=last.stamp_ns, q=last.q, dq=np.zeros(6), b_T_e=last.b_T_e,
                          v_b=np.zeros(6), mode=mode, faults=faults)

    # -- commands ----------------------------------------------------------------------------
    def _limited(self, v: list[float]) -> list[float]:
        """Hard limits: velocity (direction kept), and the change since the last command.

        Plain floats: six numpy operations on (6,) arrays cost ~10x more per control cycle."""
        ratio = max(abs(x) / m for x, m in zip(v, self._vmax))
        if ratio > 1.0:
            v = [x / ratio for x in v]
            self.counters["clipped_velocity"] += 1
        # One control period's worth of change per command, whatever the loop's lateness: a late
        # loop then accelerates more slowly, never faster (speedL ramps at speedl_acceleration).
        last = self._last_v
        dv = [x - y for x, y in zip(v, last)]
        ratio = max(abs(d) / s for d, s in zip(dv, self._dv_max))
        if ratio > 1.0:
            v = [y + d / ratio for y, d in zip(last, dv)]
            self.counters["clipped_acceleration"] += 1
        return v

    def _refuse(self, mode: str, faults: tuple[str, ...]) -> None:
        text = f"ur: motion refused, robot {mode}: {'; '.join(faults)}"
        if self._latch is None and mode != "running":
            self._latch = mode.replace("_", " ")
            self._event(mode, f"{'; '.join(faults)}; motion needs an explicit re-enable")
        self._last_v = [0.0] * 6
        self._servo_target = None
        if mode in ("protective_stop", "emergency_stop"):
            raise SafetyStop(text)
        raise HardwareError(text)

    def write_command(self, cmd: RobotCommand) -> None:
        if not self._open:
            raise HardwareError("ur: write_command before open()")
        v = np.asarray(cmd.values, dtype=float)
        if cmd.kind != "twist" or cmd.frame != "base" or v.shape != (6,) or not np.all(np.isfinite(v)):
            self.halt()  # the latched speed must not outlive a bad command
            raise ValueError(f"ur: takes 6 finite base-frame twist values, got {cmd.kind} "
                             f"{v.shape} in frame {cmd.frame!r}")
        link = self._link
        if link is None:
            self._refuse("disconnected", ("RTDE connection lost",))
        now = self._clock_ns()
        cached = self._status_cache
        if cached[0] is link and now - cached[1] < self._period_ns and cached[2] == self._latch:
            mode, faults = cached[3], cached[4]  # read by read_state this cycle
        else:
            try:
                mode, faults = self._status(link)
            except (RuntimeError, ValueError) as exc:
                raise HardwareError(f"ur: reading status: {exc}") from None
        if mode != "running":
            self._refuse(mode, faults)
        v = self._limited(v.tolist())
        st = self.settings
        if self._halt_request.is_set() or not self._cmd_lock.acquire(timeout=self._period_ns * 0.25e-9):
            # Held by the supervisor feeding the watchdog of the halted arm (ur-rtde's kick
            # waits for the script's "ready", which a stalled stream delays) or by a halt() of
            # another thread: skip this cycle rather than block the control thread.  The arm is
            # at rest or being stopped, and the limiter state is left as it was.
            self.counters["busy_skips"] += 1
            return
        try:
            if not self._watchdog_armed and any(v):
                # no motion before the watchdog is armed: the supervisor arms it (a few ms);
                # until then this cycle's command is skipped (the arm stays at rest)
                self.counters["waiting_for_watchdog"] += 1
                self._arm_request.set()
                self._wake.set()
                return
            self._halted = False
            if st.command == "speedl":
                ok = link.control.speedL(v, st.speedl_acceleration, st.speedl_time)
            else:
                ok = self._servo(link, np.array(v), now)
        except (RuntimeError, ValueError) as exc:
            raise HardwareError(f"ur: {st.command}: {exc}") from None
        finally:
            self._cmd_lock.release()
        if not ok:
            mode, faults = self._status(self._link)
            self._refuse(mode if mode != "running" else "program_stopped",
                         faults or (f"{st.command} refused by the control script",))
        self._last_v = v
        self._last_cmd_ns = now
        self.counters["commands"] += 1

    def _servo(self, link: _Link, v: np.ndarray, now_ns: int) -> bool:
        """servoL mode: integrate the twist into a target pose held by the controller."""
        period_s = self._period_ns * 1e-9
        if self._servo_target is None:
            pose = np.asarray(link.receive.getActualTCPPose(), dtype=float)
            self._servo_target = hom(rot_from_thetau(pose[3:]), pose[:3])
        T = self._servo_target
        # speedL's convention: v at the TCP point, w about base axes -> rotate in place.
        step = exp_twist(np.concatenate([np.zeros(3), T[:3, :3].T @ v[3:]]), period_s)
        T = T @ step
        T[:3, 3] += v[:3] * period_s
        self._servo_target = T
        p = log_pose(T)
        return link.control.servoL(p.tolist(), 0.0, 0.0, period_s, self.settings.servo_lookahead_s,
                                   self.settings.servo_gain)

    def halt(self, wait: bool | None = None) -> None:
        """speedStop (servoStop in servoL mode): decelerate at ``stop_acceleration``.  Never raises.

        Blocks until the controller reports the arm at rest -- except, by default, on a
        SCHED_FIFO thread (the daemon's control thread): ur-rtde busy-waits for the script's
        reply, which its own SCHED_OTHER receive thread must deliver, so there the stop is
        handed to the supervisor thread and halt returns at once (commands are skipped until
        the stop is done).  ``wait`` forces either behaviour.
        """
        self._last_v = [0.0] * 6
        self._servo_target = None
        if self._link is None:
            return
        if wait is None:
            wait = not _on_fifo_thread()
        if not wait:
            self._halt_request.set()
            self._wake.set()
            return
        self._halt_now(block=True)

    def _halt_now(self, block: bool) -> None:
        link = self._link
        if link is None:
            return
        if not self._cmd_lock.acquire(timeout=0.1):
            if self._halted or not block:
                return  # the supervisor is feeding the watchdog of an arm already at rest
            self._cmd_lock.acquire()
        try:
            self._halt_request.clear()
            c = link.control
            ok = True  # no program: the controller already stopped the arm
            if c.isProgramRunning():
                a = self.settings.stop_acceleration
                ok = c.servoStop(a) if self.settings.command == "servol" else c.speedStop(a)
                # let the script's "ready" reach ur-rtde before the next realtime command
                time.sleep(3 * self._period_ns * 1e-9)
            # a refused stop with the program still playing may leave the arm moving: then
            # the watchdog must stay hungry
            self._halted = bool(ok) or not c.isProgramRunning()
        except Exception as exc:  # halt never raises
            log.warning("ur %s: halt: %s", self.settings.host, exc)
        finally:
            self._cmd_lock.release()

    # -- re-enable ----------------------------------------------------------------------------
    def reenable(self, timeout_s: float | None = None) -> None:
        """Make the arm accept motion again after a stop, explicitly (ops/daemon call).

        Protective stop: unlock on the dashboard (retried while the controller's 5 s rule
        refuses), close the popup.  Emergency stop: only once released on the robot; then
        power on and release the brakes.  Then re-upload the control script, wait until it
        plays and re-arm the watchdog.  Raises SafetyStop / HardwareError / Timeout.
        """
        if not self._open:
            raise HardwareError("ur: reenable before open()")
        import dashboard_client

        st = self.settings
        deadline = time.monotonic() + (timeout_s if timeout_s is not None else st.reenable_timeout_s)
        link = self._link
        if link is None:
            raise HardwareError(f"ur: {st.host} is not connected (reconnecting)")
        r, c = link.receive, link.control
        try:
            if r.getSafetyMode() in SAFETY_ESTOPS or r.isEmergencyStopped():
                raise SafetyStop("ur: emergency stop engaged: release it on the robot first")
            db = dashboard_client.DashboardClient(st.host)
            db.connect(2000)
            try:
                if r.getSafetyMode() == SAFETY_PROTECTIVE or r.isProtectiveStopped():
                    while True:
                        try:
                            db.unlockProtectiveStop()
                            break
                        except RuntimeError as exc:  # "Cannot unlock ... until 5s after occurrence"
                            if time.monotonic() > deadline:
                                raise Timeout(f"ur: protective stop not released: {exc}") from None
                            time.sleep(0.25)
                    db.closeSafetyPopup()
                    self._wait(lambda: r.getSafetyMode() == SAFETY_NORMAL, deadline, "safety mode NORMAL")
                if r.getRobotMode() in (ROBOT_MODE_POWER_OFF, ROBOT_MODE_IDLE):
                    db.powerOn()
                    self._wait(lambda: r.getRobotMode() in (ROBOT_MODE_IDLE, ROBOT_MODE_RUNNING), deadline, "power on")
                    db.brakeRelease()
                    self._wait(lambda: r.getRobotMode() == ROBOT_MODE_RUNNING, deadline, "brake release")
            finally:
                try:
                    db.disconnect()
                except Exception:
                    pass
            with self._cmd_lock:
                if not c.isProgramRunning():
                    if not c.reuploadScript():
                        raise HardwareError("ur: re-uploading the control script failed")
                self._wait(c.isProgramRunning, deadline, "control script running")
                self._watchdog_armed = False  # a new script: armed again before the next motion
            # The receive stream is a separate RTDE connection and may lag the control one by a
            # package: clear the latch only once the state the control loop reads says running,
            # or the daemon would see a stale "program stopped" right after this returns.
            self._wait(lambda: mode_from_status(True, r.getRobotMode(), r.getSafetyMode(),
                                                r.getRuntimeState(), None)[0] == "running",
                       deadline, "the robot state to report running")
        except RuntimeError as exc:
            raise HardwareError(f"ur: reenable: {exc}") from None
        self._latch = None
        self._last_v = [0.0] * 6
        self._servo_target = None
        self._halted = True
        self._event("reenabled", "the arm accepts motion again", logging.INFO)

    @staticmethod
    def _wait(pred, deadline: float, what: str) -> None:
        while not pred():
            if time.monotonic() > deadline:
                raise Timeout(f"ur: timed out waiting for {what}")
            time.sleep(0.01)
