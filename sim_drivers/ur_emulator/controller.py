"""The emulated UR controller: robot/safety/program state, registers, watchdog, faults.

One :class:`Controller` is shared by the RTDE, dashboard, script-port and fault-control
servers; every access holds ``lock``.  ``tick()`` is one control cycle (2 ms on e-Series,
8 ms on CB3): the control script runs one iteration, the watchdog is checked, the arm model
steps.  Output values for RTDE recipes come from ``output_getter(name)``.

Enumerations follow UR (ur-rtde-notes.md section 3): robot_mode 3 POWER_OFF, 5 IDLE,
7 RUNNING; safety_mode 1 NORMAL, 3 PROTECTIVE_STOP, 6/7 SYSTEM/ROBOT_EMERGENCY_STOP;
runtime_state 1 STOPPED, 2 PLAYING, 4 PAUSED.
"""

from __future__ import annotations

import collections
import math
import re
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np

from .arm import ArmModel, JointLimit
from .kinematics import URModel
from .script import ControlScript

ROBOT_MODE = {"NO_CONTROLLER": -1, "DISCONNECTED": 0, "CONFIRM_SAFETY": 1, "BOOTING": 2,
              "POWER_OFF": 3, "POWER_ON": 4, "IDLE": 5, "BACKDRIVE": 6, "RUNNING": 7}
ROBOT_MODE_NAME = {v: k for k, v in ROBOT_MODE.items()}
SAFETY_NORMAL, SAFETY_PROTECTIVE, SAFETY_SYSTEM_ESTOP, SAFETY_ROBOT_ESTOP = 1, 3, 6, 7
SAFETY_MODE_NAME = {1: "NORMAL", 2: "REDUCED", 3: "PROTECTIVE_STOP", 4: "RECOVERY",
                    5: "SAFEGUARD_STOP", 6: "SYSTEM_EMERGENCY_STOP", 7: "ROBOT_EMERGENCY_STOP",
                    8: "VIOLATION", 9: "FAULT"}
RUNTIME_STOPPED, RUNTIME_PLAYING, RUNTIME_PAUSED = 1, 2, 4
RUNTIME_NAME = {0: "STOPPING", 1: "STOPPED", 2: "PLAYING", 3: "PAUSING", 4: "PAUSED", 5: "RESUMING"}

JOINT_RUNNING, JOINT_IDLE, JOINT_POWER_OFF = 253, 255, 239

#: joint decelerations (rad/s^2) of the safety stops: protective (stop category 2, on the path)
#: and emergency (category 1, then power off)
PROTECTIVE_STOP_DECEL = 15.0
EMERGENCY_STOP_DECEL = 40.0
PROGRAM_STOP_DECEL = 10.0


@dataclass(frozen=True)
class ControllerVersion:
    major: int
    minor: int
    bugfix: int
    build: int

    @property
    def e_series(self) -> bool:
        return self.major >= 5

    @property
    def polyscope(self) -> str:
        return f"{self.major}.{self.minor}.{self.bugfix}.{self.build}"


VERSIONS = {"5.11": ControllerVersion(5, 11, 1, 108318), "3.15": ControllerVersion(3, 15, 7, 106331)}


class Controller:
    def __init__(self, model: URModel, version: ControllerVersion, q0: np.ndarray,
                 flange_T_tcp: np.ndarray | None = None, unlock_delay_s: float = 5.0,
                 echo_registers: bool = True, serial_number: str = "20235500001",
                 start_delay_cycles: int = 4):
        self.lock = threading.RLock()
        self.model = model
        self.version = version
        self.rate_hz = 500.0 if version.e_series else 125.0
        self.dt = 1.0 / self.rate_hz
        self.arm = ArmModel(model, q0, flange_T_tcp)
        self.q0 = np.array(q0, dtype=float)  # the start pose, for reset()
        self.unlock_delay_s = unlock_delay_s
        self.echo_registers = echo_registers
        self.serial_number = serial_number
        self.start_delay_cycles = start_delay_cycles
        self.t0_ns = time.monotonic_ns()
        self.ticks = 0
        self.in_int = [0] * 48
        self.in_double = [0.0] * 48
        self.in_bits = [False] * 128
        self.in_misc: dict[str, object] = {}
        self.out_int = [0] * 48
        self.out_double = [0.0] * 48
        self.out_bits = [False] * 128
        self.robot_mode = ROBOT_MODE["RUNNING"]
        self.safety_mode = SAFETY_NORMAL
        self.runtime_state = RUNTIME_STOPPED
        self.program_name = "<none>"
        self.script: ControlScript | None = None
        self._pending_script: tuple[int, int] | None = None  # (start tick, register offset)
        self.watchdog_hz: float | None = None
        self.watchdog_register = 0
        self.last_write_ns = {0: time.monotonic_ns(), 24: time.monotonic_ns()}
        self.protective_stop_ns: int | None = None
        self.estop_engaged = False
        self.events: collections.deque = collections.deque(maxlen=200)
        # input packages: sequence, receive time; the script logs when it first acts on one
        self.in_seq = 0
        self.in_recv_ns = 0
        self._applied_seq = -1
        self.apply_log: collections.deque = collections.deque(maxlen=20000)
        self.speed_target_changes = 0
        self._last_speed_target = None
        self.exec_time_s = 0.0
        self.stats = {"ticks": 0, "late_ticks": 0, "input_packages": 0, "watchdog_trips": 0,
                      "watchdog_deferred": 0, "max_tick_late_ms": 0.0,
                      "max_input_gap_ms": 0.0, "max_input_read_gap_ms": 0.0}
        # Set by the emulator: bytes the clients sent that this process has not read yet, and
        # how late the tick thread woke for this cycle.  The watchdog judges the clients by
        # when their packages arrived (kernel receive stamps), so an emulator starved of CPU on
        # a shared machine does not blame the client for its own delay.
        self.unread_input_bytes = lambda: 0
        self.tick_late_ns = 0
        self._watchdog_armed_ns = 0
        self._last_read_ns = 0
        # the arm's motion on the controller's own clock, one row per tick (fault port
        # ``motion_log``): (monotonic_ns, timestamp_s, motion, qd, tcp_speed); 20 s at 500 Hz
        self.motion_log: collections.deque = collections.deque(maxlen=10000)
        self._update_vectors()

    # -- events -------------------------------------------------------------------------
    def event(self, text: str) -> None:
        t = (time.monotonic_ns() - self.t0_ns) * 1e-9
        self.events.append({"t": round(t, 4), "event": text})
        print(f"ur-emulator [{t:9.3f}] {text}", file=sys.stderr, flush=True)

    @property
    def timestamp(self) -> float:
        return self.ticks * self.dt

    # -- inputs (from RTDE clients) ----------------------------------------------------
    def write_inputs(self, fields: list[tuple], values: tuple, recv_ns: int, read_ns: int | None = None) -> None:
        """Apply one input data package: ``fields`` (name, register kind or None, index, count)
        per recipe entry, ``values`` flattened in recipe order.  ``recv_ns``: when it arrived
        (the kernel's receive stamp, CLOCK_MONOTONIC), ``read_ns``: when this process read it."""
        read_ns = recv_ns if read_ns is None else read_ns
        with self.lock:
            i = 0
            for name, kind, idx, n in fields:
                if kind == "int":
                    self.in_int[idx] = int(values[i])
                    if idx in self.last_write_ns:
                        if idx == self.watchdog_register and self.watchdog_hz is not None:
                            st = self.stats
                            st["max_input_gap_ms"] = max(st["max_input_gap_ms"],
                                                         (recv_ns - self.last_write_ns[idx]) * 1e-6)
                            st["max_input_read_gap_ms"] = max(st["max_input_read_gap_ms"],
                                                              (read_ns - self._last_read_ns) * 1e-6)
                            self._last_read_ns = read_ns
                        self.last_write_ns[idx] = max(self.last_write_ns[idx], recv_ns)
                elif kind == "double":
                    self.in_double[idx] = float(values[i])
                elif kind == "bit":
                    self.in_bits[idx] = bool(values[i])
                else:
                    self.in_misc[name] = values[i] if n == 1 else tuple(values[i:i + n])
                i += n
            self.in_seq += 1
            self.in_recv_ns = recv_ns
            self.stats["input_packages"] += 1

    def log_apply(self, cmd: int) -> None:
        """Called by the script when it acts on a command: logs the first cycle per package."""
        if self._applied_seq != self.in_seq:
            self._applied_seq = self.in_seq
            self.apply_log.append((self.in_recv_ns, time.monotonic_ns(), cmd, self.in_double[0]))

    def note_speed_target(self, xd: np.ndarray) -> None:
        key = tuple(xd)
        if key != self._last_speed_target:
            self._last_speed_target = key
            self.speed_target_changes += 1
            if self.echo_registers:
                self.out_int[12] = self.speed_target_changes & 0x7FFFFFFF
                self.out_double[12] = float(xd[0])
                self.out_double[13] = self.timestamp

    def set_out_doubles(self, values) -> None:
        off = self.script.off if self.script else 0
        for k, v in enumerate(values):
            self.out_double[off + k] = float(v)

    # -- program lifecycle ---------------------------------------------------------------
    def load_program(self, text: str) -> None:
        """A complete URScript program arrived on the script port."""
        with self.lock:
            m = re.match(r"\s*(def|sec)\s+(\w+)\s*\(", text)
            name = m.group(2) if m else "<script>"
            if name != "rtde_control":
                self.event(f"script port: program {name!r} ({len(text)} bytes) is not the ur_rtde "
                           "control script; this emulator only runs that one (ignored)")
                return
            if self.robot_mode != ROBOT_MODE["RUNNING"] or self.safety_mode != SAFETY_NORMAL:
                self.event(f"script port: cannot start {name!r}: robot mode "
                           f"{ROBOT_MODE_NAME.get(self.robot_mode)}, safety "
                           f"{SAFETY_MODE_NAME.get(self.safety_mode)}")
                return
            if self.runtime_state != RUNTIME_STOPPED:
                self._end_program("replaced by a new program")
            om = re.search(r"reg_offset_int\s*=\s*(\d+)", text)
            offset = int(om.group(1)) if om else 0
            self.program_name = name
            self._pending_script = (self.ticks + self.start_delay_cycles, offset)
            self.event(f"script port: program {name!r} received ({len(text)} bytes), starting")

    def _start_pending(self) -> None:
        start_tick, offset = self._pending_script
        if self.ticks < start_tick:
            return
        self._pending_script = None
        self.script = ControlScript(self, offset)
        self.watchdog_register = offset
        self.runtime_state = RUNTIME_PLAYING
        self.event("program PLAYING")

    def _end_program(self, reason: str, decel: float = PROGRAM_STOP_DECEL) -> None:
        self.runtime_state = RUNTIME_STOPPED
        self.script = None
        self.watchdog_hz = None  # all watchdogs are removed on program stop
        if self.arm.motion is not None:
            self.arm.hard_stop(decel)
        self.event(f"program STOPPED: {reason}")

    def stop_program(self, reason: str) -> None:
        with self.lock:
            self._pending_script = None
            if self.runtime_state != RUNTIME_STOPPED:
                self._end_program(reason)

    def program_failed(self, reason: str) -> None:
        self._end_program(f"runtime error: {reason}")

    def play(self) -> bool:
        with self.lock:
            if self.runtime_state == RUNTIME_PAUSED and self.script is not None \
                    and self.safety_mode == SAFETY_NORMAL and self.robot_mode == ROBOT_MODE["RUNNING"]:
                self.runtime_state = RUNTIME_PLAYING
                self.event("program resumed (PLAYING)")
                return True
            return False

    def pause(self) -> bool:
        with self.lock:
            if self.runtime_state == RUNTIME_PLAYING:
                self.runtime_state = RUNTIME_PAUSED
                self.arm.hard_stop(PROGRAM_STOP_DECEL)
                self.event("program PAUSED")
                return True
            return False

    def set_watchdog(self, min_frequency_hz: float) -> None:
        if min_frequency_hz > 0.0 and math.isfinite(min_frequency_hz):
            self.watchdog_hz = min_frequency_hz
            now = time.monotonic_ns()
            self.last_write_ns[self.watchdog_register] = self._watchdog_armed_ns = self._last_read_ns = now
            self.event(f"watchdog armed on input_int_register_{self.watchdog_register} "
                       f"at {min_frequency_hz:g} Hz (action: stop)")

    # -- safety ---------------------------------------------------------------------------
    def protective_stop(self, reason: str) -> None:
        with self.lock:
            if self.safety_mode == SAFETY_PROTECTIVE or self.estop_engaged:
                return
            self.safety_mode = SAFETY_PROTECTIVE
            self.protective_stop_ns = time.monotonic_ns()
            self.arm.hard_stop(PROTECTIVE_STOP_DECEL)
            self._pending_script = None
            if self.runtime_state == RUNTIME_PLAYING:
                self.runtime_state = RUNTIME_PAUSED
            self.event(f"PROTECTIVE STOP: {reason}")

    def unlock_protective_stop(self) -> str:
        with self.lock:
            if self.safety_mode != SAFETY_PROTECTIVE:
                return "Protective stop releasing"  # what the real server answers when not stopped
            waited = (time.monotonic_ns() - (self.protective_stop_ns or 0)) * 1e-9
            if waited < self.unlock_delay_s:
                return ("Cannot unlock protective stop until 5s after occurrence. "
                        "Always inspect cause of protective stop before unlocking")
            self.safety_mode = SAFETY_NORMAL
            self.protective_stop_ns = None
            self.event("protective stop released")
            return "Protective stop releasing"

    def emergency_stop(self, reason: str = "emergency stop button pressed") -> None:
        with self.lock:
            if self.estop_engaged:
                return
            self.estop_engaged = True
            self.safety_mode = SAFETY_ROBOT_ESTOP
            self.arm.hard_stop(EMERGENCY_STOP_DECEL)
            self._pending_script = None
            if self.runtime_state != RUNTIME_STOPPED:
                self._end_program("emergency stop", EMERGENCY_STOP_DECEL)
            self.event(f"EMERGENCY STOP: {reason}")

    def release_emergency_stop(self) -> None:
        with self.lock:
            if not self.estop_engaged:
                return
            self.estop_engaged = False
            self.safety_mode = SAFETY_NORMAL
            self.event("emergency stop released (robot stays powered off until power on)")

    def power_on(self) -> str:
        with self.lock:
            if self.estop_engaged:
                return "Failed: emergency stop is active"
            if self.robot_mode == ROBOT_MODE["POWER_OFF"]:
                self.robot_mode = ROBOT_MODE["IDLE"]
                self.event("powered on (IDLE, brakes engaged)")
            return "Powering on"

    def power_off(self) -> str:
        with self.lock:
            self.stop_program("power off")
            self.robot_mode = ROBOT_MODE["POWER_OFF"]
            self.arm.dq[:] = 0.0
            self.arm.motion = None
            self.event("powered off")
            return "Powering off"

    def brake_release(self) -> str:
        with self.lock:
            if self.robot_mode in (ROBOT_MODE["IDLE"], ROBOT_MODE["POWER_ON"]):
                self.robot_mode = ROBOT_MODE["RUNNING"]
                self.event("brakes released (RUNNING)")
            return "Brake releasing"

    def reset(self) -> None:
        """The state of a freshly started controller (fault port ``reset``; tests): no program
        (so no watchdog), safety NORMAL, no emergency stop, robot RUNNING, the arm at rest at
        its start pose, counters, logs and events cleared, the input registers zero (in place:
        recipes hold the lists), so a new script finds no stale command in them."""
        with self.lock:
            self._pending_script = None
            self.script = None
            self.runtime_state = RUNTIME_STOPPED
            self.program_name = "<none>"
            self.watchdog_hz = None
            self.estop_engaged = False
            self.safety_mode = SAFETY_NORMAL
            self.protective_stop_ns = None
            self.robot_mode = ROBOT_MODE["RUNNING"]
            self.arm = ArmModel(self.model, self.q0, self.arm.flange_T_tcp)
            self.in_int[:] = [0] * len(self.in_int)
            self.in_double[:] = [0.0] * len(self.in_double)
            for k in self.stats:
                self.stats[k] = type(self.stats[k])()
            self.apply_log.clear()
            self.events.clear()
            self._update_vectors()
            self.event("reset: program stopped, safety normal, arm at rest at its start pose")

    def reachable(self, b_T_goal: np.ndarray) -> bool:
        shoulder = np.array([0.0, 0.0, self.model.d[0]])
        return float(np.linalg.norm(b_T_goal[:3, 3] - shoulder)) <= 0.98 * self.model.reach_m

    # -- one control cycle -------------------------------------------------------------
    def tick(self) -> None:
        t_start = time.perf_counter()
        with self.lock:
            self.ticks += 1
            self.stats["ticks"] += 1
            self.stats["max_tick_late_ms"] = max(self.stats["max_tick_late_ms"], self.tick_late_ns * 1e-6)
            if self._pending_script is not None:
                self._start_pending()
            if self.runtime_state == RUNTIME_PLAYING and self.script is not None:
                if self.watchdog_hz is not None:
                    now = time.monotonic_ns()
                    silent_s = (now - self.last_write_ns[self.watchdog_register]) * 1e-9
                    if silent_s > 1.0 / self.watchdog_hz:
                        if self.unread_input_bytes():
                            # input arrived that this process has not read yet: its own delay,
                            # not the client's; judged by the arrival stamps once read
                            self.stats["watchdog_deferred"] += 1
                        else:
                            self.stats["watchdog_trips"] += 1
                            self._end_program(
                                f"RTDE watchdog: input_int_register_{self.watchdog_register} "
                                f"not updated for {silent_s * 1e3:.0f} ms (minimum {self.watchdog_hz:g} Hz; "
                                f"armed {(now - self._watchdog_armed_ns) * 1e-6:.0f} ms ago; this cycle "
                                f"{self.tick_late_ns * 1e-6:.1f} ms late)")
                if self.script is not None and not self.script.cycle():
                    self._end_program("stopScript")
            if self.robot_mode == ROBOT_MODE["RUNNING"]:
                try:
                    self.arm.step(self.dt)
                except JointLimit as exc:
                    self.protective_stop(str(exc))
            if self.estop_engaged and self.robot_mode != ROBOT_MODE["POWER_OFF"] and self.arm.motion is None:
                self.robot_mode = ROBOT_MODE["POWER_OFF"]
                self.event("arm stopped after emergency stop: POWER_OFF")
            self._update_vectors()
            self.motion_log.append((time.monotonic_ns(), self.timestamp, self.arm.motion,
                                    self.v_qd, self.v_tcp_speed))
        self.exec_time_s = time.perf_counter() - t_start

    def _update_vectors(self) -> None:
        arm = self.arm
        self.v_q = tuple(arm.q.tolist())
        self.v_qd = tuple(arm.dq.tolist())
        self.v_qdd = tuple(arm.ddq.tolist())
        self.v_tcp = tuple(arm.tcp_pose_vector().tolist())
        self.v_tcp_speed = tuple(arm.tcp_speed.tolist())

    # -- derived status -----------------------------------------------------------------
    def robot_status_bits(self) -> int:
        bits = 0
        if self.robot_mode in (ROBOT_MODE["POWER_ON"], ROBOT_MODE["IDLE"], ROBOT_MODE["BACKDRIVE"],
                               ROBOT_MODE["RUNNING"]):
            bits |= 1
        if self.runtime_state == RUNTIME_PLAYING:
            bits |= 2
        return bits

    def safety_status_bits(self) -> int:
        m = self.safety_mode
        if m == SAFETY_NORMAL:
            return 1
        if m == SAFETY_PROTECTIVE:
            return (1 << 2) | (1 << 10)
        if m == SAFETY_ROBOT_ESTOP:
            return (1 << 6) | (1 << 7) | (1 << 10)
        if m == SAFETY_SYSTEM_ESTOP:
            return (1 << 5) | (1 << 7) | (1 << 10)
        return 1 << 10

    def joint_mode(self) -> tuple[int, ...]:
        mode = {ROBOT_MODE["RUNNING"]: JOINT_RUNNING, ROBOT_MODE["IDLE"]: JOINT_IDLE}.get(
            self.robot_mode, JOINT_POWER_OFF)
        return (mode,) * 6

    def output_getter(self, name: str):
        """A zero-argument callable returning the flattened value(s) of an output field."""
        from .rtde_types import register_of

        reg = register_of(name)
        if reg is not None:
            _, kind, idx = reg
            direction = reg[0]
            if kind == "int":
                src = self.out_int if direction == "output" else self.in_int
            elif kind == "double":
                src = self.out_double if direction == "output" else self.in_double
            else:
                src = self.out_bits if direction == "output" else self.in_bits
            return lambda: (src[idx],)
        z6 = (0.0,) * 6
        table = {
            "timestamp": lambda: (self.timestamp,),
            "target_q": lambda: self.v_q, "target_qd": lambda: self.v_qd,
            "target_qdd": lambda: self.v_qdd,
            "target_current": lambda: z6, "target_moment": lambda: z6,
            "actual_q": lambda: self.v_q, "actual_qd": lambda: self.v_qd,
            "actual_current": lambda: z6, "actual_current_window": lambda: z6,
            "joint_control_output": lambda: z6,
            "actual_TCP_pose": lambda: self.v_tcp, "actual_TCP_speed": lambda: self.v_tcp_speed,
            "actual_TCP_force": lambda: z6,
            "target_TCP_pose": lambda: self.v_tcp, "target_TCP_speed": lambda: self.v_tcp_speed,
            "actual_digital_input_bits": lambda: (0,), "actual_digital_output_bits": lambda: (0,),
            "joint_temperatures": lambda: (31.0,) * 6,
            "actual_execution_time": lambda: (self.exec_time_s * 1e3,),
            "robot_mode": lambda: (self.robot_mode,), "joint_mode": self.joint_mode,
            "safety_mode": lambda: (self.safety_mode,), "safety_status": lambda: (self.safety_mode,),
            "actual_tool_accelerometer": lambda: (0.0, 0.0, 9.81),
            "speed_scaling": lambda: (self.arm.speed_scaling,),
            "target_speed_fraction": lambda: (1.0,),
            "actual_momentum": lambda: (0.0,), "actual_main_voltage": lambda: (48.0,),
            "actual_robot_voltage": lambda: (48.0,), "actual_robot_current": lambda: (0.8,),
            "actual_joint_voltage": lambda: (47.5,) * 6,
            "runtime_state": lambda: (self.runtime_state,),
            "elbow_position": lambda: (0.0, 0.0, 0.0), "elbow_velocity": lambda: (0.0, 0.0, 0.0),
            "robot_status_bits": lambda: (self.robot_status_bits(),),
            "safety_status_bits": lambda: (self.safety_status_bits(),),
            "ft_raw_wrench": lambda: z6,
            "payload": lambda: (0.0,), "payload_cog": lambda: (0.0, 0.0, 0.0),
            "payload_inertia": lambda: z6,
        }
        if name in table:
            return table[name]
        # the remaining known fields (IO, tool, euromap) read as zeros of their type
        from .rtde_types import TYPE_CODES, output_type

        t = output_type(name, (self.version.major, self.version.minor))
        n = TYPE_CODES[t][1]
        zero = (False,) if t == "BOOL" else ((0,) * n if t not in ("DOUBLE", "VECTOR3D", "VECTOR6D") else (0.0,) * n)
        return lambda: zero

    def status(self) -> dict:
        """A JSON-able summary for the fault-control port."""
        with self.lock:
            return {
                "timestamp": self.timestamp,
                "robot_mode": ROBOT_MODE_NAME.get(self.robot_mode, str(self.robot_mode)),
                "safety_mode": SAFETY_MODE_NAME.get(self.safety_mode, str(self.safety_mode)),
                "runtime_state": RUNTIME_NAME.get(self.runtime_state, str(self.runtime_state)),
                "program": self.program_name,
                "watchdog_hz": self.watchdog_hz,
                "motion": self.arm.motion,
                "q": list(self.v_q), "qd": list(self.v_qd),
                "tcp_pose": list(self.v_tcp), "tcp_speed": list(self.v_tcp_speed),
                "speed_scaling": self.arm.speed_scaling,
                "speed_target_changes": self.speed_target_changes,
                "stats": dict(self.stats),
                "events": list(self.events)[-30:],
            }
