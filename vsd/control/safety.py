"""The safety guard of the control step: envelope, joint margins, singularity (issue 13).

One :class:`SafetyGuard` per controller.  Each cycle, after the law (and the start-up blend):

1. :meth:`SafetyGuard.constrain` turns the boundaries near the robot's measured state into
   rows (vsd/control/envelope.py) and limits the limiter's *target* to their braking speeds, so
   ruckig decelerates within its own limits; the singularity guard scales the target down
   between two condition numbers when it moves toward a singularity, and to zero beyond;
2. after the limiter, :meth:`SafetyGuard.check_output` is the last check that no command
   carries the tool past a boundary within one period (it clips the output and restarts the
   limiter from it, but never by more than one period's acceleration: where that is not enough
   the boundary may be passed a little, counted in ``overrides``).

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
#: how far ahead (s) the joint rows predict the joints from their measured velocity, beyond the
#: reading's own age (the command's delay and a fresh reading's transport)
JOINT_LOOKAHEAD_S = 0.02
#: the oldest reading age (s) the guard predicts over; a driver reports a reading older than this
#: as a fault (the Dynamixel driver bridges missed reads for 80 ms at most, silent_after_ms)
MAX_READING_AGE_S = 0.25
#: the largest TCP position mismatch (m) between the model's forward kinematics and the robot's
#: reported pose before the joint guards refuse to trust the model
KINEMATICS_TOLERANCE_M = 0.005


_WORKSPACE, _KEEPOUT, _TILT = env.REASON_BITS["workspace"], env.REASON_BITS["keepout"], env.REASON_BITS["tilt"]
_DISTANCE, _JOINT = env.REASON_BITS["distance"], env.REASON_BITS["joint"]
_ANGULAR = _TILT | _JOINT  # rows in rad: the angular soft margin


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
    ``per_axis[k, i]`` (the limiter moves a projected target along g: axis i by g_i per unit),
    for each of the k limits (k, n) at once: |g|^2 / max_i(|g_i| / per_axis_ki), shape (k, m);
    equals per_axis[k, i] for a row along axis i."""
    absG = np.abs(G)
    return np.einsum("ij,ij->i", G, G) / np.max(absG[None, :, :] / per_axis[:, None, :], axis=2)


class SafetyGuard:
    def __init__(self, cfg, info, period_s: float):
        self.s = cfg.safety
        self.info = info
        self.period_s = period_s
        self.n = cfg.robot.limits.velocity.size
        self.twist = info.command_space == "twist"
        self.latency_s = 2.0 * period_s  # decided now, applied at the next tick at the latest
        # joint rows: the joints predicted this far ahead (the reading's age and the command's
        # delay; offline, 20 ms of reading age needed 20 ms here: tests/safety/test_joint_guard.py)
        self.lookahead_s = JOINT_LOOKAHEAD_S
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
        self.overrides = 0  # cycles the output check clipped by more than the acceleration limit allows
        self.clips = 0  # cycles it clipped within that
        self.kinematics_problem: str | None = None
        self.cond = float("nan")  # the Jacobian's condition number at the last cycle
        self._rows: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._G_box = np.zeros((6, self.n))  # the workspace faces: +x +y +z, then -x -y -z
        for i in range(min(3, self.n)):
            self._G_box[i, i], self._G_box[3 + i, i] = 1.0, -1.0
        self._eye = np.eye(self.n)
        self._D_ahead = np.zeros(0)  # the rows' distances with the joints predicted ahead
        self._last_out = np.zeros(self.n)  # the last command out of check_output
        self._age_s = 0.0  # the reading's age (s) at this cycle (constrain's reading_age_s, clamped)
        # per reason (index: the bit's position), the smallest distance (m or rad) to its boundary
        # the measured state had (negative: past it); the proof, from the robot's own reports,
        # that none was crossed.  :attr:`min_distance` is its dict view.
        self._md = np.full(len(env.REASONS), np.inf)
        self._kernels = None  # vsd.control.kernels.guard once use_compiled() was called

    @property
    def min_distance(self) -> dict:
        """{reason bit: smallest distance} for the kinds of boundary seen so far."""
        return {1 << i: float(d) for i, d in enumerate(self._md) if d != np.inf}

    def use_compiled(self) -> None:
        """Run :meth:`constrain` and :meth:`check_output`'s arithmetic in the compiled kernels of
        :mod:`vsd.control.kernels.guard` (the same results to rounding; with a UR model, its
        Jacobian, inverse and condition number too, for the joint rows and the singularity
        probe).  Call it where the kernels may load (never on the control thread: the
        controller does, with its compiled step)."""
        from vsd.control.kernels import guard as kg  # noqa: PLC0415 (numba)

        e = self.s.envelope
        self._kernels = kg
        self._k_params = kg.pack_params(e, self.s.margin_m, self.s.margin_rad, self.latency_s,
                                        self.lookahead_s, env.RESTORE_S)
        boxes = np.zeros((len(e.keepout_b), 2, 3))
        for i, (lo, hi) in enumerate(e.keepout_b):
            boxes[i, 0], boxes[i, 1] = lo, hi
        self._k_boxes = boxes if self.twist else np.zeros((0, 2, 3))
        flags = 0
        if self.twist:
            flags |= kg.TWIST
            flags |= (kg.WORKSPACE if e.workspace_min_b is not None else 0) | \
                (kg.TILT if e.max_tilt_rad is not None else 0) | (kg.DISTANCE if e.max_distance_m is not None else 0)
        self._k_flags = flags
        k = 0 if self.joint_limits_rad is None else self.joint_limits_rad.shape[0]
        m_max = 6 + len(e.keepout_b) + 2 + 2 * k
        n = self.n
        self._k_G, self._k_D, self._k_D_ahead = np.zeros((m_max, n)), np.zeros(m_max), np.zeros(m_max)
        self._k_bits = np.zeros(m_max, dtype=np.int64)
        self._k_v, self._k_held = np.zeros(n), np.zeros(n)
        self._k_lim_q = np.zeros((0, 2)) if self.joint_limits_rad is None else \
            np.ascontiguousarray(self.joint_limits_rad, dtype=float)
        self._k_no_jinv = np.zeros((0, n))
        self._k_p0 = np.zeros(3)
        self._k_m = 0
        self._k_limits = None  # (limiter's limit arrays, their (3,n) stack)
        if self.model is not None:  # the arm's Jacobian, its inverse and condition number compiled too
            self._k_dh = kg.pack_dh(self.model)
            self._k_J, self._k_T, self._k_J_inv = np.zeros((6, 6)), np.zeros((4, 4)), np.zeros((6, 6))

    # -- rows ---------------------------------------------------------------------------------------
    def _rows_for(self, state, v_now: np.ndarray, lim) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        """(G (m,n), D (m,), reason bit per row (m,), J_inv or None) for the state now."""
        n, e = self.n, self.s.envelope
        Gs: list[np.ndarray] = []
        Ds: list[np.ndarray] = []
        bits: list[int] = []
        J_inv = None
        if self.twist:
            p = state.b_T_e[:3, 3]
            if self.p0_b is None:
                self.p0_b = p.copy()
            if e.workspace_min_b is not None:
                Gs.append(self._G_box)
                Ds.append(np.concatenate([e.workspace_max_b - p, p - e.workspace_min_b]))
                bits += [_WORKSPACE] * 6
            if e.keepout_b:
                a_lin = float(np.min(lim.max_acceleration[:3]))
                j_lin = float(np.min(lim.max_jerk[:3]))
                for lo, hi in e.keepout_b:
                    g, d = env.keepout_row(p, lo, hi, v_now[:3], n, a_lin, j_lin, self.latency_s)
                    Gs.append(g[None])
                    Ds.append(np.array([d]))
                    bits.append(_KEEPOUT)
            if e.max_tilt_rad is not None:
                r = env.tilt_row(state.b_T_e[:3, :3], e.tool_axis_e, e.tilt_reference_b, e.max_tilt_rad, n)
                if r is not None:
                    Gs.append(r[0][None])
                    Ds.append(np.array([r[1]]))
                    bits.append(_TILT)
            if e.max_distance_m is not None:
                r = env.distance_row(p, self.p0_b, e.max_distance_m, n)
                if r is not None:
                    Gs.append(r[0][None])
                    Ds.append(np.array([r[1]]))
                    bits.append(_DISTANCE)
            if self.model is not None:
                J_inv = self._inverse_jacobian(state)
        lim_q = self.joint_limits_rad
        if lim_q is not None and (not self.twist or J_inv is not None):
            # the joints where they will be when this command acts (the reading's age and the
            # command's own delay): the rows bend with q, a late reading lets a joint creep over
            # (the target's bounds only: the output check and min_distance use the reading itself)
            k = lim_q.shape[0]
            q = np.asarray(state.q, float)[:k]
            ahead = np.asarray(state.dq, float)[:k] * (self.lookahead_s + self._age_s)
            g = self._eye[:k] if J_inv is None else J_inv[:k]
            Gs += [g, -g]
            Ds += [lim_q[:, 1] - q, q - lim_q[:, 0]]
            shift = np.concatenate([ahead, -ahead])
            bits += [_JOINT] * (2 * k)
        else:
            shift = None
        if not Gs:
            return np.zeros((0, n)), np.zeros(0), np.zeros(0, dtype=np.int64), J_inv
        D = np.concatenate(Ds)
        self._D_ahead = D if shift is None else D - np.concatenate([np.zeros(D.size - shift.size), shift])
        return np.concatenate(Gs), D, np.array(bits, dtype=np.int64), J_inv

    def _inverse_jacobian(self, state) -> np.ndarray | None:
        if self._kernels is not None:
            return self._inverse_jacobian_compiled(state)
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

    def _inverse_jacobian_compiled(self, state) -> np.ndarray | None:
        """:meth:`_inverse_jacobian` in one compiled call (J, its inverse and condition number)."""
        cond = self._kernels.ur_inverse_jacobian(self._k_dh, np.asarray(state.q, dtype=float), self._k_J,
                                                 self._k_T, self._k_J_inv)
        if self.kinematics_problem is None:
            d0, d1, d2 = (self._k_T[:3, 3] - state.b_T_e[:3, 3]).tolist()
            err = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            if err > KINEMATICS_TOLERANCE_M:
                self.kinematics_problem = (f"safety.joints.kinematics = {self.model.name!r}: its forward kinematics "
                                           f"puts the TCP {err * 1000:.1f} mm from the pose the robot reports")
        self.cond = cond
        return None if cond == math.inf else self._k_J_inv

    # -- per cycle ------------------------------------------------------------------------------------
    def constrain(self, target: list, state, limiter, reading_age_s: float = 0.0) -> list:
        """The limiter's target (n floats) limited to the braking speeds of the boundaries.

        ``reading_age_s``: how old ``state`` is at this cycle (s; a driver bridging missed reads
        hands out its last reading, older every cycle).  The joint rows predict the joints over it
        on top of :data:`JOINT_LOOKAHEAD_S`, and :meth:`check_output` takes the motion the
        commands since made off every boundary's distance."""
        self._age_s = min(max(float(reading_age_s), 0.0), MAX_READING_AGE_S)
        if self._kernels is not None:
            return self._constrain_compiled(target, state, limiter)
        reasons = 0
        v_now = limiter.velocity
        G, D, bits, J_inv = self._rows_for(state, v_now, limiter)
        self._rows = (G, D, bits)
        md = self._md
        if D.size:
            for bit in set(bits.tolist()):
                d = float(np.min(D[bits == bit]))
                if d < md[bit.bit_length() - 1]:
                    md[bit.bit_length() - 1] = d
        v = np.asarray(target, dtype=float)
        if self.kinematics_problem is not None or (self.model is not None and J_inv is None):
            # an untrusted model or an exact singularity: no motion (the output check brakes)
            self.reasons = env.REASON_BITS["joint" if self.kinematics_problem else "singularity"]
            return [0.0] * self.n
        if G.shape[0]:
            a, j, vmax = _effective(G, np.stack([limiter.max_acceleration, limiter.max_jerk, limiter.max_velocity]))
            margins = np.where(bits & _ANGULAR, self.s.margin_rad, self.s.margin_m)
            # a command still accelerating toward a boundary needs more room to stop
            D_eff = self._D_ahead - env.accelerating_extra(G @ v_now, G @ limiter.acceleration, a, j, self.latency_s)
            v, acted = env.project_onto_rows(v, G, env.soft_bounds(D_eff, margins, vmax, a, j, self.latency_s))
            if acted.any():
                reasons |= int(np.bitwise_or.reduce(bits[acted]))
        sg = self.s.singularity
        if sg.enabled and J_inv is not None and np.any(v):
            v, bit = self._singularity(v, state, J_inv)
            reasons |= bit
        self.reasons = reasons
        return v.tolist()

    def _singularity(self, v: np.ndarray, state, J_inv: np.ndarray) -> tuple[np.ndarray, int]:
        """The singularity guard's scale of ``v`` (as in :meth:`constrain`): (v', reason bits)."""
        q_next = np.asarray(state.q, float) + SINGULARITY_PROBE_S * np.matmul(J_inv, v)
        if self._kernels is not None:
            cond_next = self._kernels.ur_condition(self._k_dh, q_next)
        else:
            J_next, _ = self.jac(self.model, q_next)
            try:
                cond_next = float(np.linalg.norm(J_next) * np.linalg.norm(np.linalg.solve(J_next, np.eye(6))))
            except np.linalg.LinAlgError:
                cond_next = math.inf
        sg = self.s.singularity
        k = env.singularity_scale(self.cond, cond_next, sg.lower, sg.hard)
        if k < 1.0:
            return v * k, env.REASON_BITS["singularity"]
        return v, 0

    def _limits_stack(self, limiter) -> np.ndarray:
        """(3,n) the limiter's acceleration, jerk and velocity limits (restacked when they change)."""
        lims = (limiter.max_acceleration, limiter.max_jerk, limiter.max_velocity)
        c = self._k_limits
        if c is None or any(a is not b for a, b in zip(c[0], lims)):
            c = self._k_limits = (lims, np.ascontiguousarray(np.stack(lims), dtype=float))
        return c[1]

    def _constrain_compiled(self, target: list, state, limiter) -> list:
        """:meth:`constrain` with the rows, the soft bounds and the projection in one compiled call."""
        kg = self._kernels
        J_inv = None
        flags = self._k_flags
        b_T_e = state.b_T_e
        if self.twist:
            if self.p0_b is None:
                self.p0_b = b_T_e[:3, 3].copy()
                self._k_p0[:] = self.p0_b
            if self.model is not None:
                J_inv = self._inverse_jacobian(state)
        lim_q = self.joint_limits_rad
        if lim_q is not None and (not self.twist or J_inv is not None):
            flags |= kg.JOINTS | (kg.JOINTS_VIA_JINV if J_inv is not None else 0)
            q, dq = np.asarray(state.q, float), np.asarray(state.dq, float)
        else:
            q = dq = self._k_p0  # unused
        self._k_params[kg.P_LOOKAHEAD] = self.lookahead_s + self._age_s
        m, reasons = kg.constrain_rows(flags, self._k_params, self._k_boxes, b_T_e, self._k_p0,
                                       limiter.velocity, limiter.acceleration, self._limits_stack(limiter),
                                       q, dq, self._k_lim_q, self._k_no_jinv if J_inv is None else J_inv,
                                       np.asarray(target, dtype=float), self._k_G, self._k_D, self._k_D_ahead,
                                       self._k_bits, self._md, self._k_v)
        self._k_m = m
        self._rows = None
        if self.kinematics_problem is not None or (self.model is not None and J_inv is None):
            self.reasons = env.REASON_BITS["joint" if self.kinematics_problem else "singularity"]
            return [0.0] * self.n
        v = self._k_v
        sg = self.s.singularity
        if sg.enabled and J_inv is not None and np.any(v):
            v, bit = self._singularity(v.copy(), state, J_inv)
            reasons |= bit
        self.reasons = reasons
        return v.tolist()

    def check_output(self, out: np.ndarray, limiter) -> np.ndarray:
        """The limiter's output ``out`` (n,), clipped (and the limiter restarted from it) if it
        would carry the robot past a boundary within one period; counts the cycle's reasons."""
        if limiter.limits_hit:
            self.reasons |= env.REASON_BITS["velocity"]
        if self._kernels is not None:
            return self._check_output_compiled(out, limiter)
        rows = self._rows
        if rows is not None and rows[0].shape[0]:
            G, D, bits = rows
            # the distances now: the reading's, less what the commands since covered toward them
            D_now = D - np.maximum(G @ self._last_out, 0.0) * self._age_s
            hard = np.maximum(D_now, 0.0) / self.period_s
            clipped, over = env.scale_into_rows(np.asarray(out, float), G, hard)
            if np.any(over):
                # The clip is held to one period's acceleration from the command before (what the
                # robot had): the deceleration limit always holds.  Within it (the braking curve's
                # last fraction of a mm, a reading one quantum past) it is a "clip"; where the
                # boundary needed more (a late reading, a stall) the robot decelerates at the
                # limit instead and may pass the boundary a little: an "override", counted.
                step = limiter.max_acceleration * self.period_s
                held = np.clip(clipped, self._last_out - step, self._last_out + step)
                if np.any(np.abs(held - clipped) > 1e-12):
                    self.overrides += 1
                else:
                    self.clips += 1
                self.reasons |= int(np.bitwise_or.reduce(bits[over]))
                limiter.reset(held)
                out = limiter.velocity
        self._count()
        self._last_out = np.array(out, dtype=float)
        return out

    def _check_output_compiled(self, out: np.ndarray, limiter) -> np.ndarray:
        if self._k_m:
            kg = self._kernels
            status, bits = kg.check_rows(self._k_G, self._k_D, self._k_bits, self._k_m, out, self._last_out,
                                         limiter.max_acceleration, self.period_s, self._age_s, self._k_held)
            if status != kg.NOTHING:
                if status == kg.OVERRIDE:
                    self.overrides += 1
                else:
                    self.clips += 1
                self.reasons |= bits
                limiter.reset(self._k_held)
                out = limiter.velocity
        self._count()
        self._last_out[:] = out
        return out

    def _count(self) -> None:
        m = self.reasons
        if m:
            for name, bit in env.REASON_BITS.items():
                if m & bit:
                    self.cycles_by_reason[name] += 1

    def summary(self) -> dict:
        return {"cycles_by_reason": dict(self.cycles_by_reason), "overrides": self.overrides, "clips": self.clips,
                "min_distance": {name: round(self.min_distance[bit], 6) for name, bit in env.REASON_BITS.items()
                                 if bit in self.min_distance},
                "condition_number": None if not math.isfinite(self.cond) else round(self.cond, 3),
                "kinematics_problem": self.kinematics_problem}
