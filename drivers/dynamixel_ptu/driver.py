"""The pan-tilt RobotDriver: two Dynamixel X-series servos [pan, tilt] (Protocol 2.0).

``open()``: opens and locks the adapter, finds the servos (:mod:`.bringup`), configures them,
reads their limits.  Every cycle: ``read_state`` is one sync read of the cyclic block (motion,
health, Hardware Error Status, Bus Watchdog; :mod:`.protocol`), ``write_command`` one sync
write of Goal Velocity (104).  The first motion command arms the Bus Watchdog (the hardware
dead-man).

Faults, and what ends them:
  * a hardware error (Alert / register 70): mode "fault", events; ``reenable()`` reboots and
    reconfigures (``auto_reboot`` does it on the spot, at most ``max_reboots`` times);
  * a tripped Bus Watchdog (the host was silent too long -- also between a read and a write,
    where no reply tells): seen in the next cycle's read, a "watchdog" event, goal 0 to both,
    mode "fault"; ``reenable()`` clears it safely (torque off, watchdog 0, goal 0, torque on) and
    the next command re-arms it (like the UR's RTDE watchdog: motion again only after enable);
  * a servo that stops answering: lost replies are bridged with the last state for at most
    ``missed_reads`` reads and ``silent_after_ms`` since the first miss (no retry inside a cycle
    once one is missing), then a "servo_silent" event, goal 0 to both and a Timeout naming the
    servo, then (while it stays silent) states in mode "fault" with the reason in ``faults``
    and no commands taken; the daemon holds the fault until ``enable``.  The silent servo itself is stopped by that goal if it still hears, else
    by its armed Bus Watchdog;
  * the bus lost (any OS-level I/O error of the port): one "bus_lost" event; the call that met
    it raises :class:`~.link.BusLost` (a HardwareError, one line), then ``read_state`` reports
    mode "disconnected" with the reason in ``faults`` and ``write_command`` raises BusLost;
    ``halt`` and ``close`` never raise.  With ``reconnect = true`` a thread reopens the port with backoff
    ``reconnect_backoff_s`` [min, max] and brings the servos to rest ("reconnected" event);
    motion needs an explicit ``reenable()`` then (mode "fault" until it; a ``reenable()`` during
    the backoff tries to reopen at once and waits up to REENABLE_RECONNECT_WAIT_S).  With ``reconnect =
    false`` the fault is terminal (``fault_is_terminal``; ``BusLost.terminal``): ``read_state``
    keeps raising.
``close()`` leaves the unit at rest whatever its state (goal 0 before the watchdog is cleared,
torque off first when it had tripped), with torque off unless ``torque_off_on_close = false``.

Joint conventions: q = direction * (present_position - 2048) * 2 pi / 4096 - zero_offset (rad),
per joint [pan, tilt]; kinematics in :mod:`vsd.geometry.ptu`.
"""

from __future__ import annotations

import functools
import math
import os
import socket
import threading
import time
from dataclasses import replace

import numpy as np

from vsd.drivers import dynamixel_control_table as ct
from vsd.drivers.dynamixel_ptu import bringup, link, safety
from vsd.drivers.dynamixel_ptu.link import BusLost
from vsd.drivers.dynamixel_ptu.protocol import Bus, Cyclic
from vsd.drivers.dynamixel_ptu.settings import PTUSettings, parse_settings
from vsd.errors import ConfigError, HardwareError, SafetyStop, Timeout
from vsd.geometry import ptu as kin
from vsd.interfaces import RobotCommand, RobotInfo, RobotState

JOINTS = ("pan", "tilt")
TEMPERATURE_WARNING_C = 5
#: reenable() while the bus is lost: try to reopen it now and wait this long for it
REENABLE_RECONNECT_WAIT_S = 3.0
_EVENT_LIMIT = 256
#: open(): the first cyclic read is retried for this long (a start under load: the emulator or a
#: busy adapter can miss several replies in a row) ...
STARTUP_READ_WINDOW_S = 0.5
#: ... at most this many times, STARTUP_READ_GAP_S apart
STARTUP_READ_ATTEMPTS = 10
STARTUP_READ_GAP_S = 0.02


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


def _emulator_alive(port: str) -> bool:
    """An emulator answers behind ``port``.  A killed one leaves its symlink, pointing at a pty
    number the system may have handed to someone else since: never open that."""
    if not os.path.exists(port):
        return False
    if not os.path.islink(port):
        return True  # a real adapter
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        try:
            s.connect(port + ".ctl")
        except OSError:
            return False
    return True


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
        self._lock = threading.RLock()  # the bus has one owner at a time
        self.bus: Bus | None = None
        self._open = False
        self._lost: BusLost | None = None  # the bus is gone (bus is None meanwhile)
        self._relink: str | None = None  # the bus was lost: motion needs reenable()
        self._reconnector: link.Reconnector | None = None
        self._emulator = None
        self._events: list[dict] = []
        self._events_lock = threading.Lock()
        self._faults: dict[int, list[str]] = {}  # hardware errors (reenable reboots these)
        #: faults that need reenable() but no reboot (a tripped Bus Watchdog)
        self._held: dict[int, str] = {}
        self._silent_error: str | None = None  # raised by read_state while a servo stays silent
        self._first_miss_ns = 0
        self._last_state: RobotState | None = None
        self._vel_limit_units = [1023, 1023]
        self._reboots = 0
        self._armed: set[int] = set()
        self._recovering = False
        self._stale_handed_out = False
        self._state_gen = 0
        self._missed = 0
        self._residual = [0.0, 0.0]
        self._temperature_limit_c = [80, 80]
        self._hot: set[int] = set()
        #: latest [pan, tilt] supply voltage (V) and temperature (deg C), read every cycle
        self.health = {"input_voltage_v": [float("nan")] * 2, "temperature_c": [float("nan")] * 2}
        self.counters = {"cycles": 0, "rx_timeouts": 0, "rx_corrupt": 0, "retries": 0, "stuffed_tx": 0,
                         "stale_replies": 0, "hardware_errors": 0, "watchdog_trips": 0, "reboots": 0,
                         "limit_clamps": 0, "missed_reads": 0, "disconnects": 0, "reconnects": 0}

    @classmethod
    def from_config(cls, options: dict, context) -> "DynamixelPTU":
        cfg = getattr(context, "config", None)
        rate = cfg.robot.rate_hz if cfg is not None else 200.0
        limits = cfg.robot.limits if cfg is not None else None
        return cls(parse_settings(options, context.section, rate, limits), context.clock_ns)

    # ------------------------------------------------------------------ events and faults
    def _event(self, kind: str, message: str, dxl_id: int | None = None, **extra) -> None:
        ev = {"event": kind, "reason": message, "stamp_ns": self._clock_ns(), "driver": "dynamixel-ptu", **extra}
        if dxl_id is not None:
            ev["id"] = dxl_id
            ev["joint"] = self._joint(dxl_id)
        with self._events_lock:
            self._events.append(ev)
            del self._events[:-_EVENT_LIMIT]

    def pop_events(self) -> list[dict]:
        """Events since the last call (hardware errors, watchdog trips, bus lost and back,
        recoveries), oldest first."""
        with self._events_lock:  # not the bus lock: the caller (telemetry) must never wait for the bus
            ev, self._events = self._events, []
        return ev

    def _record_hardware_error(self, dxl_id: int, names: list[str]) -> None:
        if not names or dxl_id in self._faults:
            return
        self._faults[dxl_id] = names
        self.counters["hardware_errors"] += 1
        for name in names:
            self._event("hardware_error", f"{self._joint(dxl_id)} (ID {dxl_id}): {name}", dxl_id)

    def _on_alert(self, bus: Bus, dxl_id: int) -> None:
        """A reply carried the Alert bit: read Hardware Error Status to know which."""
        if dxl_id not in self._faults:
            self._record_hardware_error(dxl_id, safety.hardware_error(bus, dxl_id))

    @property
    def faults(self) -> tuple[str, ...]:
        if self._lost is not None:
            return (str(self._lost),)
        out = tuple(f"{self._joint(i)} (ID {i}): {n}" for i, names in sorted(self._faults.items()) for n in names)
        out += tuple(f"{self._joint(i)} (ID {i}): {r}" for i, r in sorted(self._held.items()))
        if self._relink:
            out += (f"{self._relink}; the bus is back: call reenable()",)
        if self._silent_error:
            out += (self._silent_error.removeprefix("dynamixel: "),)
        return out

    @property
    def fault_is_terminal(self) -> bool:
        """True when the current fault cannot end in this run (the bus lost, reconnect = false)."""
        lost = self._lost
        return lost is not None and lost.terminal

    def _mode(self) -> str:
        if not self._open or self._lost is not None:
            return "disconnected"
        return "fault" if self._faults or self._held or self._relink or self._silent_error else "running"

    # ------------------------------------------------------------------ the bus lost and back
    def _new_bus(self, port: link.PortHandler) -> Bus:
        bus = Bus(port, self.settings.port, self.settings.retries, self.settings.latency_timer_ms,
                  {i: self._joint(i) for i in self.settings.ids}, self.counters)
        bus.on_alert = functools.partial(self._on_alert, bus)
        return bus

    def _on_bus_lost(self, exc: BusLost) -> BusLost:
        """Called with the lock held: report once, drop the port, start reconnecting."""
        if self._lost is None:
            st = self.settings
            self._lost = BusLost(str(exc), terminal=not st.reconnect)
            self._relink = f"bus lost earlier ({exc})"
            then = ("reconnecting with backoff; motion needs reenable() once it is back" if st.reconnect
                    else "reconnect = false: the fault is terminal")
            # stamped at detection, before closing the dead port (its close may block)
            self._event("bus_lost", f"{exc}; {then}", terminal=not st.reconnect)
            if self.bus is not None:
                link.close_quietly(self.bus.port)
            self.bus = None
            self._armed.clear()
            self.counters["disconnects"] += 1
            if st.reconnect and self._reconnector is None:
                self._reconnector = link.Reconnector(self._reconnect_attempt, self._reconnect_failed,
                                                     st.backoff_min_s, st.backoff_max_s)
        return self._lost

    def _reconnect_failed(self, exc: HardwareError, wait_s: float) -> None:
        self._event("reconnect_failed", f"{exc}; next try in {wait_s:.2g} s")

    def _reconnect_attempt(self) -> None:
        """In the reconnect thread: reopen, find the servos, bring them to rest; then hand the bus
        over (the control thread does not touch the bus while it is lost)."""
        st = self.settings
        port = link.open_port(st.port, st.latency_timer_ms)
        bus = self._new_bus(port)
        try:
            bringup.find_servos(bus, st, self._event)
            for dxl_id in st.ids:
                safety.rest(bus, dxl_id, keep_torque=True)
                bringup.ensure_cyclic_block(bus, dxl_id)
        except BaseException:
            link.close_quietly(port)
            raise
        with self._lock:
            rc = self._reconnector
            if not self._open or rc is None or rc.stopping:
                link.close_quietly(port)
                return
            self.bus, self._lost, self._reconnector = bus, None, None
            self._missed = 0
            self.counters["reconnects"] += 1
        self._event("reconnected", f"{st.port}: both servos answer and are at rest; motion needs an "
                                   "explicit reenable()")

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        with self._lock:
            if self._open:
                return
            st = self.settings
            if st.emulator is not None and not _emulator_alive(st.port):
                self._start_emulator()
            try:
                port = link.open_port(st.port, st.latency_timer_ms)
            except HardwareError:
                self._stop_emulator()
                raise
            self.bus, self._lost, self._relink = self._new_bus(port), None, None
            self._missed, self._residual = 0, [0.0, 0.0]
            self._open = True
            try:
                bringup.find_servos(self.bus, st, self._event)
                for dxl_id in st.ids:
                    bringup.configure(self.bus, st, dxl_id, self._event, first=True)
                    self._armed.discard(dxl_id)
                    self._faults.pop(dxl_id, None)
                self._held.clear()
                self._silent_error = None
                self._apply_limits()
                self._last_state = None
                self._last_state = self._first_state()
            except BaseException:
                self._open = False
                self._close_port()
                raise

    def _first_state(self) -> RobotState:
        """The first cyclic read of open(), retried for up to STARTUP_READ_WINDOW_S and
        STARTUP_READ_ATTEMPTS tries (issue 10: one start under load failed on a single
        'sync read: no reply'); the last error if none succeeds."""
        deadline = time.monotonic() + STARTUP_READ_WINDOW_S
        for attempt in range(STARTUP_READ_ATTEMPTS):
            try:
                state = self._read_state_locked()
                self._missed = 0
                return state
            except BusLost:
                raise
            except HardwareError:
                if attempt + 1 == STARTUP_READ_ATTEMPTS or time.monotonic() + STARTUP_READ_GAP_S > deadline:
                    raise
                time.sleep(STARTUP_READ_GAP_S)
        raise AssertionError("unreachable")

    def _apply_limits(self) -> None:
        vel_units, temp_c, vmax, plim = bringup.read_limits(self.bus, self.settings, self._event)
        self._vel_limit_units, self._temperature_limit_c = vel_units, temp_c
        self.info = replace(self.info, max_velocity=vmax, joint_position_limits_rad=plim)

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

    def reenable(self) -> None:
        """Recover: after the bus came back, reconfigure everything; else reboot every servo with
        a hardware error, re-arm a tripped Bus Watchdog, reconfigure, torque on.  Raises
        HardwareError if the bus is still lost (after trying to reopen it for up to
        REENABLE_RECONNECT_WAIT_S) or an error persists after the reboot."""
        self._await_reconnect()
        with self._lock:
            if not self._open:
                raise HardwareError("dynamixel: reenable() before open()")
            if self._lost is not None:
                raise BusLost(f"{self._lost}; {'not reconnected yet' if self.settings.reconnect else 'reconnect = false'}",
                              self._lost.terminal)
            self._recovering = True
            try:
                if self._relink:
                    self._reconfigure_after_relink()
                else:
                    self._recover_servos()
            except BusLost as exc:
                raise self._on_bus_lost(exc) from None
            finally:
                self._recovering = False
        if self._stale_handed_out:
            # another thread (the control loop) got "recovering" states meanwhile: return once it
            # has read a fresh state, so that no stale fault state can reach it after we return
            gen, deadline = self._state_gen, time.monotonic() + 0.2
            while self._state_gen == gen and time.monotonic() < deadline:
                time.sleep(0.001)
            self._stale_handed_out = False

    def _await_reconnect(self) -> None:
        """The bus lost and reconnecting: try now instead of at the next backoff step, and wait
        for the hand-over (without the lock, which the hand-over takes)."""
        rc = self._reconnector
        if self._lost is None or rc is None:
            return
        rc.poke()
        deadline = time.monotonic() + REENABLE_RECONNECT_WAIT_S
        while self._lost is not None and self._open and time.monotonic() < deadline:
            time.sleep(0.01)

    def _reconfigure_after_relink(self) -> None:
        st = self.settings
        for dxl_id in st.ids:
            bringup.configure(self.bus, st, dxl_id, self._event, first=True)
        self._apply_limits()
        self._faults.clear()
        self._held.clear()
        self._silent_error = None
        self._armed.clear()
        self._residual = [0.0, 0.0]
        self._relink = None
        self._event("recovered", "the bus is back: servos reconfigured")

    def _recover_servos(self) -> None:
        bus, st = self.bus, self.settings
        faulted = [i for i in st.ids if safety.hardware_error(bus, i)]
        # bring the healthy servos to rest with their watchdog off first: the reboots below keep
        # the bus busy for longer than its period (the next command re-arms it)
        for dxl_id in st.ids:
            if dxl_id not in faulted:
                safety.rest(bus, dxl_id, keep_torque=True)
                self._armed.discard(dxl_id)
        for dxl_id in faulted:
            self.counters["reboots"] += 1
            safety.reboot(bus, dxl_id)
            bringup.configure(bus, st, dxl_id, self._event)
            self._armed.discard(dxl_id)
        for dxl_id in st.ids:
            if dxl_id not in faulted:
                # keep torque where it is on (a tilt axis must not drop the camera)
                if bus.read(dxl_id, ct.ADDR_TORQUE_ENABLE, 1, "Torque Enable") != 1:
                    bus.write(dxl_id, ct.ADDR_TORQUE_ENABLE, 1, 1, "Torque Enable")
        self._faults.clear()
        self._held.clear()
        self._silent_error = None
        self._missed = 0
        self._residual = [0.0, 0.0]
        names = ", ".join(f"{self._joint(i)} (ID {i})" for i in faulted)
        self._event("recovered", f"rebooted {names} and reconfigured" if faulted else "reconfigured")

    def close(self) -> None:
        """At rest whatever the state (see the module doc), port closed.  Never raises."""
        rc, self._reconnector = self._reconnector, None
        if rc is not None:
            rc.stop()  # outside the lock: its hand-over takes the lock
        with self._lock:
            self._open = False
            bus = self.bus
            if bus is not None:
                try:
                    bus.sync_write(ct.ADDR_GOAL_VELOCITY, 4, [(i, 0) for i in self.settings.ids], "Goal Velocity")
                except HardwareError:
                    pass
                for dxl_id in self.settings.ids:
                    try:
                        safety.rest(bus, dxl_id, keep_torque=not self.settings.torque_off_on_close)
                    except BusLost:
                        break
                    except HardwareError:
                        pass  # closing: a silent servo must not keep the port open
            self._close_port()

    def _close_port(self) -> None:
        if self.bus is not None:
            link.close_quietly(self.bus.port)
        self.bus = None
        self._armed.clear()
        self._stop_emulator()

    # ------------------------------------------------------------------ cycle
    def read_state(self, timeout_s: float = 0.05) -> RobotState:
        """One sync read of the cyclic block -> RobotState.  Raises Timeout/HardwareError after
        ``missed_reads`` failed reads in a row.  The bus lost: BusLost when it happens (and on
        every call if terminal), then, while reconnecting, a "disconnected" state (last pose,
        at rest, the reason in ``faults``)."""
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
            if not self._open:
                raise HardwareError("dynamixel: read_state before open()")
            if self._lost is not None:
                if self._lost.terminal:
                    raise self._lost
                return self._disconnected_state()
            try:
                return self._read_state_locked()
            except BusLost as exc:
                raise self._on_bus_lost(exc) from None
        finally:
            self._lock.release()

    def _silent_state(self) -> RobotState:
        """While a servo stays silent (after the one Timeout): the last pose, at rest, mode
        "fault", the reason in ``faults`` (the daemon's loop keeps stepping and shows the mode)."""
        return replace(self._last_state, stamp_ns=self._clock_ns(), dq=np.zeros(2), v_b=np.zeros(6),
                       mode="fault", faults=self.faults)

    def _disconnected_state(self) -> RobotState:
        s = self._last_state
        if s is None:
            q = np.zeros(2)
            s = RobotState(stamp_ns=0, q=q, dq=q, b_T_e=kin.forward(q, self.settings.geometry), v_b=np.zeros(6))
        return replace(s, stamp_ns=self._clock_ns(), dq=np.zeros(2), v_b=np.zeros(6), mode="disconnected",
                       faults=self.faults)

    def _read_state_locked(self) -> RobotState:
        st = self.settings
        t0 = self._clock_ns()
        try:
            # once a reply is missing, no retry inside the cycle: each read then costs one reply
            # timeout at most, and the time since the first miss decides (silent_after_ms)
            data = self.bus.read_cyclic(st.ids, retry=self._missed == 0)
        except BusLost:
            raise
        except HardwareError as exc:
            if self._last_state is None:
                raise  # open(): no state to bridge with (open retries)
            if self._missed == 0:
                self._first_miss_ns = t0
            self._missed += 1
            self.counters["missed_reads"] += 1
            if self._silent_error is not None:
                return self._silent_state()  # raised once; now a state the daemon shows as fault
            silent_ns = self._clock_ns() - self._first_miss_ns
            # a lost or damaged reply: the last state (with its own, older stamp) for up to
            # missed_reads cycles in a row and silent_after_ms, then a fault; the commands keep
            # flowing meanwhile and the Bus Watchdog stays the dead-man
            if self._missed <= st.missed_reads and silent_ns < st.silent_after_ms * 1e6:
                return self._last_state
            raise self._servo_silent(exc, silent_ns) from None
        self._missed = 0
        self._silent_error = None
        t1 = self._clock_ns()
        for j, dxl_id in enumerate(st.ids):
            self._note_health(j, dxl_id, data[dxl_id])
            if data[dxl_id].hardware_error:
                self._record_hardware_error(dxl_id, ct.decode_hardware_error(data[dxl_id].hardware_error))
        # a faulted servo's trip is cleared by its reboot in reenable(), not reported every cycle
        tripped = [i for i in st.ids if data[i].bus_watchdog == -1 and i not in self._faults and i not in self._held]
        if tripped:
            self._watchdog_tripped(tripped)
        if self._faults and st.auto_reboot and self._reboots < st.max_reboots:
            self._reboots += 1
            self._event("recovering", f"auto reboot {self._reboots}/{st.max_reboots}")
            self.reenable()
        q = np.array([bringup.units_to_q(st, j, data[i].position) for j, i in enumerate(st.ids)])
        dq = np.array([st.directions[j] * data[i].velocity * ct.VELOCITY_UNIT_RAD_S for j, i in enumerate(st.ids)])
        self.counters["cycles"] += 1
        self._state_gen += 1
        state = RobotState(stamp_ns=(t0 + t1) // 2, q=q, dq=dq, b_T_e=kin.forward(q, st.geometry),
                           v_b=kin.base_twist(q, dq, st.geometry), mode=self._mode(), faults=self.faults)
        self._last_state = state
        return state

    def _note_health(self, j: int, dxl_id: int, c: Cyclic) -> None:
        """Supply voltage and temperature; a warning event when a servo gets within
        TEMPERATURE_WARNING_C of its Temperature Limit (it shuts down there)."""
        self.health["input_voltage_v"][j] = c.input_voltage_v
        self.health["temperature_c"][j] = float(c.temperature_c)
        limit = self._temperature_limit_c[j]
        hot = c.temperature_c >= limit - TEMPERATURE_WARNING_C
        if hot and dxl_id not in self._hot:
            self._event("warning", f"{self._joint(dxl_id)} (ID {dxl_id}) at {c.temperature_c} C, limit "
                                   f"{limit} C: it will shut down there", dxl_id)
            self._hot.add(dxl_id)
        elif not hot:
            self._hot.discard(dxl_id)

    def _halt_all(self) -> None:
        """Goal Velocity 0 to both servos (one sync write, no reply).  A tripped servo refuses
        it silently (it is stopped already); BusLost propagates."""
        try:
            self.bus.sync_write(ct.ADDR_GOAL_VELOCITY, 4, [(i, 0) for i in self.settings.ids], "Goal Velocity")
        except BusLost:
            raise
        except HardwareError:
            pass  # a short write: the Bus Watchdog is the backstop

    def _watchdog_tripped(self, tripped: list[int]) -> None:
        """The servos stopped by themselves: the host was silent for longer than the watchdog
        period at some point since the last cycle (also between a read and a write, where the
        refused sync write gets no reply).  A fault, like the UR's RTDE watchdog: goal 0 to
        both, mode "fault", motion again only after reenable() (which clears and re-arms)."""
        st = self.settings
        self.counters["watchdog_trips"] += 1
        names = ", ".join(f"{self._joint(i)} (ID {i})" for i in tripped)
        for dxl_id in tripped:
            self._held[dxl_id] = f"Bus Watchdog tripped (no packet for {st.bus_watchdog_ms} ms)"
            self._armed.discard(dxl_id)
        self._residual = [0.0, 0.0]
        self._halt_all()
        self._event("watchdog", f"bus watchdog tripped on {names}: no packet for {st.bus_watchdog_ms} ms "
                                "(the host stalled), the servos stopped; fault: motion again after reenable()")

    def _servo_silent(self, exc: HardwareError, silent_ns: int) -> Timeout:
        """Lost replies beyond the bridge: declare the servo silent (event, mode "fault" until
        reenable()), goal 0 to both, and return the Timeout to raise (one line)."""
        st = self.settings
        dxl_id = self.bus.failed_id if self.bus.failed_id in st.ids else st.ids[0]
        name = f"{self._joint(dxl_id)} (ID {dxl_id})"
        self._halt_all()
        # it hears the goal 0 or nothing at all; then its watchdog (armed with the first command)
        # stops it within the period
        if dxl_id in self._armed and st.bus_watchdog_ms:
            stop = f"its Bus Watchdog stops it within {st.bus_watchdog_ms} ms if it hears nothing"
        else:
            stop = "its goal was 0 (no command since the last enable)" if dxl_id not in self._armed \
                else "bus_watchdog_ms = 0: nothing stops it if it hears nothing"
        reason = str(exc).removeprefix("dynamixel: ")
        msg = (f"dynamixel: {name} silent: no good reply for {silent_ns / 1e6:.0f} ms "
               f"({self._missed} reads; last: {reason}); goal 0 sent to both, {stop}; call reenable()")
        self._silent_error = msg
        self._residual = [0.0, 0.0]
        self._event("servo_silent", msg, dxl_id, silent_ms=round(silent_ns / 1e6, 1), reads=self._missed)
        return Timeout(msg)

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
            if not self._open:
                raise HardwareError("dynamixel: write_command before open()")
            if self._lost is not None:
                raise self._lost
            mode = self._mode()
            if mode == "fault":
                raise HardwareError(f"dynamixel: {'; '.join(self.faults)}; call reenable()")
            if mode != "running":
                raise SafetyStop(f"dynamixel: {mode}")
            try:
                self._send_velocity(v)
            except BusLost as exc:
                raise self._on_bus_lost(exc) from None
        finally:
            self._lock.release()

    def _send_velocity(self, v: np.ndarray) -> None:
        st = self.settings
        if len(self._armed) != 2:
            # armed with the first command, not at open: between open and the first command the
            # goal is 0 (nothing to guard), and a daemon's start-up would otherwise trip it
            for dxl_id in st.ids:
                if st.bus_watchdog_ms and dxl_id not in self._armed:
                    safety.arm_watchdog(self.bus, dxl_id, st.bus_watchdog_ms)
                self._armed.add(dxl_id)
        v = self._limit(v)
        units = []
        for j in range(2):
            x = st.directions[j] * v[j] / ct.VELOCITY_UNIT_RAD_S
            if st.velocity_dither:
                u, self._residual[j] = dither(x, self._residual[j])
            else:
                u = int(round(x))
            lim = self._vel_limit_units[j]
            units.append(max(-lim, min(lim, u)))
        self.bus.sync_write(ct.ADDR_GOAL_VELOCITY, 4, list(zip(st.ids, units)), "Goal Velocity")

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
        """Goal Velocity 0 on both servos (one sync write).  Never raises; a lost bus is
        reported (the servos' Bus Watchdog stops them)."""
        try:
            if not self._lock.acquire(timeout=0.05):
                return  # reenable() owns the bus: torque is off there, nothing moves
            try:
                if self.bus is not None and self._lost is None:
                    self.bus.sync_write(ct.ADDR_GOAL_VELOCITY, 4, [(i, 0) for i in self.settings.ids],
                                        "Goal Velocity")
            except BusLost as exc:
                self._on_bus_lost(exc)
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
