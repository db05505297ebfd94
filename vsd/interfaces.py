"""Driver interfaces (Protocols) and the data types that cross them.

Frames and units follow DESIGN.md: SI units, poses are 4x4 homogeneous matrices named
``a_T_b`` (pose of frame b expressed in frame a), twists ``v_a`` are 6-vectors
``[vx, vy, vz, wx, wy, wz]`` (m/s, rad/s) expressed in frame a.  Stamps are integer
nanoseconds on ``time.monotonic_ns()`` unless a name says otherwise.

Models: python-can (a backend implements a small interface) and ros2_control
(read -> update -> write, one call each per cycle).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Protocol, runtime_checkable

import numpy as np

CommandSpace = Literal["twist", "joint_velocity"]

#: Robot operating modes reported in RobotState.mode.  Only "running" accepts motion.
ROBOT_MODES = ("running", "idle", "protective_stop", "emergency_stop", "program_stopped",
               "disconnected", "fault")


@dataclass(frozen=True)
class RobotInfo:
    """What a robot driver is, valid before ``open()``.

    ``command_space`` says what ``write_command`` takes: "twist" (a TCP twist, 6 values,
    expressed in ``twist_frame``, normally "base") or "joint_velocity" (one value per joint,
    rad/s).  ``max_velocity``/``max_acceleration``/``max_jerk`` are the hard limits per axis of
    the command space (m/s or rad/s and their derivatives); the daemon never exceeds them.
    """

    name: str
    kind: Literal["arm", "ptu"]
    command_space: CommandSpace
    joint_names: tuple[str, ...]
    control_rate_hz: float
    max_velocity: np.ndarray
    max_acceleration: np.ndarray
    max_jerk: np.ndarray
    twist_frame: str = "base"
    joint_position_limits_rad: np.ndarray | None = None  # (n, 2) [min, max], or None


@dataclass
class RobotState:
    """A stamped robot state.

    ``b_T_e``: (4,4) pose of the end effector (flange/TCP, or the PTU's tilt link) in the
    robot base frame.  ``q``/``dq``: (n,) joint positions (rad) and velocities (rad/s).
    ``v_b``: (6,) measured TCP twist in the base frame (zeros where the robot cannot tell).
    ``mode``: one of ROBOT_MODES.  ``faults``: human-readable active fault strings.
    """

    stamp_ns: int
    q: np.ndarray
    dq: np.ndarray
    b_T_e: np.ndarray
    v_b: np.ndarray
    mode: str = "running"
    faults: tuple[str, ...] = ()

    @property
    def can_move(self) -> bool:
        return self.mode == "running"


@dataclass
class RobotCommand:
    """A velocity command: a twist (6,) in ``frame`` or joint velocities (n,), SI units."""

    kind: CommandSpace
    values: np.ndarray
    frame: str = "base"


@runtime_checkable
class RobotDriver(Protocol):
    """A robot.  ``close()`` is idempotent and halts first; ``halt()`` never raises."""

    info: RobotInfo

    def open(self) -> None: ...

    def close(self) -> None: ...

    def read_state(self, timeout_s: float) -> RobotState: ...

    def write_command(self, cmd: RobotCommand) -> None: ...

    def halt(self) -> None: ...

    # Optional, for every driver:
    #   def reenable(self) -> None      explicit recovery after a robot-side stop or fault
    #                                   (may block for seconds; never called on the control thread)
    #   def pop_events(self) -> list[dict]   driver events since the last call, each a JSON-
    #                                   friendly dict with at least "event" and "reason"
    #   fault_is_terminal: bool         (property) True while the current fault cannot end in this
    #                                   run; the HardwareError raised for it has ``terminal`` True
    # Joint-velocity robots (command_space "joint_velocity", e.g. a pan-tilt unit) also provide
    #   def jacobian(self, q: np.ndarray) -> np.ndarray
    # the (6,n) Jacobian e_J_q mapping joint velocities to the end-effector twist in the
    # end-effector frame e; the daemon turns it into the camera Jacobian with the hand-eye pose.


@dataclass(frozen=True)
class CameraInfo:
    """Image size (px), nominal frame rate (Hz), intrinsics ``K`` (3,3) and distortion (5,)."""

    width: int
    height: int
    fps: float
    K: np.ndarray
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))


@dataclass
class Frame:
    """One image.

    ``image``: (H, W) uint8 grey or (H, W, 3) uint8 BGR.  ``seq``: sequence number assigned by
    the driver, +1 per frame the device produced (gaps are frames the driver dropped).
    ``stamp_ns``: monotonic capture time (mid-exposure where known).  ``device_stamp_ns``: the
    backend's own stamp where it has one, else None.
    """

    image: np.ndarray
    seq: int
    stamp_ns: int
    device_stamp_ns: int | None = None


@runtime_checkable
class CameraDriver(Protocol):
    info: CameraInfo

    def open(self) -> None: ...

    def close(self) -> None: ...

    def read(self, timeout_s: float) -> Frame:
        """Block until the next unconsumed frame (raises vsd.errors.Timeout)."""
        ...

    def read_latest(self, max_age_s: float) -> Frame | None:
        """The newest frame if it is younger than ``max_age_s``, else None.  Never blocks."""
        ...
