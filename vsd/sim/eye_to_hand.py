"""Eye-to-hand in the offline loop: a camera fixed in the base watching a target on the tool.

The closed loop (:mod:`vsd.sim.closed_loop`) tracks the camera's pose relative to the target,
``o_T_c`` (its ``w_T_c``, with o = w).  Eye-in-hand it moves the camera; here the camera stands
still at ``b_T_c`` and the tool carries the target at ``e_T_o``, so for a given relative pose
the tool is at ``b_T_e = b_T_c c_T_o inv(e_T_o)``.  Each step maps the law's camera twist to the
tool's base-frame twist (:class:`vsd.control.mount.Mount`), holds it for ``dt`` the way speedL
does (the tool origin moves with the linear velocity fixed in the base, the tool turns about
base axes), and reads the new relative pose back: ``c_T_o = inv(b_T_c) b_T_e e_T_o``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vsd.control.mount import Mount
from vsd.geometry.se3 import hom, inv, rot_from_thetau, rpy_to_rot

#: The default fixed camera: 1.2 m above the base, 0.5 m out, looking straight down.
DEFAULT_B_T_C = hom(rpy_to_rot(np.radians([180.0, 0.0, 0.0])), [0.5, 0.0, 1.2])
#: The default target on the tool: 5 cm along the tool's z axis.
DEFAULT_E_T_O = hom(np.eye(3), [0.0, 0.0, 0.05])


@dataclass(frozen=True)
class FixedCamera:
    """``b_T_c`` (4,4) the camera in the base; ``e_T_o`` (4,4) the target on the tool."""

    b_T_c: np.ndarray = field(default_factory=DEFAULT_B_T_C.copy)
    e_T_o: np.ndarray = field(default_factory=DEFAULT_E_T_O.copy)

    @property
    def mount(self) -> Mount:
        return Mount("fixed", np.eye(4), self.b_T_c)

    def tool_pose(self, o_T_c: np.ndarray) -> np.ndarray:
        """(4,4) ``b_T_e`` at which the fixed camera sees the target from ``o_T_c``."""
        return self.b_T_c @ inv(o_T_c) @ inv(self.e_T_o)

    def move(self, o_T_c: np.ndarray, v_c: np.ndarray, dt: float) -> np.ndarray:
        """The relative pose ``o_T_c`` (4,4) after the tool held the twist that realises the
        law's camera twist ``v_c`` (6,) for ``dt`` seconds."""
        b_T_e = self.tool_pose(o_T_c)
        v_b = self.mount.tool_twist_base(v_c, b_T_e)
        b_T_e = b_T_e.copy()
        b_T_e[:3, 3] += v_b[:3] * dt
        b_T_e[:3, :3] = rot_from_thetau(v_b[3:] * dt) @ b_T_e[:3, :3]
        return inv(inv(self.b_T_c) @ b_T_e @ self.e_T_o)


def fixed_camera_for(case) -> FixedCamera:
    """The case's fixed camera (:class:`vsd.sim.cases.Case` ``b_T_c``/``e_T_o``, defaults above)."""
    return FixedCamera(DEFAULT_B_T_C if case.b_T_c is None else case.b_T_c,
                       DEFAULT_E_T_O if case.e_T_o is None else case.e_T_o)
