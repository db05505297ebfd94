"""Kinematic model of a UR arm as its controller moves it, one control cycle at a time.

The state is the joint vector ``q`` (6,) rad and ``dq`` (6,) rad/s; the TCP pose and twist
follow from forward kinematics and the Jacobian, so ``actual_q`` and ``actual_TCP_pose``
always agree.  Motions (what the URScript functions do, modelled):

- ``speedl(xd, a)``: the base-frame TCP twist ramps toward ``xd`` (linear part at ``a`` m/s^2,
  angular at ``a`` rad/s^2, by vector norm) and is then held -- the velocity is latched.
- ``speedj(qd, a)``: the same in joint space.
- ``stopl(a)`` / ``stopj(a)``: decelerate the TCP twist / the joints to rest; ``done`` after.
- ``servol(pose, lookahead)`` / ``servoj(q, lookahead)``: first-order tracking of a held target
  with time constant ``lookahead`` (0.03..0.2 s).
- ``movel(pose, v, a)`` / ``movej(q, v, a)``: trapezoidal profile along a line (with a
  proportional rotation) / synchronised in joint space; ``done`` when it arrives.

The joint speeds are capped by the model's joint speed limits (the whole motion is scaled,
like the controller's speed scaling).  Leaving the joint position limits raises
``JointLimit``; the controller turns that into a protective stop.
"""

from __future__ import annotations

import math

import numpy as np

from vsd.geometry.se3 import hom, rot_from_thetau, thetau_from_rot

from .kinematics import URModel, forward, jacobian, pose_error


class JointLimit(Exception):
    """A joint would leave its position range."""


def _limit_norm(dv: np.ndarray, max_step: float) -> np.ndarray:
    n = float(np.linalg.norm(dv))
    if n > max_step > 0.0:
        return dv * (max_step / n)
    return dv


def trapezoid(distance: float, v_max: float, a_max: float) -> tuple[float, float, float]:
    """(t_acc, t_cruise, v_peak) of a rest-to-rest trapezoidal profile over ``distance``."""
    if distance <= 0.0:
        return 0.0, 0.0, 0.0
    t_acc = v_max / a_max
    d_acc = 0.5 * a_max * t_acc * t_acc
    if 2.0 * d_acc >= distance:  # triangular
        t_acc = math.sqrt(distance / a_max)
        return t_acc, 0.0, a_max * t_acc
    return t_acc, (distance - 2.0 * d_acc) / v_max, v_max


def trapezoid_position(t: float, prof: tuple[float, float, float], a_max: float, distance: float) -> float:
    t_acc, t_cruise, v_peak = prof
    if t <= 0.0:
        return 0.0
    if t < t_acc:
        return 0.5 * a_max * t * t
    d_acc = 0.5 * a_max * t_acc * t_acc
    if t < t_acc + t_cruise:
        return d_acc + v_peak * (t - t_acc)
    td = t - t_acc - t_cruise
    if td < t_acc:
        return d_acc + v_peak * t_cruise + v_peak * td - 0.5 * a_max * td * td
    return distance


class ArmModel:
    """One UR arm.  Call ``step(dt)`` once per control cycle."""

    def __init__(self, model: URModel, q0: np.ndarray, flange_T_tcp: np.ndarray | None = None):
        self.model = model
        self.flange_T_tcp = np.eye(4) if flange_T_tcp is None else flange_T_tcp
        self.q = np.array(q0, dtype=float)
        self.dq = np.zeros(6)
        self.ddq = np.zeros(6)
        self.q_min = np.array([lo for lo, _ in model.q_limits])
        self.q_max = np.array([hi for _, hi in model.q_limits])
        self.qd_max = np.array(model.joint_speed_max)
        self.motion: str | None = None  # speedl speedj stopl stopj servol servoj movel movej
        self.done = True  # the current blocking motion has finished
        self.progress = 0.0  # 0..1 of a movel/movej
        self.speed_scaling = 1.0
        self._p: dict = {}
        self.v_tcp = np.zeros(6)  # base-frame TCP twist commanded by the Cartesian modes
        self._refresh()

    # -- state --------------------------------------------------------------------------
    def _refresh(self) -> None:
        self.J, self.b_T_tcp = jacobian(self.model, self.q, self.flange_T_tcp)
        self.tcp_speed = self.J @ self.dq

    @property
    def b_T_flange(self) -> np.ndarray:
        return forward(self.model, self.q)

    def tcp_pose_vector(self) -> np.ndarray:
        """[x, y, z, rx, ry, rz] (m, rotation vector rad) of the TCP in the base frame."""
        T = self.b_T_tcp
        return np.concatenate([T[:3, 3], thetau_from_rot(T[:3, :3])])

    @staticmethod
    def pose_from_vector(p: np.ndarray) -> np.ndarray:
        return hom(rot_from_thetau(np.asarray(p[3:], float)), p[:3])

    def is_steady(self) -> bool:
        return float(np.max(np.abs(self.dq))) < 1e-4

    # -- commands -----------------------------------------------------------------------
    def speedl(self, xd: np.ndarray, a: float) -> None:
        if self.motion != "speedl":
            self.v_tcp = self.tcp_speed.copy()
        self.motion, self.done = "speedl", True
        self._p = {"target": np.asarray(xd, float), "a": max(float(a), 1e-6)}

    def speedj(self, qd: np.ndarray, a: float) -> None:
        self.motion, self.done = "speedj", True
        self._p = {"target": np.asarray(qd, float), "a": max(float(a), 1e-6)}

    def stopl(self, a: float) -> None:
        if self.motion not in ("speedl", "stopl"):
            self.v_tcp = self.tcp_speed.copy()
        self.motion, self.done = "stopl", False
        self._p = {"a": max(float(a), 1e-6)}

    def stopj(self, a: float) -> None:
        self.motion, self.done = "stopj", False
        self._p = {"a": max(float(a), 1e-6)}

    def servol(self, b_T_goal: np.ndarray, lookahead_s: float) -> None:
        self.motion, self.done = "servol", True
        self._p = {"goal": b_T_goal, "tau": min(max(float(lookahead_s), 0.03), 0.2)}

    def servoj(self, q_goal: np.ndarray, lookahead_s: float) -> None:
        self.motion, self.done = "servoj", True
        self._p = {"goal": np.asarray(q_goal, float), "tau": min(max(float(lookahead_s), 0.03), 0.2)}

    def movel(self, b_T_goal: np.ndarray, v: float, a: float) -> None:
        T0 = self.b_T_tcp.copy()
        dp = b_T_goal[:3, 3] - T0[:3, 3]
        rot = thetau_from_rot(T0[:3, :3].T @ b_T_goal[:3, :3])  # in the start tool frame
        length, angle = float(np.linalg.norm(dp)), float(np.linalg.norm(rot))
        # The profile runs over the translation; a pure rotation runs over the angle (v, a
        # then read as rad/s, rad/s^2), which is what the controller does for such moves.
        dist = length if length > 1e-6 else angle
        v, a = max(float(v), 1e-6), max(float(a), 1e-6)
        self.motion, self.done, self.progress = "movel", dist <= 0.0, 0.0
        self._p = {"T0": T0, "dp": dp, "rot": rot, "dist": dist, "v": v, "a": a,
                   "prof": trapezoid(dist, v, a), "t": 0.0}

    def movej(self, q_goal: np.ndarray, v: float, a: float) -> None:
        q0 = self.q.copy()
        dq = np.asarray(q_goal, float) - q0
        dist = float(np.max(np.abs(dq)))
        v, a = max(float(v), 1e-6), max(float(a), 1e-6)
        self.motion, self.done, self.progress = "movej", dist <= 0.0, 0.0
        self._p = {"q0": q0, "dq": dq, "dist": dist, "v": v, "a": a,
                   "prof": trapezoid(dist, v, a), "t": 0.0}

    def hard_stop(self, a_joint: float) -> None:
        """A safety stop: decelerate the joints at ``a_joint`` rad/s^2, cancelling any motion."""
        self.stopj(a_joint)

    # -- one control cycle --------------------------------------------------------------
    def step(self, dt: float) -> None:
        qd_des = self._joint_velocity(dt)
        # Controller speed scaling: never exceed a joint's speed limit, keep the direction.
        ratio = float(np.max(np.abs(qd_des) / self.qd_max))
        self.speed_scaling = 1.0
        if ratio > 1.0:
            qd_des = qd_des / ratio
            self.speed_scaling = 1.0 / ratio
            if self.motion == "speedl":
                self.v_tcp = self.v_tcp / ratio
        q_new = self.q + qd_des * dt
        if np.any(q_new < self.q_min) or np.any(q_new > self.q_max):
            j = int(np.argmax(np.maximum(self.q_min - q_new, q_new - self.q_max)))
            self.dq[:] = 0.0
            raise JointLimit(f"joint {j} position limit ({math.degrees(q_new[j]):.1f} deg)")
        self.ddq = (qd_des - self.dq) / dt
        self.dq = qd_des
        self.q = q_new
        self._refresh()

    def _joint_velocity(self, dt: float) -> np.ndarray:
        m, p = self.motion, self._p
        if m is None:
            return np.zeros(6)
        if m in ("speedl", "stopl"):
            target = p["target"] if m == "speedl" else np.zeros(6)
            dv = target - self.v_tcp
            step = p["a"] * dt
            dv[:3] = _limit_norm(dv[:3], step)
            dv[3:] = _limit_norm(dv[3:], step)
            self.v_tcp = self.v_tcp + dv
            if m == "stopl" and not np.any(self.v_tcp):
                self.done, self.motion = True, None
                return np.zeros(6)
            return self._solve(self.v_tcp)
        if m in ("speedj", "stopj"):
            target = p["target"] if m == "speedj" else np.zeros(6)
            dq = target - self.dq
            step = p["a"] * dt
            dq = np.clip(dq, -step, step)
            qd = self.dq + dq
            if m == "stopj" and not np.any(qd):
                self.done, self.motion = True, None
            return qd
        if m == "servol":
            e = pose_error(self.b_T_tcp, p["goal"])
            return self._solve(e / p["tau"])
        if m == "servoj":
            return (p["goal"] - self.q) / p["tau"]
        if m == "movel":
            p["t"] += dt
            s = trapezoid_position(p["t"], p["prof"], p["a"], p["dist"])
            frac = 1.0 if p["dist"] <= 0.0 else s / p["dist"]
            self.progress = frac
            T0 = p["T0"]
            goal = hom(T0[:3, :3] @ rot_from_thetau(p["rot"] * frac), T0[:3, 3] + p["dp"] * frac)
            qd = self._solve(pose_error(self.b_T_tcp, goal) / dt)
            if frac >= 1.0:
                self.done, self.motion = True, None
            return qd
        if m == "movej":
            p["t"] += dt
            s = trapezoid_position(p["t"], p["prof"], p["a"], p["dist"])
            frac = 1.0 if p["dist"] <= 0.0 else s / p["dist"]
            self.progress = frac
            qd = (p["q0"] + p["dq"] * frac - self.q) / dt
            if frac >= 1.0:
                self.done, self.motion = True, None
            return qd
        raise AssertionError(m)

    def _solve(self, v_tcp: np.ndarray) -> np.ndarray:
        """Joint velocities for a base-frame TCP twist (damped near singularities)."""
        J = self.J
        JJt = J @ J.T
        return J.T @ np.linalg.solve(JJt + 1e-6 * np.eye(6), v_tcp)
