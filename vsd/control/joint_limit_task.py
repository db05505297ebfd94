"""The joint-limit avoidance secondary task in the control step (``[control.joint_limit_avoidance]``).

Opt-in.  On a twist robot (the UR, speedL) with ``[safety.joints]`` ``limits_deg`` and
``kinematics`` (the arm's DH model, as the safety guard uses): each servo cycle, with the
joints ``q`` the robot reports, the primary task is the image points' error ``e = s - s*`` with
``J = L c_J_q`` (the current interaction matrix times the camera Jacobian through the mount);
the secondary motion ``P g`` (:mod:`vsd.control.nullspace`) is added to the law's command as
the base-frame tool twist ``J_b P g``.  Motions in that projector's range leave the points'
error norm decay unchanged, so every law's convergence is kept; with 4 points and 6 joints the
classical projector is zero, so near the goal (``switch_px``) the task fades out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vsd.config_reader import Section
from vsd.control.interaction import point_interaction_matrix
from vsd.control.nullspace import joint_limit_gradient, secondary_joint_velocity


@dataclass(frozen=True)
class JointLimitAvoidanceConfig:
    """``gain`` [1/s]; ``activation``: the band at each end of a joint's range where the task
    acts, as a fraction of the range (ViSP's rho); ``switch_px``: below this point error norm
    [px] only the classical projector is used (the large one fades out from twice it)."""

    gain: float = 1.0
    activation: float = 0.1
    switch_px: float = 10.0


def parse_joint_limit_avoidance(k: Section) -> JointLimitAvoidanceConfig | None:
    """``[control.joint_limit_avoidance]`` (absent: None, nothing of this runs)."""
    if not k.has("joint_limit_avoidance"):
        return None
    s = k.sub("joint_limit_avoidance")
    cfg = JointLimitAvoidanceConfig(
        gain=s.float("gain", 1.0, lo=0.0, lo_open=True, hi=100.0),
        activation=s.float("activation", 0.1, lo=0.0, lo_open=True, hi=0.49),
        switch_px=s.float("switch_px", 10.0, lo=0.0, hi=1e5),
    )
    s.finish()
    return cfg


class JointLimitTask:
    """Per cycle: the base-frame tool twist to add to the law's command (zero inside the
    joints' free band)."""

    def __init__(self, cfg, mount):
        from vsd.control.safety import _kinematics  # noqa: PLC0415 (the project's one arm model)

        self.params = cfg.control.joint_limit_avoidance
        self.limits_rad = cfg.safety.joints.limits_rad
        self.model, self.jac = _kinematics(cfg.safety.joints.kinematics)
        self.mount = mount
        self.e_switch = self.params.switch_px / float(cfg.camera.K[0, 0])  # normalized units
        self.active = False  # the task acted this cycle

    def tool_twist(self, q: np.ndarray, b_T_e: np.ndarray, xy: np.ndarray, Z: np.ndarray,
                   s_goal: np.ndarray) -> np.ndarray | None:
        """(6,) the twist to add (TCP, base frame, speedL convention), or None (nothing to do).
        ``q`` (6,) rad; ``xy`` (N,2) normalized and ``Z`` (N,) m the current points;
        ``s_goal`` (2N,) the goal's stacked normalized coordinates."""
        p = self.params
        k = self.limits_rad.shape[0]
        q = np.asarray(q, float)
        g = np.zeros(q.size)
        g[:k] = joint_limit_gradient(q[:k], self.limits_rad, p.activation, p.gain)
        self.active = bool(g.any())
        if not self.active:
            return None
        J_b, _ = self.jac(self.model, q)
        R_t = b_T_e[:3, :3].T
        e_J = np.vstack([np.matmul(R_t, J_b[:3]), np.matmul(R_t, J_b[3:])])  # tool twist in e
        J = np.matmul(point_interaction_matrix(xy, Z), self.mount.camera_jacobian(e_J, b_T_e))
        e = xy.reshape(-1) - s_goal
        return np.matmul(J_b, secondary_joint_velocity(J, e, g, self.e_switch))
