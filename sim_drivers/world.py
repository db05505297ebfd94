"""The simulated world: where the target is at any time, and when it is hidden.

Deterministic and explicit: built from the config's ``[sim]`` and ``[target]`` tables and a
time origin ``t0_ns``; no module globals.  Both the control process (simulated arm) and the
vision process (simulated camera) build their own identical copy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vsd.geometry.se3 import hom


@dataclass(frozen=True)
class SimWorld:
    """``w_T_o(t_s)``: the (4,4) target pose in the world ``t_s`` seconds after ``t0``.

    Motion "circle": the target slides on a circle of radius ``amplitude_m`` in its own
    plane, period ``period_s``, starting at its configured pose (offset 0 at t = 0).

    Eye-to-hand (``b_T_c`` set: ``robot.camera_mount = "fixed"``): the camera stands still at
    ``w_T_b b_T_c`` and the target rides on the tool at ``e_T_o`` (``sim.e_T_o``).
    """

    w_T_b: np.ndarray
    w_T_o0: np.ndarray
    motion: str = "none"
    amplitude_m: float = 0.0
    period_s: float = 1.0
    b_T_c: np.ndarray | None = None
    e_T_o: np.ndarray | None = None

    @classmethod
    def from_config(cls, cfg) -> "SimWorld":
        s = cfg.sim
        return cls(w_T_b=s.w_T_b, w_T_o0=s.w_T_o, motion=s.target_motion,
                   amplitude_m=s.motion_amplitude_m, period_s=s.motion_period_s,
                   b_T_c=getattr(cfg.robot, "b_T_c", None), e_T_o=getattr(s, "e_T_o", None))

    def w_T_c(self, b_T_e: np.ndarray, e_T_c: np.ndarray) -> np.ndarray:
        """(4,4) the camera in the world for the tool pose ``b_T_e`` (on the hand at ``e_T_c``,
        or fixed)."""
        return self.w_T_b @ (self.b_T_c if self.b_T_c is not None else b_T_e @ e_T_c)

    def w_T_o_at(self, t_s: float, b_T_e: np.ndarray) -> np.ndarray:
        """(4,4) the target in the world at ``t_s`` with the tool at ``b_T_e`` (on the tool when
        the camera is fixed)."""
        if self.b_T_c is not None:
            return self.w_T_b @ b_T_e @ self.e_T_o
        return self.w_T_o(t_s)

    def w_T_o(self, t_s: float) -> np.ndarray:
        if self.motion == "none" or self.amplitude_m == 0.0:
            return self.w_T_o0
        phase = 2.0 * math.pi * t_s / self.period_s
        offset_o = np.array([self.amplitude_m * (math.cos(phase) - 1.0),
                             self.amplitude_m * math.sin(phase), 0.0])
        return self.w_T_o0 @ hom(np.eye(3), offset_o)
