"""Where the camera is mounted, and what that changes: the law's camera twist -> the robot's command.

Every law computes ``v_c`` (6,), the twist of the camera relative to the target, in the camera
frame (velocity of the camera centre, then angular velocity; m/s, rad/s): the twist that makes
the features move as ``de/dt = L v_c``.  Only the mapping of that twist to the tool depends on
the mount; the laws stay pure functions of the features.

Eye-in-hand (``"hand"``): the camera is rigid on the tool (``e_T_c`` constant) and the target
is still.  The tool makes the camera's rigid motion: ``v_e = e_V_c v_c``.

Eye-to-hand (``"fixed"``): the camera is fixed in the base (``b_T_c`` constant) and the target
is rigid on the tool (``e_T_o`` constant).  Derivation (frames: b base, c camera, e tool, o
target; ``[v]`` the 4x4 twist matrix; ``a_V_b`` the 6x6 adjoint of ``a_T_b``):

* The features depend on ``c_T_o`` only.  A camera moving with body twist ``v_c`` past a still
  target: ``c_T_o = inv(b_T_c) b_T_o`` with ``d/dt b_T_c = b_T_c [v_c]``, so
  ``d/dt c_T_o = -[v_c] c_T_o``.
* A still camera and a target moving with body twist ``v_o`` (in o):
  ``d/dt c_T_o = c_T_o [v_o]``.
* The same relative motion iff ``c_T_o [v_o] inv(c_T_o) = -[v_c]``, i.e. ``c_V_o v_o = -v_c``:
  the object's twist, expressed in the camera frame (velocity referred to the camera centre),
  is minus the law's camera twist.
* The target rides on the tool: ``v_e = e_V_o v_o = e_V_c (c_V_o v_o) = -e_V_c v_c`` with
  ``e_T_c = inv(b_T_e) b_T_c``, the fixed camera seen from the tool *now* (it changes as the
  tool moves; ``e_T_o`` cancels out, the controller never needs it).
* In the base orientation at the tool origin (speedL's convention):
  ``b_w = -b_R_c w_c`` and ``b_v = -(b_R_c v + (b_p_c - b_p_e) x b_R_c w_c)``.

For a joint-velocity robot the same holds for the Jacobian the joint-space laws use:
``v_c`` equivalent ``= c_J_q qdot`` with ``c_J_q = c_V_e e_J_q`` (hand) or ``-c_V_e e_J_q`` with
``c_T_e = inv(b_T_c) b_T_e`` (fixed).

Latency compensation moves camera-frame points measured at capture time to now:
``p_now = M p_cap`` with ``M = c_T_e inv(b_T_e_now) b_T_e_cap e_T_c`` (hand: the camera moved)
or ``M = c_T_b b_T_e_now inv(b_T_e_cap) b_T_c`` (fixed: the target moved); ``c_T_o`` too
(``c_T_o_now = M c_T_o_cap``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vsd.geometry.se3 import inv, rotate_twist, transform_twist, twist_transform

MOUNTS = ("hand", "fixed")


@dataclass(frozen=True)
class Mount:
    """``kind`` "hand" (``e_T_c`` the camera in the tool frame) or "fixed" (``b_T_c`` the camera
    in the base frame); both (4,4).  Pure: every method maps its inputs, no state."""

    kind: str
    e_T_c: np.ndarray
    b_T_c: np.ndarray | None = None

    def __post_init__(self):
        if self.kind not in MOUNTS:
            raise ValueError(f"camera mount must be one of {', '.join(MOUNTS)}, got {self.kind!r}")
        if self.kind == "fixed" and self.b_T_c is None:
            raise ValueError("a fixed camera needs b_T_c")

    @classmethod
    def from_config(cls, robot) -> "Mount":
        """From a :class:`vsd.config.RobotConfig` (``camera_mount``, ``e_T_c``, ``b_T_c``)."""
        return cls(getattr(robot, "camera_mount", "hand"), robot.e_T_c, getattr(robot, "b_T_c", None))

    @property
    def fixed(self) -> bool:
        return self.kind == "fixed"

    def camera_parent(self) -> tuple[str, np.ndarray]:
        """The camera's fixed link in a frame tree: ("tool", e_T_c) on the hand, ("base", b_T_c)
        for a fixed camera (both (4,4)); what the recorder and the ROS 2 node publish."""
        return ("tool", self.e_T_c) if self.kind == "hand" else ("base", self.b_T_c)

    def current_e_T_c(self, b_T_e: np.ndarray) -> np.ndarray:
        """(4,4) the camera in the tool frame now (constant on the hand)."""
        return self.e_T_c if self.kind == "hand" else inv(b_T_e) @ self.b_T_c

    def b_T_c_at(self, b_T_e: np.ndarray) -> np.ndarray:
        """(4,4) the camera in the base frame for the tool pose ``b_T_e``."""
        return b_T_e @ self.e_T_c if self.kind == "hand" else self.b_T_c

    def tool_twist(self, v_c: np.ndarray, b_T_e: np.ndarray) -> np.ndarray:
        """(6,) the tool's twist in its own frame e (velocity of its origin) for the law's camera
        twist ``v_c`` (6,) at the tool pose ``b_T_e``."""
        v_e = transform_twist(self.current_e_T_c(b_T_e), v_c)
        return v_e if self.kind == "hand" else -v_e

    def tool_twist_base(self, v_c: np.ndarray, b_T_e: np.ndarray) -> np.ndarray:
        """(6,) the TCP twist in the base orientation at the tool origin (speedL's convention:
        m/s, rad/s) for the law's camera twist ``v_c``."""
        return rotate_twist(b_T_e[:3, :3], self.tool_twist(v_c, b_T_e))

    def camera_jacobian(self, e_J_q: np.ndarray, b_T_e: np.ndarray) -> np.ndarray:
        """(6,n) ``c_J_q``: joint velocities -> the equivalent camera twist (the laws' ``v_c``),
        from the tool Jacobian ``e_J_q`` (6,n) in the tool frame."""
        c_V_e = twist_transform(inv(self.current_e_T_c(b_T_e)))
        c_J_q = np.matmul(c_V_e, e_J_q)
        return c_J_q if self.kind == "hand" else -c_J_q

    def features_motion(self, b_T_e_now: np.ndarray, b_T_e_cap: np.ndarray) -> np.ndarray:
        """(4,4) ``M``: camera-frame points at capture -> now (``p_now = M p_cap``)."""
        if self.kind == "hand":
            return inv(self.e_T_c) @ inv(b_T_e_now) @ b_T_e_cap @ self.e_T_c
        return inv(self.b_T_c) @ b_T_e_now @ inv(b_T_e_cap) @ self.b_T_c

    def goal_tool_pose(self, b_T_e: np.ndarray, c_T_o: np.ndarray, cd_T_o: np.ndarray) -> np.ndarray:
        """(4,4) the tool pose in the base frame at which the camera sees the target at
        ``cd_T_o``, from the current tool pose ``b_T_e`` and the current ``c_T_o``."""
        if self.kind == "hand":
            return b_T_e @ self.e_T_c @ c_T_o @ inv(cd_T_o) @ inv(self.e_T_c)
        # c_T_o = inv(b_T_c) b_T_e e_T_o for both, so e_T_o = inv(b_T_e) b_T_c c_T_o
        return self.b_T_c @ cd_T_o @ inv(c_T_o) @ inv(self.b_T_c) @ b_T_e
