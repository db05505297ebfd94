"""The safety envelope as pure functions: boundaries become linear limits on the command.

Every boundary (a face of the tool's workspace box, a keep-out box, the maximum tool tilt, the
maximum distance from the start pose, a joint position limit) is one *row*: a direction ``g``
in the command space (n,) and the distance ``d`` to the boundary along it (m or rad; <= 0 at
or past it).  ``g . v`` is the rate at which command ``v`` closes that distance (m/s or rad/s).

Two bounds per row:

* ``soft`` (for the limiter's *target*): the speed toward the boundary from which a
  jerk-limited stop still fits in ``d`` (:func:`braking_speed`, with the limiter's own
  acceleration and jerk, so ruckig's deceleration stays within its limits), and inside the soft
  margin also the axis' maximum velocity scaled by ``d / margin``; zero at the boundary: the
  component into it is removed, motion along and away from it stays.
* ``hard`` (for the limiter's *output*, a last check): ``max(d, 0) / period``: no command may
  carry the tool past the boundary within one period.  The braking curve keeps it inactive in
  normal operation; when it acts, the deceleration limit is not guaranteed (it is counted).

Frames and units: the tool point is the origin of ``b_T_e`` (the TCP), twists are
``[v (m/s) of the TCP point, w (rad/s)]`` in the base frame b (what speedL takes); joint rows
act on joint velocities (rad/s) through the inverse Jacobian's rows.
"""

from __future__ import annotations

import math

import numpy as np

#: reason names, in the order of their bits in :data:`REASON_BITS`
REASONS = ("velocity", "workspace", "keepout", "tilt", "distance", "joint", "singularity")
REASON_BITS = {name: 1 << i for i, name in enumerate(REASONS)}


#: time constant (s) of the return from past a boundary (a negative bound: the command moves back)
RESTORE_S = 0.1


def reason_names(mask: int) -> list[str]:
    """The reason names set in bit mask ``mask`` (REASONS order)."""
    return [name for name, bit in REASON_BITS.items() if mask & bit]


def stop_distance(v: float, a: float, j: float, latency_s: float) -> float:
    """An upper bound (m or rad) on the distance a jerk-limited stop from speed ``v`` >= 0 at
    zero acceleration takes with acceleration limit ``a`` and jerk limit ``j``, decided
    ``latency_s`` before it starts: v (a/j + latency) + v^2 / (2a) (the exact distance is
    v^2/(2a) + v a/(2j) once v >= a^2/j).  A stop that begins while still accelerating toward
    the boundary needs more; the output check is the backstop for that (it counts when it acts)."""
    return v * (a / j + latency_s) + v * v / (2.0 * a)


def braking_speed(d: float, a: float, j: float, latency_s: float) -> float:
    """The largest speed v >= 0 with ``stop_distance(v, a, j, latency_s) <= d`` (0 if none)."""
    if not d > 0.0:
        return 0.0
    T = a / j + latency_s
    return a * (math.sqrt(T * T + 2.0 * d / a) - T)


def soft_bound(d: float, margin: float, v_max: float, a: float, j: float, latency_s: float) -> float:
    """The target's allowed speed toward a boundary at distance ``d``: the braking speed, and in
    the soft margin (``d < margin``) at most ``v_max * d / margin``; past it (d < 0) negative:
    the command must move back out, at d / RESTORE_S."""
    if d < 0.0:
        return max(d / RESTORE_S, -v_max)  # past it: back out
    b = braking_speed(d, a, j, latency_s)
    if d < margin:
        b = min(b, v_max * d / margin)
    return b


def accelerating_extra(v: np.ndarray, a0: np.ndarray, a: np.ndarray, j: np.ndarray, latency_s: float) -> np.ndarray:
    """The extra stopping distance (m,) when the command still accelerates toward the boundary
    at ``a0`` > 0 (speed ``v`` >= 0 toward it): the acceleration ramps down in a0/j while the
    speed grows by a0^2/(2j) (per row; zero where a0 <= 0).  Subtracted from the distance before
    the braking speed is taken, so a stop that begins while accelerating still fits."""
    a0 = np.maximum(a0, 0.0)
    v = np.maximum(v, 0.0)
    v_peak = v + a0 * a0 / (2.0 * j)
    ramp = v_peak * a0 / j
    T = a / j + latency_s
    return ramp + (v_peak - v) * T + (v_peak * v_peak - v * v) / (2.0 * a)


def soft_bounds(d: np.ndarray, margin: np.ndarray, v_max: np.ndarray, a: np.ndarray, j: np.ndarray,
                latency_s: float) -> np.ndarray:
    """:func:`soft_bound` for arrays (m,) of rows (the per-cycle path)."""
    T = a / j + latency_s
    dp = np.maximum(d, 0.0)
    b = a * (np.sqrt(T * T + 2.0 * dp / a) - T)
    b = np.where(dp < margin, np.minimum(b, v_max * dp / margin), b)
    # past the boundary (a reading late or a model error let it creep over): move back out
    return np.where(d < 0.0, np.maximum(d / RESTORE_S, -v_max), b)


def box_face_rows(p_b: np.ndarray, lo_b: np.ndarray, hi_b: np.ndarray, n: int) -> list[tuple[np.ndarray, float]]:
    """Rows (g (n,), d) keeping the point ``p_b`` (3,) inside the box [lo_b, hi_b] (base frame,
    m): six faces, ``g`` on the linear part of the twist."""
    rows = []
    for i in range(3):
        g = np.zeros(n)
        g[i] = 1.0
        rows.append((g, float(hi_b[i] - p_b[i])))
        rows.append((-g, float(p_b[i] - lo_b[i])))
    return rows


def keepout_row(p_b: np.ndarray, lo_b: np.ndarray, hi_b: np.ndarray, v_b: np.ndarray, n: int,
                a: float, j: float, latency_s: float) -> tuple[np.ndarray, float] | None:
    """The one row keeping ``p_b`` (3,) out of the box [lo_b, hi_b] (m, base frame), or None.

    The point is outside while it is outside at least one axis' slab.  Of those axes, the one
    with the most slack (gap minus the stopping distance at the current velocity ``v_b`` (3,)
    toward the box) is guarded; the others are free.  The guarded axis never loses its slack, and
    a switch goes to one with more, so some axis always keeps the point out (sliding along a face
    or around an edge stays possible).  A point already inside gets a row forbidding motion
    deeper along its shallowest axis."""
    axes = []
    for i in range(3):
        below, above = lo_b[i] - p_b[i], p_b[i] - hi_b[i]
        sign, gap = (1.0, float(below)) if below >= above else (-1.0, float(above))
        axes.append((i, sign, gap))
    outside = [x for x in axes if x[2] > 0.0]
    if outside:
        def slack(x):
            return x[2] - stop_distance(max(0.0, x[1] * float(v_b[x[0]])), a, j, latency_s)
        i, sign, gap = max(outside, key=slack)
    else:
        i, sign, gap = max(axes, key=lambda x: x[2])
        gap = 0.0
    g = np.zeros(n)
    g[i] = sign
    return g, gap


def tilt_row(b_R_e: np.ndarray, tool_axis_e: np.ndarray, ref_axis_b: np.ndarray, max_tilt_rad: float,
             n: int) -> tuple[np.ndarray, float] | None:
    """The row bounding the angle between the tool axis (``tool_axis_e`` (3,) unit, in e) and the
    reference axis ``ref_axis_b`` (3,) unit, base frame) to ``max_tilt_rad``.  With ``z`` the tool
    axis in b, d(theta)/dt = w . u, u = (r x z) / |r x z|: ``g`` = [0, u].  None when the axes
    are parallel (theta = 0: far from any max_tilt the config allows)."""
    z = (b_R_e @ tool_axis_e).tolist()  # (floats: np.cross and norm cost ~20 us each per cycle)
    r = ref_axis_b.tolist()
    c = min(1.0, max(-1.0, z[0] * r[0] + z[1] * r[1] + z[2] * r[2]))
    theta = math.acos(c)
    u = (r[1] * z[2] - r[2] * z[1], r[2] * z[0] - r[0] * z[2], r[0] * z[1] - r[1] * z[0])  # r x z
    s = math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
    if s < 1e-9:
        if theta < 0.5 * math.pi:
            return None
        u, s = (1.0, 0.0, 0.0), 1.0  # anti-parallel: past any tilt limit; any axis
    g = np.zeros(n)
    g[3], g[4], g[5] = u[0] / s, u[1] / s, u[2] / s
    return g, max_tilt_rad - theta


def distance_row(p_b: np.ndarray, p0_b: np.ndarray, max_distance_m: float, n: int) -> tuple[np.ndarray, float] | None:
    """The row keeping ``|p_b - p0_b| <= max_distance_m`` (m): ``g`` = [unit radial, 0]."""
    r = (p_b - p0_b).tolist()
    dist = math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
    if dist < 1e-9:
        return None
    g = np.zeros(n)
    g[0], g[1], g[2] = r[0] / dist, r[1] / dist, r[2] / dist
    return g, max_distance_m - dist


def joint_rows(q: np.ndarray, limits_rad: np.ndarray, J_inv: np.ndarray | None,
               n: int) -> list[tuple[np.ndarray, float, int]]:
    """Rows (g (n,), d, joint index) for every joint's two position limits ``limits_rad`` (k, 2).

    ``J_inv`` (k, n): joint velocities per command (the inverse Jacobian of a twist robot); None
    for a joint-velocity robot (the command is the joint velocity: ``g`` = +-e_k)."""
    rows = []
    for k in range(limits_rad.shape[0]):
        if J_inv is None:
            g = np.zeros(n)
            g[k] = 1.0
        else:
            g = J_inv[k].copy()
        rows.append((g, float(limits_rad[k, 1] - q[k]), k))
        rows.append((-g, float(q[k] - limits_rad[k, 0]), k))
    return rows


def project_onto_rows(v: np.ndarray, G: np.ndarray, b: np.ndarray, rounds: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """The command ``v`` (n,) changed as little as practical so that ``G @ v <= b`` (G (m, n),
    b (m,) >= 0).  Cyclic projections onto the violated half-spaces (removes only the components
    into the boundaries), then a uniform scale for what is left (v = 0 satisfies every row since
    b >= 0, so the result always does).  Returns (v', acted (m,) bool: rows that changed it)."""
    v = np.array(v, dtype=float)
    m = G.shape[0]
    acted = np.zeros(m, dtype=bool)
    if m == 0:
        return v, acted
    norms2 = np.einsum("ij,ij->i", G, G)
    for _ in range(rounds):
        changed = False
        for i in range(m):
            excess = float(G[i] @ v) - b[i]
            if excess > 1e-12 * (1.0 + abs(b[i])) and norms2[i] > 0.0:
                v -= (excess / norms2[i]) * G[i]
                acted[i] = changed = True
        if not changed:
            break
    rates = G @ v
    # met to rounding counts as met, as in the projections above: a row just projected onto has
    # g . v = b give or take an ulp, and "over" there with b < 0 stopped the robot on a coin flip
    # (a quarter of single past-boundary rows) instead of moving it back out
    over = rates - b > 1e-12 * (1.0 + np.abs(b))
    if np.any(over):
        # scaling toward 0 meets a row with b >= 0 at b / rate; one with b < 0 (past a boundary,
        # where the rows ask to move back) it cannot meet: then no motion at all
        if np.any(b[over] < 0.0):
            s = 0.0
        else:
            s = float(np.min(b[over] / rates[over]))
        v *= max(0.0, min(1.0, s))
        acted |= over
    return v, acted


def scale_into_rows(v: np.ndarray, G: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``v`` (n,) scaled uniformly (direction kept) by the largest s in [0, 1] with
    ``G @ (s v) <= b`` (b >= 0).  Returns (v', rows that were exceeded)."""
    rates = G @ v
    # met to rounding is met (as project_onto_rows): a command the check clipped last cycle sits
    # on the bound, and a rounding-level "over" would restart the limiter (zero acceleration)
    over = rates - b > 1e-12 * (1.0 + np.abs(b))
    if not np.any(over):
        return v, over
    s = float(np.min(b[over] / rates[over]))
    return v * max(0.0, min(1.0, s)), over


def singularity_scale(cond_now: float, cond_next: float, lower: float, hard: float) -> float:
    """MoveIt Servo's guard: 1 unless the command moves toward a singularity (``cond_next``, the
    condition number after a short step, above ``cond_now``); then 1 below ``lower``, falling
    linearly to 0 at ``hard``, and 0 beyond (halt).  Moving away is never slowed."""
    if not cond_next > cond_now or cond_now <= lower:
        return 1.0
    if not cond_now < hard:
        return 0.0
    return (hard - cond_now) / (hard - lower)
