"""Joint-limit avoidance as a secondary task in the null space of the primary (visual) task.

Pure functions (numpy only).  Redundancy framework (Chaumette & Hutchinson, "Visual servo
control, Part II", 2007; ViSP's ``vpServo::secondaryTaskJointLimitAvoidance``):

    qdot = qdot_1 + P g

``qdot_1`` the primary task's joint velocities, ``g`` (n,) the secondary motion (here the
negative gradient of a joint-limit cost), ``P`` a projector that keeps ``g`` from disturbing the
primary task.

* The classical projector ``P_e = I - J^+ J`` (``J`` (m,n) the task Jacobian ``de/dq``) keeps
  every component of ``e``; with 4 image points on a 6-joint arm ``J`` has rank 6 and ``P_e = 0``:
  the task leaves no freedom.
* The large projection operator (Marey & Chaumette, "A new large projection operator for the
  redundancy framework", ICRA 2010) only keeps the error *norm*'s decay: with the norm's
  Jacobian ``J_n = e^T J / ||e||`` (1,n), ``P_n = I - J^T e e^T J / ||J^T e||^2``, so
  ``d||e||/dt = J_n qdot_1`` whatever ``g`` (n - 1 free directions while ``e`` is large).
  It is undefined at ``e = 0``, so ``P = w P_n + (1 - w) P_e`` with the weight ``w`` going
  smoothly from 1 (``||e|| >= 2 e_switch``) to 0 (``||e|| <= e_switch``): near the goal every
  component of the error is kept.

Joint-limit cost (ViSP's activation band): joint i with range ``[lo_i, hi_i]`` is free inside
``[lo_i + rho d_i, hi_i - rho d_i]`` (``d_i = hi_i - lo_i``, ``rho`` the band fraction); beyond,
``h = 1/2 sum_i (distance past the band edge)^2`` and ``g = -gain grad h`` pushes it back to the
edge (rad/s, ``gain`` 1/s).
"""

from __future__ import annotations

import numpy as np

from vsd.control.pinv import pinv_rank


def joint_limit_gradient(q: np.ndarray, limits: np.ndarray, rho: float, gain: float) -> np.ndarray:
    """(n,) ``g = -gain grad h`` (rad/s) for joints ``q`` (n,) rad and ``limits`` (n,2) rad
    [lower, upper]; zero inside the free band."""
    lo, hi = limits[:, 0], limits[:, 1]
    band = rho * (hi - lo)
    lo_act, hi_act = lo + band, hi - band
    past = np.where(q < lo_act, q - lo_act, 0.0) + np.where(q > hi_act, q - hi_act, 0.0)
    return -gain * past


def classical_projector(J: np.ndarray, rcond: float = 1e-6) -> np.ndarray:
    """(n,n) ``I - J^+ J`` for the task Jacobian ``J`` (m,n)."""
    J_pinv, _, _ = pinv_rank(J, rcond)
    return np.eye(J.shape[1]) - np.matmul(J_pinv, J)


def norm_projector(J: np.ndarray, e: np.ndarray) -> np.ndarray | None:
    """(n,n) the large projection operator ``I - J^T e e^T J / ||J^T e||^2`` (None when
    ``J^T e`` vanishes: the norm's direction is undefined)."""
    a = np.matmul(J.T, e)
    aa = float(np.dot(a, a))
    if not aa > 1e-24:
        return None
    return np.eye(J.shape[1]) - np.outer(a, a) / aa


def switch_weight(e_norm: float, e_switch: float) -> float:
    """The large projector's weight: 1 at ``||e|| >= 2 e_switch``, 0 at ``<= e_switch``, a
    smoothstep between."""
    if e_switch <= 0.0:
        return 1.0
    x = min(max(e_norm / e_switch - 1.0, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


def secondary_joint_velocity(J: np.ndarray, e: np.ndarray, g: np.ndarray, e_switch: float,
                             rcond: float = 1e-6) -> np.ndarray:
    """(n,) ``P g``: the secondary motion ``g`` (n,) projected so that the primary error
    ``e`` (m,) with Jacobian ``J = de/dq`` (m,n) keeps its decay (see the module docstring)."""
    P = classical_projector(J, rcond)
    w = switch_weight(float(np.linalg.norm(e)), e_switch)
    if w > 0.0:
        P_n = norm_projector(J, e)
        if P_n is not None:
            P = w * P_n + (1.0 - w) * P
    return np.matmul(P, g)
