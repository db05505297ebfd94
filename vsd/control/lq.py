"""The LQ servo (the course's ``lqr``): optimal gains for the delayed feature-error loop.

Model.  Under an image-based law ``v_c = L^+ u`` each feature-error component obeys
``de/dt = -u + w`` (u: the commanded feature velocity, 1/s times the error's unit; w: the
target's own feature velocity).  Sampled with the control period T, a command computed at step
k acting d periods later (zero-order hold), and the target's motion taken off by feed-forward
(``u = u_fb + w``, exact for the constant-velocity target model, ``w`` predicted to when the
command acts for the constant-acceleration one), the regulated loop is the delayed integrator::

    x[k] = [e[k], u_fb[k-1], ..., u_fb[k-d]]          (d + 1 states)
    e[k+1] = e[k] - T u_fb[k-d],   u_fb[k-i+1] shifts down the chain

With the cost ``sum q e^2 + r u_fb^2`` the discrete algebraic Riccati equation (solved by
``scipy.linalg.solve_discrete_are``) gives ``u_fb[k] = -K x[k]``, i.e.
``u_fb[k] = lambda e[k] - sum_i c_i u_fb[k-i]`` with ``lambda = -K[0]`` (1/s) the gain on the
fresh error and ``c_i = K[i]`` (no unit) on the commands still in flight.

Relation to the delay-aware bound (vsd/control/gains.py).  The bound
``lambda T <= d^d / (d+1)^(d+1)`` is the largest proportional gain for which the loop with d
periods of delay does not ring.  The LQ law also feeds back the commands in flight (a Smith
predictor's terms), which damps more: for small r it reaches the dead-beat gain ``lambda = 1/T``,
above that bound for every d >= 1.  :func:`design` never returns that: when lambda exceeds the
bound it raises r (bisection on log r, a new Riccati solution each time) until lambda is at or
under the bound, so the LQ servo is never more aggressive on a fresh error than the clamped
proportional law, and it is still the optimal law of its (larger) r.  ``LQDesign.r_used`` says
which r that was.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vsd.control.gains import oscillation_free_gain_bound


def delayed_integrator(period_s: float, delay_periods: int) -> tuple[np.ndarray, np.ndarray]:
    """(A (d+1, d+1), B (d+1, 1)) of the model above."""
    d = int(delay_periods)
    if d < 0 or not period_s > 0.0:
        raise ValueError(f"need period_s > 0 and delay_periods >= 0, got {period_s}, {delay_periods}")
    n = d + 1
    A = np.zeros((n, n))
    B = np.zeros((n, 1))
    A[0, 0] = 1.0
    if d == 0:
        B[0, 0] = -period_s
    else:
        A[0, d] = -period_s  # the oldest command in flight acts now
        B[1, 0] = 1.0  # this command enters the chain
        for i in range(2, n):
            A[i, i - 1] = 1.0
    return A, B


def lq_gain(period_s: float, delay_periods: int, q_error: float, r_command: float) -> np.ndarray:
    """(d+1,) K with ``u_fb = -K x`` for the cost weights q (on e^2) and r (on u_fb^2), > 0
    (``-K[0]`` is the gain lambda, 1/s)."""
    if not (q_error > 0.0 and r_command > 0.0):
        raise ValueError(f"LQ weights must be > 0, got q = {q_error}, r = {r_command}")
    A, B = delayed_integrator(period_s, delay_periods)
    n = A.shape[0]
    Q = np.zeros((n, n))
    Q[0, 0] = q_error
    # a tiny weight on the commands in flight keeps the Riccati problem's Q positive definite
    # (detectability of every state); it changes K by far less than rounding in practice
    Q[1:, 1:] = np.eye(n - 1) * q_error * 1e-12
    R = np.array([[r_command]])
    # imported here: only a run with the LQ servo loads scipy (and its BLAS threads) in the
    # control process
    import scipy.linalg  # noqa: PLC0415

    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return K.reshape(-1)


@dataclass(frozen=True)
class LQDesign:
    """``K`` (d+1,): the Riccati gains (``u_fb = -K x``); ``gain`` = lambda = -K[0] (1/s);
    ``in_flight`` = K[1:], the weights of the commands in flight; ``bound``: the delay-aware bound (1/s) it
    was held to; ``r_used``: the command weight after raising it (= the requested r when the
    bound did not bind); ``clamped``: whether it had to."""

    K: np.ndarray
    in_flight: np.ndarray
    period_s: float
    delay_periods: int
    gain: float
    bound: float
    r_used: float
    clamped: bool


def design(period_s: float, delay_periods: int, q_error: float, r_command: float) -> LQDesign:
    """The LQ gains for this loop, held to the delay-aware bound (module docstring)."""
    d = int(delay_periods)
    bound = oscillation_free_gain_bound(period_s, d * period_s)
    K = lq_gain(period_s, d, q_error, r_command)
    if -K[0] <= bound:
        return LQDesign(K=K, in_flight=K[1:].copy(), period_s=period_s, delay_periods=d,
                        gain=float(-K[0]), bound=bound, r_used=r_command, clamped=False)

    def too_high(log_r: float) -> bool:  # lambda falls as r grows
        return -lq_gain(period_s, d, q_error, float(np.exp(log_r)))[0] > bound

    lo, hi = np.log(r_command), np.log(r_command) + 1.0
    while too_high(hi):
        lo, hi = hi, hi + 2.0 * (hi - lo)
    while hi - lo > 1e-4:  # r to 0.01 %: lambda within about 0.01 % under the bound
        mid = 0.5 * (lo + hi)
        if too_high(mid):
            lo = mid
        else:
            hi = mid
    r_used = float(np.exp(hi))
    K = lq_gain(period_s, d, q_error, r_used)
    return LQDesign(K=K, in_flight=K[1:].copy(), period_s=period_s, delay_periods=d,
                    gain=float(-K[0]), bound=bound, r_used=r_used, clamped=True)


def feedback(dsn: LQDesign, error: np.ndarray, in_flight: list) -> np.ndarray:
    """``u_fb = lambda e - sum_i c_i u_fb[k-i]``: ``error`` (m,), ``in_flight`` the d previous
    feedback commands newest first (each (m,), or fewer right after a start: missing ones are 0)."""
    u = dsn.gain * np.asarray(error, float)
    for c, u_prev in zip(dsn.in_flight, in_flight):
        u = u - c * u_prev
    return u


def closed_loop_matrix(dsn: LQDesign) -> np.ndarray:
    """(d+1, d+1) ``A - B K`` of the design (its spectral radius < 1: stable)."""
    A, B = delayed_integrator(dsn.period_s, dsn.delay_periods)
    return A - B @ dsn.K.reshape(1, -1)
