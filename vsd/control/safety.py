"""The safety guard of the control step: envelope, joint margins, singularity (issue 13).

One :class:`SafetyGuard` per controller.  Each cycle, after the law (and the start-up blend):

1. :meth:`SafetyGuard.constrain` turns the boundaries near the robot's measured state into
   rows (vsd/control/envelope.py) and limits the limiter's *target* to their braking speeds, so
   ruckig decelerates within its own limits; the singularity guard scales the target down
   between two condition numbers when it moves toward a singularity, and to zero beyond;
2. after the limiter, :meth:`SafetyGuard.check_output` is the last check that no command
   carries the tool past a boundary within one period (it clips the output and restarts the
   limiter from it; this breaks the deceleration limit and is counted in ``overrides``).

``reasons`` is the bit mask (:data:`vsd.control.envelope.REASON_BITS`) of what acted this cycle;
``cycles_by_reason`` counts cycles per reason since the start.  Twist robots (speedL: TCP twist
in the base frame) get the envelope and, with ``safety.joints.kinematics``, joint margins and the
singularity guard through the arm's Jacobian; joint-velocity robots get joint margins directly.
"""

from __future__ import annotations

import math

import numpy as np

from vsd.control import envelope as env
from vsd.errors import ConfigError

#: the probe step (s) along the target's joint velocity that tells the singularity guard
#: whether the command moves toward the singularity
SINGULARITY_PROBE_S = 0.02
#: the largest TCP position mismatch (m) between the model's forward kinematics and the robot's
#: reported pose before the joint guards refuse to trust the model
KINEMATICS_TOLERANCE_M = 0.005


def check_safety_against_robot(cfg, info) -> None:
    """What ``[safety]`` asks of the robot, against the driver's info (before open)."""
    s = cfg.safety
    twist = info.command_space == "twist"
    if s.envelope.active and not twist:
        raise ConfigError("safety.envelope", f"needs a twist robot (robot.driver = {cfg.robot.driver!r} takes "
                                             "joint velocities; use safety.joints)")
    if s.joints.enabled:
        if twist and s.joints.kinematics is None:
            raise ConfigError("safety.joints.kinematics", f"is required for robot.driver = {cfg.robot.driver!r} "
                                                         "(twist commands reach the joints through the arm's model)")
        n = len(info.joint_names)
        lim = s.joints.limits_rad
        if lim is None and info.joint_position_limits_rad is None:
            raise ConfigError("safety.joints.limits_deg", f"is required: robot.driver = {cfg.robot.driver!r} "
                                                         "reports no joint limits")
        if lim is not None and lim.shape[0] != n:
            raise ConfigError("safety.joints.limits_deg", f"needs {n} rows (one per joint), got {lim.shape[0]}")


def _kinematics(name: str):
    """(model, jacobian function) of a UR model (the emulator's DH tables and Jacobian: one copy
    of the arm's kinematics in the project)."""
    from vsd.sim_drivers.ur_emulator.kinematics import MODELS, jacobian  # noqa: PLC0415

    return MODELS[name], jacobian


def _effective(G: np.ndarray, per_axis: np.ndarray) -> np.ndarray:
    """Per row g: the rate at which g . v can change when every axis i changes at most
    ``per_axis[i]`` (the limiter moves a projected target along g: axis i by g_i per unit).
    |g|^2 / max_i(|g_i| / per_axis_i); equals per_axis[i] for a row along axis i."""
    absG = np.abs(G)
    return np.einsum("ij,ij->i", G, G) / np.max(absG / per_axis, axis=1)


class SafetyGuard:
    def __init__(self, cfg, info, period_s: float):
        self.s = cfg.safety
        self.info = info
        self.period_s = period_s
        self.n = cfg.robot.limits.velocity.size
        self.twist = info.command_space == "twist"
        self.latency_s = 2.0 * period_s  # decided now, applied at the next tick at the latest
        self.model = self.jac = None
        if self.s.joints.kinematics is not None and self.twist:
            self.model, self.jac = _kinematics(self.s.joints.kinematics)
        lim = self.s.joints.limits_rad
        if lim is None and info.joint_position_limits_rad is not None:
            lim = np.asarray(info.joint_position_limits_rad, float)
        self.joint_limits_rad = lim if self.s.joints.enabled else None
        self.p0_b: np.ndarray | None = None  # the tool's position at the first cycle
        self.reasons = 0
        self.cycles_by_reason = dict.fromkeys(env.REASONS, 0)
        self.overrides = 0  # cycles the output check had to clip (deceleration not guaranteed)
        self.kinematics_problem: str | None = None
        self.cond = float("nan")  # the Jacobian's condition number at the last cycle
        self._rows: tuple[np.ndarray, np.ndarray, list[int]] | None = None

    # -- rows ---------------------------------------------------------------------------------------
    def _rows_for(self, state, v_now: np.ndarray, lim) -> tuple[np.ndarray, np.ndarray, list[int], np.ndarray | None]:
        """(G (m,n), D (m,), reason bits per row, J_inv or None) for the state now."""
        n, e, s = self.n, self.s.envelope, self.s
        rows: list[tuple[np.ndarray, float]] = []
        bits: list[int] = []
        J_inv = None
        if self.twist:
            p = state.b_T_e[:3, 3]
            if self.p0_b is None:
                self.p0_b = p.copy()
            a_lin = float(np.min(lim.max_acceleration[:3]))
            j_lin = float(np.min(lim.max_jerk[:3]))
            if e.workspace_min_b is not None:
                for r in env.box_face_rows(p, e.workspace_min_b, e.workspace_max_b, n):
                    rows.append(r)
                    bits.append(env.REASON_BITS["workspace"])
            for lo, hi in e.keepout_b:
                rows.append(env.keepout_row(p, lo, hi, v_now[:3], n, a_lin, j_lin, self.latency_s))
                bits.append(env.REASON_BITS["keepout"])
            if e.max_tilt_rad is not None:
                r = env.tilt_row(state.b_T_e[:3, :3], e.tool_axis_e, e.tilt_reference_b, e.max_tilt_rad, n)
                if r is not None:
                    rows.append(r)
                    bits.append(env.REASON_BITS["tilt"])
            if e.max_distance_m is not None:
                r = env.distance_row(p, self.p0_b, e.max_distance_m, n)
                if r is not None:
                    rows.append(r)
                    bits.append(env.REASON_BITS["distance"])
            if self.model is not None:
                J_inv = self._inverse_jacobian(state)
        if self.joint_limits_rad is not None and (not self.twist or J_inv is not None):
            for g, d, _k in env.joint_rows(np.asarray(state.q, float), self.joint_limits_rad, J_inv, n):
                rows.append((g, d))
                bits.append(env.REASON_BITS["joint"])
        if not rows:
            return np.zeros((0, n)), np.zeros(0), bits, J_inv
        return np.array([r[0] for r in rows]), np.array([r[1] for r in rows]), bits, J_inv

    def _inverse_jacobian(self, state) -> np.ndarray | None:
        J, T = self.jac(self.model, np.asarray(state.q, float))
        if self.kinematics_problem is None:
            err = float(np.linalg.norm(T[:3, 3] - state.b_T_e[:3, 3]))
            if err > KINEMATICS_TOLERANCE_M:
                self.kinematics_problem = (f"safety.joints.kinematics = {self.model.name!r}: its forward kinematics "
                                           f"puts the TCP {err * 1000:.1f} mm from the pose the robot reports")
        try:
            J_inv = np.linalg.solve(J, np.eye(6))  # solve: does not release the GIL (DESIGN.md)
        except np.linalg.LinAlgError:
            self.cond = math.inf
            return None
        self.cond = float(np.linalg.norm(J) * np.linalg.norm(J_inv))  # Frobenius condition number
        return J_inv

    # -- per cycle ------------------------------------------------------------------------------------
    def constrain(self, target: list, state, limiter) -> list:
        """The limiter's target (n floats) limited to the braking speeds of the boundaries."""
        reasons = 0
        v_now = limiter.velocity
        G, D, bits, J_inv = self._rows_for(state, v_now, limiter)
        self._rows = (G, D, bits)
        v = np.asarray(target, dtype=float)
        if self.kinematics_problem is not None or (self.model is not None and J_inv is None):
            # an untrusted model or an exact singularity: no motion (the output check brakes)
            self.reasons = env.REASON_BITS["joint" if self.kinematics_problem else "singularity"]
            return [0.0] * self.n
        if G.shape[0]:
            a = _effective(G, limiter.max_acceleration)
            j = _effective(G, limiter.max_jerk)
            vmax = _effective(G, limiter.max_velocity)
            margins = np.array([self.s.margin_rad if (b & (env.REASON_BITS["tilt"] | env.REASON_BITS["joint"]))
                                else self.s.margin_m for b in bits])
            B = np.array([env.soft_bound(float(D[i]), float(margins[i]), float(vmax[i]), float(a[i]),
                                         float(j[i]), self.latency_s) for i in range(G.shape[0])])
            v, acted = env.project_onto_rows(v, G, B)
            for i in np.flatnonzero(acted):
                reasons |= bits[i]
        sg = self.s.singularity
        if sg.enabled and J_inv is not None and np.any(v):
            q_next = np.asarray(state.q, float) + SINGULARITY_PROBE_S * np.matmul(J_inv, v)
            J_next, _ = self.jac(self.model, q_next)
            try:
                cond_next = float(np.linalg.norm(J_next) * np.linalg.norm(np.linalg.solve(J_next, np.eye(6))))
            except np.linalg.LinAlgError:
                cond_next = math.inf
            k = env.singularity_scale(self.cond, cond_next, sg.lower, sg.hard)
            if k < 1.0:
                v = v * k
                reasons |= env.REASON_BITS["singularity"]
        self.reasons = reasons
        return v.tolist()

    def check_output(self, out: np.ndarray, limiter) -> np.ndarray:
        """The limiter's output ``out`` (n,), clipped (and the limiter restarted from it) if it
        would carry the robot past a boundary within one period; counts the cycle's reasons."""
        if limiter.limits_hit:
            self.reasons |= env.REASON_BITS["velocity"]
        rows = self._rows
        if rows is not None and rows[0].shape[0]:
            G, D, bits = rows
            hard = np.maximum(D, 0.0) / self.period_s
            clipped, over = env.scale_into_rows(np.asarray(out, float), G, hard)
            if np.any(over):
                self.overrides += 1
                for i in np.flatnonzero(over):
                    self.reasons |= bits[i]
                limiter.reset(clipped)
                out = limiter.velocity
        self._count()
        return out

    def _count(self) -> None:
        m = self.reasons
        if m:
            for name, bit in env.REASON_BITS.items():
                if m & bit:
                    self.cycles_by_reason[name] += 1

    def summary(self) -> dict:
        return {"cycles_by_reason": dict(self.cycles_by_reason), "overrides": self.overrides,
                "condition_number": None if not math.isfinite(self.cond) else round(self.cond, 3),
                "kinematics_problem": self.kinematics_problem}
