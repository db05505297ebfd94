"""A Kalman observer of the target's motion in the robot base frame b (the course's ``lqe``).

State (derivative-major, 6 axes each): translation ``b_p_o`` (m) and a rotation vector
``delta`` (rad, about b's axes) with their first (and for the constant-acceleration model second)
time derivatives::

    x = [p(3), delta(3), v(3), w(3) (, a(3), alpha(3))]      n = 12 (CV) or 18 (CA)

The orientation is ``b_R_o = exp([delta]x) R_ref``: ``delta`` is a small base-frame rotation
about a reference ``R_ref`` that is folded in (and ``delta`` zeroed) after every update, so the
filter stays linear (a multiplicative, error-state Kalman filter for the rotation); ``w`` is the
target's angular velocity in b.

Process model per axis (white noise of the highest derivative with spectral density ``q``,
discretised exactly over ``dt``): constant velocity ``F = [[1, dt], [0, 1]]``, constant
acceleration ``F = [[1, dt, dt^2/2], [0, 1, dt], [0, 0, 1]]``.

Latency: a measurement is the pose at its capture time.  The filter keeps its posterior at the
last capture time; a new measurement predicts that posterior to its capture time, updates it
(after the gate), and :meth:`TargetObserver.predict` gives the estimate at any later time (the
control cycle's now) without changing the posterior.

Gating: the position innovation's squared Mahalanobis distance ``y^T S^-1 y`` above
``gate_chi2`` (chi-square, 3 degrees of freedom) rejects the measurement; rejects are counted.
Position only: the tilt of a small planar target is the least reliable part of a PnP pose, its
spread is about twice what the first-order covariance says (4 points, 0.5 px: 86 vs 42 mrad
measured), and a wrong detection (a shifted or swapped point) shows in the position anyway.  After
``max_consecutive_rejects`` rejects in a row the target really moved (a step): the filter
starts again from the measurement.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from vsd.geometry.camera import transform_points
from vsd.geometry.se3 import rot_from_thetau, skew, thetau_from_rot

MODELS = ("constant_velocity", "constant_acceleration")
#: chi-square quantile, 3 degrees of freedom, P = 0.999: a correct measurement is rejected once in 1000
GATE_CHI2_3DOF_999 = 16.266
MAX_GAP_S = 0.5  # a gap between measurements longer than this: start again (as the low-pass estimate)


def model_order(model: str) -> int:
    """Derivatives per axis kept in the state, counting the value: 2 (CV) or 3 (CA)."""
    if model not in MODELS:
        raise ValueError(f"unknown target model {model!r} (known: {', '.join(MODELS)})")
    return 2 if model == "constant_velocity" else 3


def axis_transition(order: int, dt: float) -> np.ndarray:
    """(order, order) transition of one axis over ``dt`` (s)."""
    F = np.eye(order)
    F[0, 1] = dt
    if order == 3:
        F[0, 2] = 0.5 * dt * dt
        F[1, 2] = dt
    return F


def axis_process_noise(order: int, dt: float) -> np.ndarray:
    """(order, order) discrete process noise of one axis over ``dt`` for a unit spectral density
    of the highest derivative's white noise (the exact integral, not a first-order guess)."""
    if order == 2:
        return np.array([[dt**3 / 3.0, dt**2 / 2.0], [dt**2 / 2.0, dt]])
    return np.array([[dt**5 / 20.0, dt**4 / 8.0, dt**3 / 6.0],
                     [dt**4 / 8.0, dt**3 / 3.0, dt**2 / 2.0],
                     [dt**3 / 6.0, dt**2 / 2.0, dt]])


def _kron_eye6(A: np.ndarray, diag6: np.ndarray | None = None) -> np.ndarray:
    """``np.kron(A, np.diag(diag6))`` (``np.eye(6)`` when None) built directly, the same
    products (block (i, j) is ``A[i, j] * diag6`` on its diagonal, exact zeros elsewhere);
    np.kron costs ~35 us a call here, this ~5 us (the observer's update calls it twice)."""
    k = A.shape[0]
    m = 6 * k
    out = np.zeros((m, m))
    flat = out.reshape(-1)  # a view: block (i, j)'s diagonal is every (m + 1)th element from 6 i m + 6 j
    for i in range(k):
        for j in range(k):
            a = float(A[i, j])
            if a != 0.0 or diag6 is not None:
                start = 6 * i * m + 6 * j
                flat[start:start + 5 * (m + 1) + 1:m + 1] = a if diag6 is None else a * diag6
    return out


def transition(order: int, dt: float) -> np.ndarray:
    """(6 order, 6 order) transition of the full state (derivative-major layout)."""
    return _kron_eye6(axis_transition(order, dt))


def propagate_state(x: np.ndarray, order: int, dt: float) -> np.ndarray:
    """``transition(order, dt) @ x`` written out (a new (6 order,) array): value, derivative
    (and second derivative) blocks of 6; the same terms, summed in the matmul's order."""
    out = x.copy()
    if order == 2:
        out[:6] = x[:6] + dt * x[6:12]
    else:
        out[:6] = x[:6] + dt * x[6:12] + (0.5 * dt * dt) * x[12:18]
        out[6:12] = x[6:12] + dt * x[12:18]
    return out


def process_noise(order: int, dt: float, q_translation: float, q_rotation: float) -> np.ndarray:
    """(6 order, 6 order) process noise; ``q_translation`` in m^2/s^(2 order - 1), ``q_rotation``
    in rad^2/s^(2 order - 1) (spectral densities of the highest derivative's white noise)."""
    q = np.array([q_translation] * 3 + [q_rotation] * 3)
    return _kron_eye6(axis_process_noise(order, dt), q)


def pose_covariance_from_pixels(K: np.ndarray, c_T_o: np.ndarray, points_o: np.ndarray,
                                pixel_noise_px: float) -> np.ndarray:
    """(6,6) covariance, in the camera frame, of a pose fitted to ``points_o`` (N,3) seen at
    ``c_T_o`` through ``K`` when each image coordinate has the noise ``pixel_noise_px`` (1 sigma):
    ``sigma^2 (J^T J)^-1``, J (2N,6) the image motion per pose change (position of o's origin
    in c, m; rotation about c's axes at o's origin, rad) -- the first-order covariance of a
    least-squares PnP.  Raises ValueError for a degenerate view (J of rank < 6)."""
    p_c = transform_points(c_T_o, points_o)
    rp = p_c - c_T_o[:3, 3]  # the points about o's origin, camera axes
    J = np.zeros((2 * len(p_c), 6))
    fx, fy = K[0, 0], K[1, 1]
    for i, (X, Y, Z) in enumerate(p_c):
        d = np.array([[fx / Z, 0.0, -fx * X / Z**2], [0.0, fy / Z, -fy * Y / Z**2]])  # d uv / d p_c
        J[2 * i:2 * i + 2, :3] = d
        J[2 * i:2 * i + 2, 3:] = -d @ skew(rp[i])  # d p_c / d theta = -[r]x
    JtJ = J.T @ J
    if np.linalg.matrix_rank(JtJ) < 6:
        raise ValueError("degenerate view: the pose is not observable from these points")
    return pixel_noise_px**2 * np.linalg.inv(JtJ)


def covariance_in_base(b_R_c: np.ndarray, C_c: np.ndarray) -> np.ndarray:
    """(6,6) a pose covariance in the camera frame (position, rotation) turned into the base
    frame of camera orientation ``b_R_c`` (both blocks rotate with it)."""
    G = np.zeros((6, 6))
    G[:3, :3] = G[3:, 3:] = b_R_c
    return G @ C_c @ G.T


@dataclass(frozen=True)
class ObserverParams:
    """``model``: one of :data:`MODELS`; ``q_translation`` / ``q_rotation``: process-noise spectral
    densities (see :func:`process_noise`); ``gate_chi2``: the innovation gate (0: no gate);
    ``max_consecutive_rejects``: rejects in a row after which the filter restarts at the
    measurement; ``initial_velocity_sigma`` (m/s and rad/s) and ``initial_acceleration_sigma``
    (m/s^2 and rad/s^2): the prior of the derivatives at a (re)start."""

    model: str = "constant_velocity"
    q_translation: float = 1e-3
    q_rotation: float = 1e-4
    gate_chi2: float = GATE_CHI2_3DOF_999
    max_consecutive_rejects: int = 3
    initial_velocity_sigma: float = 0.5
    initial_acceleration_sigma: float = 2.0


@dataclass(frozen=True)
class TargetEstimate:
    """The observer at time ``t_s``: ``b_T_o`` (4,4), ``v`` (3,) m/s and ``w`` (3,) rad/s in b,
    ``a`` (3,) m/s^2 (zero for CV), ``P`` (n,n) the state covariance (layout in the module
    docstring; the rotation entries are about the pose's own orientation).

    ``P`` is propagated when first read (F P F^T + Q, ~0.2 ms: the control step reads only the
    pose and ``v`` every cycle), from the posterior as it was at the prediction."""

    t_s: float
    b_T_o: np.ndarray
    v: np.ndarray
    w: np.ndarray
    a: np.ndarray
    #: (P,) or, to propagate when read, (posterior P (copy), order, dt, q_translation, q_rotation)
    _P_from: tuple = field(repr=False, compare=False)

    @property
    def P(self) -> np.ndarray:
        src = self._P_from
        if len(src) > 1:
            P, order, dt, q_t, q_r = src
            F = transition(order, dt)
            src = (F @ P @ F.T + process_noise(order, dt, q_t, q_r),)
            object.__setattr__(self, "_P_from", src)
        return src[0]


def _pose(x: np.ndarray, R_ref: np.ndarray) -> np.ndarray:
    """(4,4) ``[exp([delta]x) R_ref, p]`` of a state ``x`` (p = x[:3], delta = x[3:6]): what
    ``rot_from_thetau(delta) @ R_ref`` gives, the same Rodrigues terms on Python floats (the
    numpy form is ~30 us a call, this ~5 us; equal to rounding)."""
    p0, p1, p2, t0, t1, t2 = x[:6].tolist()
    theta = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
    if theta < 1e-12:
        s, c, u0, u1, u2 = 1.0, 0.0, t0, t1, t2  # I + [delta]x (rot_from_thetau's small angle)
    else:
        s, c, u0, u1, u2 = math.sin(theta), 1.0 - math.cos(theta), t0 / theta, t1 / theta, t2 / theta
    # I + s K + c K K, K = [u]x
    R = [[1.0 - c * (u1 * u1 + u2 * u2), -s * u2 + c * u0 * u1, s * u1 + c * u0 * u2],
         [s * u2 + c * u0 * u1, 1.0 - c * (u0 * u0 + u2 * u2), -s * u0 + c * u1 * u2],
         [-s * u1 + c * u0 * u2, s * u0 + c * u1 * u2, 1.0 - c * (u0 * u0 + u1 * u1)]]
    B = R_ref.tolist()
    rows = [[r[0] * B[0][k] + r[1] * B[1][k] + r[2] * B[2][k] for k in range(3)] for r in R]
    return np.array([rows[0] + [p0], rows[1] + [p1], rows[2] + [p2], [0.0, 0.0, 0.0, 1.0]])


class TargetObserver:
    """The Kalman filter of the module docstring.  Not thread-safe: one control thread owns it."""

    def __init__(self, params: ObserverParams):
        self.params = params
        self.order = model_order(params.model)
        self.n = 6 * self.order
        self.H = np.zeros((6, self.n))
        self.H[:, :6] = np.eye(6)
        self.accepted = 0
        self.rejected = 0
        self.restarts = 0
        self.last_nis = float("nan")  # normalized innovation squared of the last measurement
        self._consecutive = 0
        self.reset()

    def reset(self) -> None:
        """Forget the target (the next measurement starts the filter)."""
        self.t_s: float | None = None
        self.x = np.zeros(self.n)
        self.P = np.zeros((self.n, self.n))
        self.R_ref = np.eye(3)

    @property
    def initialised(self) -> bool:
        return self.t_s is not None

    def _start(self, t_s: float, b_T_o: np.ndarray, R_meas: np.ndarray) -> None:
        p = self.params
        self.t_s = t_s
        self.x[:] = 0.0
        self.x[:3] = b_T_o[:3, 3]
        self.R_ref = b_T_o[:3, :3].copy()
        self.P[:] = 0.0
        self.P[:6, :6] = R_meas
        self.P[6:12, 6:12] = np.eye(6) * p.initial_velocity_sigma**2
        if self.order == 3:
            self.P[12:, 12:] = np.eye(6) * p.initial_acceleration_sigma**2
        self._consecutive = 0

    def _propagate(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        F = transition(self.order, dt)
        Q = process_noise(self.order, dt, self.params.q_translation, self.params.q_rotation)
        return F @ self.x, F @ self.P @ F.T + Q

    def update(self, capture_s: float, b_T_o: np.ndarray, R_meas: np.ndarray) -> bool:
        """One measurement: the target pose ``b_T_o`` (4,4) captured at ``capture_s`` (s) with
        covariance ``R_meas`` (6,6; position m^2, rotation rad^2, base frame).  Returns True
        when it was used (accepted or a restart), False when the gate rejected it or it is not
        newer than the last one (latency reorders nothing: older measurements are dropped)."""
        if not (np.all(np.isfinite(b_T_o)) and np.all(np.isfinite(R_meas))):
            self.rejected += 1
            return False
        if self.t_s is None or capture_s - self.t_s > MAX_GAP_S:
            self._start(capture_s, b_T_o, R_meas)
            self.accepted += 1
            return True
        dt = capture_s - self.t_s
        if dt <= 0.0:
            return False
        x, P = self._propagate(dt)
        R_pred = rot_from_thetau(x[3:6]) @ self.R_ref
        y = np.concatenate([b_T_o[:3, 3] - x[:3], thetau_from_rot(b_T_o[:3, :3] @ R_pred.T)])
        S = P[:6, :6] + R_meas
        try:
            np.linalg.cholesky(S)
        except np.linalg.LinAlgError:
            self.rejected += 1
            return False
        nis = float(y[:3] @ np.linalg.solve(S[:3, :3], y[:3]))  # the gate's: position (module doc)
        self.last_nis = nis
        gate = self.params.gate_chi2
        if gate > 0.0 and nis > gate:
            self._consecutive += 1
            if self._consecutive >= self.params.max_consecutive_rejects:
                self.restarts += 1  # not a reject: this measurement is used
                self._start(capture_s, b_T_o, R_meas)
                return True
            self.rejected += 1
            return False
        self._consecutive = 0
        # K = P H^T S^-1 (H selects the first 6 states); Joseph form keeps P symmetric positive
        PHt = P[:, :6]
        K = np.linalg.solve(S, PHt.T).T
        x = x + K @ y
        IKH = np.eye(self.n)
        IKH[:, :6] -= K
        P = IKH @ P @ IKH.T + K @ R_meas @ K.T
        # fold the rotation increment into the reference (its covariance is kept: first order)
        self.R_ref = rot_from_thetau(x[3:6]) @ self.R_ref
        x[3:6] = 0.0
        self.x, self.P, self.t_s = x, 0.5 * (P + P.T), capture_s
        self.accepted += 1
        return True

    def predict(self, t_s: float) -> TargetEstimate | None:
        """The estimate at ``t_s`` (s; normally the control cycle's now, after the last capture);
        None before the first measurement.  The posterior is not changed."""
        if self.t_s is None:
            return None
        dt = t_s - self.t_s
        # the state term by term (propagate_state); the covariance when read (TargetEstimate.P)
        if dt > 0.0:
            x = propagate_state(self.x, self.order, dt)
            P_from = (self.P.copy(), self.order, dt, self.params.q_translation, self.params.q_rotation)
        else:
            x, P_from = self.x, (self.P,)
        T = _pose(x, self.R_ref)
        a = x[12:15].copy() if self.order == 3 else np.zeros(3)
        return TargetEstimate(t_s=t_s, b_T_o=T, v=x[6:9].copy(), w=x[9:12].copy(), a=a, _P_from=P_from)

    def export_into(self, out: np.ndarray) -> None:
        """The posterior into ``out`` (25,): its time (s), b_p_o (3, m), b_thetau_o (3, rad), v (3),
        w (3), and the 1-sigma of those 12 states (NaN before the first measurement).  Written only
        when the posterior changed (the control thread calls it every cycle)."""
        if self.t_s is None:
            out[:] = np.nan
            return
        if out[0] == self.t_s:
            return
        out[0] = self.t_s
        out[1:4] = self.x[:3]
        out[4:7] = thetau_from_rot(rot_from_thetau(self.x[3:6]) @ self.R_ref)
        out[7:13] = self.x[6:12]
        out[13:25] = np.sqrt(np.maximum(np.diag(self.P)[:12], 0.0))

    def counters(self) -> dict:
        """Plain values for telemetry: measurements accepted, rejected by the gate, restarts,
        and the last normalized innovation squared."""
        return {"accepted": self.accepted, "rejected": self.rejected, "restarts": self.restarts,
                "last_nis": self.last_nis}
