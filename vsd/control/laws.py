"""Visual-servo control laws: pure functions from features to a camera twist.

Every law has the signature ``law(features, goal, gain) -> LawOutput`` and no hidden state.
``v_c`` is the commanded camera twist in the camera frame (m/s, rad/s).  The registry
``LAWS`` maps config names to laws; :func:`get_law` raises ConfigError-friendly KeyError.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from vsd.control.interaction import point_interaction_matrix
from vsd.control.pinv import RCOND, pinv_rank


@dataclass(frozen=True)
class Features:
    """A measurement as the laws see it.

    ``xy``: (N,2) normalized image coordinates of the N target points, in target order.
    ``Z``: (N,) estimated depths (m).  ``c_T_o``: (4,4) estimated pose of the target in the
    camera frame, or None when no pose is available.
    """

    xy: np.ndarray
    Z: np.ndarray
    c_T_o: np.ndarray | None = None


@dataclass(frozen=True)
class Goal:
    """The desired features: ``xy`` (N,2), ``Z`` (N,) and ``cd_T_o`` (4,4) the desired pose of
    the target in the desired camera frame c* (None when only image points are known)."""

    xy: np.ndarray
    Z: np.ndarray
    cd_T_o: np.ndarray | None = None


@dataclass
class LawOutput:
    """``v_c`` (6,) camera twist in the camera frame; ``error`` the task error e; ``rank`` of
    the matrix inverted; ``info`` diagnostics (floats/ints, JSON-friendly)."""

    v_c: np.ndarray
    error: np.ndarray
    rank: int
    info: dict = field(default_factory=dict)


Law = Callable[[Features, Goal, float], LawOutput]


def ibvs(features: Features, goal: Goal, gain: float, rcond: float = RCOND) -> LawOutput:
    """Classical IBVS with the current interaction matrix: ``v_c = -lambda L^+ e``,
    ``e = s - s*`` (stacked normalized coordinates), L at the current points and estimated Z."""
    e = (features.xy - goal.xy).reshape(-1)
    L = point_interaction_matrix(features.xy, features.Z)
    L_pinv, rank, cond = pinv_rank(L, rcond)
    v_c = -gain * np.matmul(L_pinv, e)
    return LawOutput(v_c=v_c, error=e, rank=rank, info={"cond": cond})


LAWS: dict[str, Law] = {
    "ibvs": ibvs,
}


def get_law(name: str) -> Law:
    """The law registered as ``name``; KeyError naming the known laws otherwise."""
    try:
        return LAWS[name]
    except KeyError:
        raise KeyError(f"unknown law {name!r} (known: {', '.join(sorted(LAWS))})") from None
