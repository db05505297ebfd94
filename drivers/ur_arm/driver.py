"""The RobotDriver of a Universal Robots arm through ur-rtde (RTDEControlInterface +
RTDEReceiveInterface).

Commands: a base-frame TCP twist ``[vx, vy, vz, wx, wy, wz]`` (m/s, rad/s; the linear
velocity of the TCP point) sent with ``speedL`` every control cycle, clipped to one period's
change and ramped on the robot's clock at that change's own rate (``speedl_acceleration`` is
the ceiling; safety.speedl_ramp) (``command = "servol"``
integrates it into a servoL target pose instead).  speedL latches the velocity on the robot,
so the driver arms the RTDE watchdog before the first non-zero command (``watchdog_hz``: the
control script stops the program when no command arrives for 1/f s) and calls ``speedStop``
on every exit path.

State: ``b_T_e`` is the robot's TCP pose (``actual_TCP_pose``, rotation vector), ``v_b``
``actual_TCP_speed``, ``q``/``dq`` the joints.  ``mode`` follows robot mode, safety mode and
program state (safety.py): protective stop / emergency stop / program stopped / disconnected
halt the arm (write_command raises SafetyStop or HardwareError) and motion comes back only
through an explicit ``reenable()``.

Threads: the control thread calls read_state / write_command and never a blocking ur-rtde
call; the supervisor thread detects a lost link, names what happened (link.describe_loss),
reconnects with exponential backoff, arms the watchdog and performs halts requested from a
SCHED_FIFO thread.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time

import numpy as np

from vsd.errors import ConfigError, HardwareError, SafetyStop, Timeout
from vsd.geometry.se3 import exp_twist, hom, log_pose, rot_from_thetau
from vsd.interfaces import RobotCommand, RobotInfo, RobotState

from .events import DriverEvents
from .link import (ConnectWorker, Link, construct_bounded, describe_loss, on_fifo_thread, reconnect_bounded,
                   set_thread_fifo, set_thread_other)
from .options import CONTROL_RATE_HZ, DEFAULT_LIMITS, JOINT_NAMES, TCP_SPEED_CAP, URSettings, parse_settings
from .safety import limit_twist, mode_from_status, release_safety_stop, speedl_ramp, wait_until

log = logging.getLogger("vsd.drivers.ur")


class URArm:
    """RobotDriver for a UR e-Series or CB3 arm (see the module docstring)."""

    def __init__(self, info: RobotInfo, settings: URSettings, clock_ns=time.monotonic_ns,
                 config_source: str | None = None):
        self.info = info
        self.settings = settings
        self._config_source = config_source  # handed to a started emulator for its start pose
        self._clock_ns = clock_ns
        self._period_ns = int(round(1e9 / info.control_rate_hz))
        self._link: Link | None = None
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
        self._retry_now = threading.Event()  # reenable() while reconnecting: no more backoff
        self._wake = threading.Event()
        self._latch: str | None = None
        self._open = False
        self._stop = threading.Event()
        self._supervisor: threading.Thread | None = None
        self._emulator = None
        self._last_v = [0.0] * 6  # the last commanded twist (plain floats, see limit_twist)
        self._vmax = [float(x) for x in info.max_velocity]
        self._dv_max = [float(x) * self._period_ns * 1e-9 for x in info.max_acceleration]
        # smallest per-axis acceleration limit of the linear and angular parts (safety.speedl_ramp)
        self._ramp_limits = (float(min(info.max_acceleration[:3])), float(min(info.max_acceleration[3:])))
        self._status_cache: tuple = (None, 0, None, "", ())  # (link, stamp, latch, mode, faults)
        self._last_cmd_ns = 0
        self._servo_target: np.ndarray | None = None
        self._last_ts = None
        self._last_ts_ns = 0
        self._last_state: RobotState | None = None
        # the lost link, disposed: the next reconnect reuses its ur-rtde objects (link.reconnect_link)
        self._lost: Link | None = None
        # links not to be reused (half built, abandoned after a timeout), destroyed while no link
        # is up and in close() (_destroy_retired)
        self._retired: list[Link] = []
        self._connector = ConnectWorker()  # one thread for every build and reconnect (link.ConnectWorker)
        self.events = DriverEvents(settings.host)
        self._reported_mode = "running"  # the last mode read_state reported an event for
        self._loss: str | None = None  # what happened to the last lost link (describe_loss)
        self.counters = {"commands": 0, "clipped_velocity": 0, "clipped_acceleration": 0,
                         "reconnects": 0, "disconnects": 0, "busy_skips": 0,
                         "waiting_for_watchdog": 0, "retired_destroyed": 0}
        # maxima (ms): setWatchdog's duration, gaps between the supervisor's kicks of a halted
        # arm and between commands of a moving one (each write re-feeds the watchdog)
        self.timing: dict[str, float] = {}
        self._last_kick_ns = 0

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
            limits = DEFAULT_LIMITS
        over = np.nonzero(limits[0] > TCP_SPEED_CAP)[0]
        if over.size:
            raise ConfigError("robot.limits.velocity",
                              f"axis {int(over[0])} exceeds the UR's own cap {TCP_SPEED_CAP[over[0]]:.3g}")
        settings = parse_settings(options, context.section, limits[1])
        fifo = getattr(getattr(cfg, "runtime", None), "fifo_priority", 0)
        if fifo and settings.rtde_thread_priority >= fifo:
            raise ConfigError(f"{context.section}.rtde_thread_priority",
                              f"must be below runtime.fifo_priority ({fifo}): the control thread comes first")
        if fifo and settings.supervisor_priority >= fifo:
            raise ConfigError(f"{context.section}.supervisor_priority",
                              f"must be below runtime.fifo_priority ({fifo}): the control thread comes first")
        # The threads a blocking ur-rtde call waits on rank above the threads that wait: the
        # receive threads (they deliver the script's status) over the supervisor, both under the
        # control thread.
        if settings.rtde_thread_priority < 0:
            settings = dataclasses.replace(settings, rtde_thread_priority=max(0, fifo - 1) if fifo else 0)
        if settings.supervisor_priority < 0:
            settings = dataclasses.replace(settings, supervisor_priority=max(0, fifo - 2) if fifo else 0)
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
        self.events.emit(event, reason, level)

    def pop_events(self) -> list[dict]:
        """Driver events since the last call (JSON-friendly dicts with "event" and "reason")."""
        return self.events.pop()

    def _construct_bounded(self) -> Link:
        return construct_bounded(self.settings, CONTROL_RATE_HZ[self.settings.series], self._retired,
                                 self._connector)

    def _reconnect_bounded(self) -> Link:
        """A link again: the lost link's own objects reconnected, else (none, or its reconnect
        timed out) new ones."""
        lost = self._lost
        if lost is None:
            return self._construct_bounded()
        try:
            link = reconnect_bounded(lost, self.settings, CONTROL_RATE_HZ[self.settings.series], self._retired,
                                     self._connector)
        except Timeout:
            self._lost = None  # in an unknown state: not reused
            self._retired.append(lost)
            raise
        self._lost = None
        return link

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
            link = self._construct_bounded()
        except BaseException:
            self._connector.stop()
            self._kill_emulator()
            raise
        with self._link_lock:
            self._link = link
        self._latch = None
        self._loss = None
        self._reported_mode = "running"
        self._last_v = [0.0] * 6
        self._servo_target = None
        self._last_ts = None
        self._halted = True
        self._watchdog_armed = False
        self._open = True
        self._stop.clear()
        self._retry_now.clear()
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
        self._retry_now.set()
        if self._supervisor is not None:
            self._supervisor.join(timeout=5.0)
        self._connector.stop()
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
        if self._lost is not None:
            self._retired.append(self._lost)
            self._lost = None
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
        realtime = set_thread_fifo(st.supervisor_priority)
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
                moving = self._watchdog_armed and not self._halted
                with self._link_lock:
                    self._link = None
                self._loss = self._quick_loss()  # at once, for the control thread; refined below
                self._latch = "connection lost"
                self.counters["disconnects"] += 1
                self._loss = describe_loss(st.host, self._data_age_s(), 0.3, link.death())
                self._latch = f"connection lost ({self._loss})"
                self._event("disconnected", f"{self._loss}; " + (
                    "the controller's watchdog stops the arm" if moving else "the arm was at rest")
                    + "; reconnecting with backoff")
                link.dispose()  # a child process (rtde_process.py) is killed at once
                self._lost = link if link.reusable else None  # reconnected below, not rebuilt
                backoff = st.backoff_min_s
            del link
            if self._retired and self._link is None:
                self._destroy_retired()
            if not st.reconnect:
                continue
            if realtime:  # ur-rtde's new threads inherit this thread's policy: not FIFO for them
                set_thread_other()
            try:
                new = self._reconnect_bounded()
            except HardwareError as exc:
                # once per distinct reason; the repeats are summarised when the link is back
                self.events.condition("reconnect", "reconnect_failed",
                                      f"{exc}; retrying with backoff up to {st.backoff_max_s:g} s",
                                      logging.INFO)
                # the backoff, cut short by a reenable() (an operator asking now: try now)
                self._retry_now.wait(backoff)
                self._retry_now.clear()
                if self._stop.is_set():
                    return
                backoff = min(backoff * 2.0, st.backoff_max_s)
                continue
            finally:
                if realtime:
                    set_thread_fifo(st.supervisor_priority)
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
            if self.events.ongoing("reconnect"):
                self.events.clear("reconnect", "reconnected", "motion needs an explicit re-enable",
                                  logging.WARNING)
            else:
                self._event("reconnected", "motion needs an explicit re-enable")

    def _destroy_retired(self) -> None:
        """Destroy the retired ur-rtde objects (disconnected, see Link.dispose), on the supervisor
        while no link is up.  ur-rtde's destructor holds the GIL (measured: 0.57 s for a control
        interface, 0.07 s for a receive one), freezing every thread of the process; with no link
        the arm cannot move on a command of ours (the controller's watchdog stopped it, or it
        rests) and the driver refuses motion until reconnected and re-enabled, so the freeze
        only delays the reconnect and the daemon's state publication.  Kept until close(), each
        pair held 24 file descriptors and ~70 kB (measured): a long run with many reconnects
        would exhaust the descriptor limit."""
        if self._status_cache[0] is not self._link:
            self._status_cache = (None, 0, None, "", ())  # no reference left to a retired link
        while self._retired and self._link is None:
            t0 = time.monotonic_ns()
            link = self._retired.pop()
            del link  # the last reference: ur-rtde's destructors run here
            self._timing_max("destroy_retired_ms", (time.monotonic_ns() - t0) * 1e-6)
            self.counters["retired_destroyed"] += 1

    def _data_age_s(self) -> float | None:
        """Seconds since read_state last saw a new RTDE package (None before the first)."""
        if self._last_ts is None:
            return None
        return (self._clock_ns() - self._last_ts_ns) * 1e-9

    def _loss_of(self, link: Link) -> str:
        """The loss of ``link`` as known now: the supervisor's account once it has handled it."""
        if self._link is not link and self._loss is not None:
            return self._loss
        return self._quick_loss()

    def _quick_loss(self) -> str:
        """What a link that ur-rtde reports down most likely lost, without probing (for the
        control thread; the supervisor refines it with link.describe_loss)."""
        age = self._data_age_s()
        if age is not None and age > 1.0:
            return f"RTDE stream lost: no data for {age:.1f} s"
        return "RTDE stream lost: the connection closed"

    def _arm_watchdog(self, link: Link) -> None:
        """setWatchdog off the control thread; the control thread skips commands meanwhile."""
        with self._cmd_lock:
            try:
                if not self._watchdog_armed:
                    t0 = time.monotonic_ns()
                    ok = link.control.setWatchdog(self.settings.watchdog_hz)
                    self._timing_max("arm_ms", (time.monotonic_ns() - t0) * 1e-6)
                    if ok:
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

    def _kick(self, link: Link) -> None:
        with self._cmd_lock:
            if not self._halted:
                return
            try:
                if link.control.isProgramRunning():
                    link.control.kickWatchdog()
                    now = time.monotonic_ns()
                    if self._last_kick_ns:
                        self._timing_max("kick_gap_ms", (now - self._last_kick_ns) * 1e-6)
                    # (the control thread zeroes _last_kick_ns when the arm moves again)
                    self._last_kick_ns = now
            except Exception:
                pass

    def _timing_max(self, name: str, value_ms: float) -> None:
        """Largest value seen (ms) in ``timing``: where a starved thread shows up."""
        if value_ms > self.timing.get(name, 0.0):
            self.timing[name] = round(value_ms, 2)

    # -- state -----------------------------------------------------------------------------
    def _status(self, link: Link | None) -> tuple[str, tuple[str, ...]]:
        if link is None:
            return mode_from_status(False, 0, 0, 0, self._latch, self._loss)
        return mode_from_status(True, *link.status_codes(), self._latch)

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
        st_age = self.settings.max_state_age_s
        max_age_ns = int(st_age * 1e9)
        try:
            deadline = None
            while True:
                snap = link.snapshot()  # one round trip to the ur-rtde process (rtde_process.py)
                ts = snap[0]
                now = self._clock_ns()
                if ts != self._last_ts:
                    self._last_ts, self._last_ts_ns = ts, now
                    if self.events.ongoing("stall"):
                        self.events.clear("stall", "stream_resumed", "RTDE data flows again")
                    break
                if not link.connected():  # its last values are stale now
                    return self._disconnected_state(self._loss_of(link))
                if now - self._last_ts_ns <= max_age_ns:
                    break
                if deadline is None:
                    deadline = now + int(timeout_s * 1e9)
                elif now >= deadline:
                    # the same text for the whole outage (a caller that logs each new fault
                    # text logs it once); one event with the measured age, repeats summarised
                    self.events.condition("stall", "stream_stalled", (
                        f"no RTDE data for {(now - self._last_ts_ns) * 1e-9:.3f} s "
                        "(the controller's stream stalled; the link is up)"), new_reason_reports=False)
                    raise Timeout(f"ur: no RTDE data for over {st_age:g} s (stream stalled)")
                time.sleep(0.0002)
            pose = np.asarray(snap[1], dtype=float)
            speed = np.asarray(snap[2], dtype=float)
            q = np.asarray(snap[3], dtype=float)
            dq = np.asarray(snap[4], dtype=float)
            mode, faults = mode_from_status(True, snap[5], snap[6], snap[7], self._latch)
            if mode != self._reported_mode:
                self._mode_changed(mode, faults)
            self._status_cache = (link, self._clock_ns(), self._latch, mode, faults)
        except (RuntimeError, ValueError) as exc:
            raise HardwareError(f"ur: reading state: {exc}") from None
        state = RobotState(stamp_ns=self._last_ts_ns, q=q, dq=dq,
                           b_T_e=hom(rot_from_thetau(pose[3:]), pose[:3]), v_b=speed,
                           mode=mode, faults=faults)
        self._last_state = state
        return state

    def _mode_changed(self, mode: str, faults: tuple[str, ...]) -> None:
        """One event when the robot leaves "running" (the first cause; the idle state a latch
        leaves behind is not a new one), and the latch: motion only after reenable()."""
        self._reported_mode = mode
        if mode == "running" or (mode == "idle" and self._latch is not None):
            return
        self._event(mode, f"{'; '.join(faults)}; motion needs an explicit re-enable")
        if self._latch is None:
            self._latch = mode.replace("_", " ")

    def _disconnected_state(self, loss: str | None = None) -> RobotState:
        last = self._last_state
        mode, faults = mode_from_status(False, 0, 0, 0, self._latch, loss or self._loss)
        if last is None:
            return RobotState(stamp_ns=self._clock_ns(), q=np.zeros(6), dq=np.zeros(6), b_T_e=np.eye(4),
                              v_b=np.zeros(6), mode=mode, faults=faults)
        return RobotState(stamp_ns=last.stamp_ns, q=last.q, dq=np.zeros(6), b_T_e=last.b_T_e,
                          v_b=np.zeros(6), mode=mode, faults=faults)

    # -- commands ----------------------------------------------------------------------------
    def _refuse(self, mode: str, faults: tuple[str, ...]) -> None:
        text = f"ur: motion refused, robot {mode}: {'; '.join(faults)}"
        if self._latch is None and mode != "running":
            self._latch = mode.replace("_", " ")
            if mode != "disconnected":  # the supervisor reports a loss, with what happened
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
            self._refuse("disconnected", (self._loss or "RTDE connection lost",))
        if not link.connected():
            # a command on a dead link makes ur-rtde reconnect inside the call, on this thread
            # (dashboard, script upload: blocking), and report that reconnect's failure
            # instead of the loss: refuse here, naming what happened
            self._refuse("disconnected", (self._loss_of(link),))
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
        v, clipped_v, clipped_a = limit_twist(v.tolist(), self._last_v, self._vmax, self._dv_max)
        if clipped_v:
            self.counters["clipped_velocity"] += 1
        if clipped_a:
            # one control period's worth of change per command, whatever the loop's lateness: a
            # late loop then accelerates more slowly, never faster (and speedL ramps at this
            # command's own step, safety.speedl_ramp: two writes between two of the robot's
            # ticks are spread over two ticks)
            self.counters["clipped_acceleration"] += 1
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
            self._last_kick_ns = 0
            if st.command == "speedl":
                a = speedl_ramp(v, self._last_v, self._period_ns * 1e-9, *self._ramp_limits,
                                st.speedl_acceleration)
                ok = link.control.speedL(v, a, st.speedl_time)
            else:
                ok = self._servo(link, np.array(v), now)
        except (RuntimeError, ValueError) as exc:
            if isinstance(exc, RuntimeError):
                # ur-rtde raises from a realtime command only when its connection failed under
                # it ("End of file"; or its own reconnect inside the call failed: "Timeout
                # connecting to UR dashboard server"; a refused command returns False).  It may
                # then go on reconnecting by itself (rtde_process.py) and even report itself
                # connected, and a halt's speedStop on it waited 10 s for a reply that never
                # came (measured: vsd soak --faults dropped_connection,emulator_killed, every
                # run).  End that child now: the supervisor reconnects with fresh objects.
                link.abandon()
            if not link.connected():  # lost during the call: say so, ur-rtde's text as detail
                # (in-process, ur-rtde may also have tried its own reconnect inside the call)
                self._refuse("disconnected", (f"{self._loss_of(link)} (the command: {exc})",))
            raise HardwareError(f"ur: {st.command}: {exc}") from None
        finally:
            self._cmd_lock.release()
        if not ok:
            mode, faults = self._status(self._link)
            self._refuse(mode if mode != "running" else "program_stopped",
                         faults or (f"{st.command} refused by the control script",))
        self._last_v = v
        if self._last_cmd_ns and not self._halted:
            gap_ms = (now - self._last_cmd_ns) * 1e-6
            if gap_ms > self.timing.get("command_gap_ms", 0.0):
                self.timing["command_gap_ms"] = round(gap_ms, 2)
        self._last_cmd_ns = now
        self.counters["commands"] += 1

    def _servo(self, link: Link, v: np.ndarray, now_ns: int) -> bool:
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
        self._last_cmd_ns = 0  # a pause, not a command gap
        if self._link is None:
            return
        if wait is None:
            wait = not on_fifo_thread()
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
        st = self.settings
        deadline = time.monotonic() + (timeout_s if timeout_s is not None else st.reenable_timeout_s)
        link = self._link
        if link is None and st.reconnect:
            # still reconnecting (a restarted controller found within the backoff, up to
            # backoff_max_s): ask the supervisor to try now and wait for it within the timeout
            self._retry_now.set()
            while (link := self._link) is None and time.monotonic() < deadline and self._open:
                time.sleep(0.01)
        if link is None:
            raise HardwareError(f"ur: {st.host} is not connected (reconnecting)")
        r, c = link.receive, link.control
        try:
            release_safety_stop(r, st.host, deadline)
            with self._cmd_lock:
                if not c.isProgramRunning():
                    if not c.reuploadScript():
                        raise HardwareError("ur: re-uploading the control script failed")
                wait_until(c.isProgramRunning, deadline, "control script running")
                self._watchdog_armed = False  # a new script: armed again before the next motion
            # The receive stream is a separate RTDE connection and may lag the control one by a
            # package: clear the latch only once the state the control loop reads says running,
            # or the daemon would see a stale "program stopped" right after this returns.
            wait_until(lambda: mode_from_status(True, *link.status_codes(), None)[0] == "running",
                       deadline, "the robot state to report running")
        except RuntimeError as exc:
            raise HardwareError(f"ur: reenable: {exc}") from None
        self._latch = None
        self._last_v = [0.0] * 6
        self._servo_target = None
        self._halted = True
        self._event("reenabled", "the arm accepts motion again", logging.INFO)
