"""Emulation of ur_rtde's uploaded control script (``def rtde_control(): ... end``).

The real script runs one loop iteration per control cycle: it reads the command id from
``input_int_register_0`` (+24 with upper-range registers), its arguments from the input double
and int registers, and reports on ``output_int_register_0`` (1 ready, 2 done with the command);
``output_int_register_2`` is the async-progress word (ur-rtde-notes.md 2.3, 2.5).

- realtime commands (speedL, servoL, speedJ, servoJ, flange pose, ...) are processed on every
  cycle while the register holds them, then the script signals ready;
- ``0`` clears the "executing" latch and signals ready;
- any other command is processed once (the latch blocks repeats) and signals done when it has
  finished (at once, or when a blocking motion such as moveL or stopL arrives);
- ``255`` ends the program.

Commands this emulator does not model are reported once on stderr and acknowledged, so the
client is not left waiting 300 s; the reply says nothing was done.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from vsd.geometry.se3 import thetau_from_rot

if TYPE_CHECKING:  # pragma: no cover
    from .controller import Controller

# Command ids (ur_rtde RobotCommand::Type)
NO_CMD = 0
MOVEJ, MOVEJ_IK, MOVEL, MOVEL_FK = 1, 2, 3, 4
SPEEDJ, SPEEDL, SERVOJ = 9, 10, 11
SPEED_STOP, SERVO_STOP = 15, 16
TRIGGER_PROT_STOP = 31
STOPL, STOPJ = 33, 34
SET_WATCHDOG = 35
GET_FORWARD_KINEMATICS_DEFAULT = 43
IS_STEADY = 47
SERVOL = 24
GET_ACTUAL_TOOL_FLANGE_POSE = 58
STOP_SCRIPT = 255

REALTIME = frozenset({24, 11, 9, 10, 6, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71})

NAMES = {MOVEJ: "moveJ", MOVEL: "moveL", SPEEDJ: "speedJ", SPEEDL: "speedL", SERVOJ: "servoJ",
         SERVOL: "servoL", SPEED_STOP: "speedStop", SERVO_STOP: "servoStop",
         TRIGGER_PROT_STOP: "triggerProtectiveStop", STOPL: "stopL", STOPJ: "stopJ",
         SET_WATCHDOG: "setWatchdog", GET_FORWARD_KINEMATICS_DEFAULT: "getForwardKinematics",
         IS_STEADY: "isSteady", GET_ACTUAL_TOOL_FLANGE_POSE: "getActualToolFlangePose",
         STOP_SCRIPT: "stopScript", NO_CMD: "clear"}

STATUS_READY, STATUS_DONE = 1, 2


@dataclass
class ScriptState:
    executing: bool = False  # the latch of a non-realtime command
    waiting_done: bool = False  # a blocking motion runs; signal done when it ends
    async_op: int = 0  # command id of the async motion in progress, 0 if none
    async_counter: int = 0
    warned: set = field(default_factory=set)


class ControlScript:
    """The script's main loop; ``cycle()`` runs one iteration (the controller holds its lock)."""

    def __init__(self, ctrl: "Controller", register_offset: int = 0):
        self.c = ctrl
        self.off = register_offset
        self.s = ScriptState()
        self.c.out_int[self.off + 0] = STATUS_READY
        self.c.out_int[self.off + 2] = 0

    # -- register helpers -------------------------------------------------------------
    def _d(self, i: int, n: int = 1) -> np.ndarray:
        return np.array(self.c.in_double[self.off + i:self.off + i + n], dtype=float)

    def _i(self, i: int) -> int:
        return int(self.c.in_int[self.off + i])

    def _signal(self, status: int) -> None:
        self.c.out_int[self.off + 0] = status

    def _async_word(self) -> int:
        arm = self.c.arm
        running = 1 if (self.s.async_op and not arm.done) else 0
        progress = int(round(min(max(arm.progress, 0.0), 1.0) * 1000.0)) if running else 0
        return ((self.s.async_op & 0x7F) << 24) | ((self.s.async_counter & 0xFF) << 16) | (running << 15) | progress

    # -- one cycle ----------------------------------------------------------------------
    def cycle(self) -> bool:
        """Run one loop iteration.  Returns False when the program ended (stopScript)."""
        arm = self.c.arm
        if self.s.waiting_done and arm.done:
            self.s.waiting_done = False
            self._signal(STATUS_DONE)
        if self.s.async_op and arm.done:
            self.s.async_op = 0
        self.c.out_int[self.off + 2] = self._async_word()

        cmd = self._i(0)
        if cmd in REALTIME:
            self._realtime(cmd)
            self._signal(STATUS_READY)
            return True
        if cmd == NO_CMD:
            self.s.executing = False
            if not self.s.waiting_done:
                self._signal(STATUS_READY)
            return True
        if cmd == STOP_SCRIPT:
            return False
        if not self.s.executing:
            self.s.executing = True
            self.c.log_apply(cmd)
            self._once(cmd)
        return True

    def _realtime(self, cmd: int) -> None:
        arm = self.c.arm
        self.c.log_apply(cmd)
        if cmd == SPEEDL:
            self.s.async_op = 0
            arm.speedl(self._d(0, 6), float(self._d(6)[0]))
            self.c.note_speed_target(self._d(0, 6))
        elif cmd == SPEEDJ:
            self.s.async_op = 0
            arm.speedj(self._d(0, 6), float(self._d(6)[0]))
        elif cmd == SERVOL:
            self.s.async_op = 0
            goal = arm.pose_from_vector(self._d(0, 6))
            if not self.c.reachable(goal):
                self.c.program_failed(f"servoL: no inverse kinematics solution for {np.round(self._d(0, 6), 4).tolist()}")
                return
            arm.servol(goal, float(self._d(9)[0]))
        elif cmd == SERVOJ:
            self.s.async_op = 0
            arm.servoj(self._d(0, 6), float(self._d(9)[0]))
        elif cmd == GET_ACTUAL_TOOL_FLANGE_POSE:
            T = arm.b_T_flange
            self.c.set_out_doubles(_vec(T))
        else:
            self._unsupported(cmd)

    def _once(self, cmd: int) -> None:
        arm = self.c.arm
        if cmd in (MOVEJ, MOVEL):
            v, a, asynchronous = float(self._d(6)[0]), float(self._d(7)[0]), self._i(1) == 1
            if cmd == MOVEL:
                goal = arm.pose_from_vector(self._d(0, 6))
                if not self.c.reachable(goal):
                    self.c.program_failed("moveL: target pose is not reachable")
                    return
                arm.movel(goal, v, a)
            else:
                arm.movej(self._d(0, 6), v, a)
            self._finish_motion(cmd, asynchronous)
        elif cmd in (SPEED_STOP, SERVO_STOP):
            self.s.async_op = 0
            a = float(self._d(0)[0])
            if arm.motion in ("speedj", "stopj", "servoj", "movej") and cmd == SPEED_STOP:
                arm.stopj(a)
            else:
                arm.stopl(a)
            self._finish_motion(cmd, False)
        elif cmd in (STOPL, STOPJ):
            self.s.async_op = 0
            a, asynchronous = float(self._d(0)[0]), self._i(1) == 1
            (arm.stopl if cmd == STOPL else arm.stopj)(a)
            self._finish_motion(cmd, asynchronous)
        elif cmd == SET_WATCHDOG:
            self.c.set_watchdog(float(self._d(0)[0]))
            self._signal(STATUS_DONE)
        elif cmd == TRIGGER_PROT_STOP:
            self.c.protective_stop("triggered by the control script (triggerProtectiveStop)")
        elif cmd == GET_FORWARD_KINEMATICS_DEFAULT:
            self.c.set_out_doubles(_vec(arm.b_T_tcp))
            self._signal(STATUS_DONE)
        elif cmd == IS_STEADY:
            self.c.out_int[self.off + 1] = 1 if arm.is_steady() else 0
            self._signal(STATUS_DONE)
        else:
            self._unsupported(cmd)
            self._signal(STATUS_DONE)

    def _finish_motion(self, cmd: int, asynchronous: bool) -> None:
        if asynchronous:
            self.s.async_op = cmd
            self.s.async_counter = (self.s.async_counter + 1) & 0xFF
            self._signal(STATUS_DONE)
        elif self.c.arm.done:
            self._signal(STATUS_DONE)
        else:
            self.s.waiting_done = True

    def _unsupported(self, cmd: int) -> None:
        if cmd not in self.s.warned:
            self.s.warned.add(cmd)
            print(f"ur-emulator: script command {cmd} is not emulated (acknowledged, nothing done)",
                  file=sys.stderr, flush=True)


def _vec(T: np.ndarray) -> np.ndarray:
    return np.concatenate([T[:3, 3], thetau_from_rot(T[:3, :3])])


