"""Pure checks on what a soak observed.  No I/O.

Inputs:
- ``events`` / ``states``: lists of ``(recv_s, message)``: zenoh messages with the observer's
  CLOCK_MONOTONIC receive time (s).
- motion ``samples``: lists of :class:`MotionSample`: the robot's velocity in the space its limits
  are given in (UR: base-frame TCP twist, m/s and rad/s; pan-tilt: joint rad/s; simulated arm: the
  daemon's limited command), stamped on the robot's own clock (``clock_s``) and on CLOCK_MONOTONIC
  (``mono_s``, to place it against the injections), and who was driving it (``driver``):
  ``"daemon"`` (commands from vsd: checked against the operating limits), ``"halt"`` (the driver's
  own halt, e.g. UR speedStop at ``stop_acceleration``: checked against that) or ``"robot"`` (the
  robot's own safety reaction: protective stop, torque off, Bus Watchdog: reported, not checked).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TRACEBACK = "Traceback (most recent call last)"


@dataclass(frozen=True)
class MotionSample:
    mono_s: float
    clock_s: float
    v: np.ndarray  # (n,) velocity per limited axis
    driver: str  # "daemon", "halt" or "robot"


def first_after(messages, t0_s: float, pred) -> float | None:
    """Receive time of the first message at or after ``t0_s`` for which ``pred(msg)`` holds."""
    for t, msg in messages:
        if t >= t0_s and pred(msg):
            return t
    return None


def reaction(events, states, t_inj_s: float, expect_event: str | None, expect_mode: str | None,
             deadline_s: float) -> dict:
    """Did the expected event and mode follow the injection at ``t_inj_s`` within ``deadline_s``?

    ``expect_event``: "fault" (an event ``{"event": "fault"}``), "mode" (a mode-change event to
    ``expect_mode``) or "setpoint_rejected"; ``expect_mode``: the mode seen on a mode event or in a
    state message, whichever comes first.  Latencies are reported even when late."""
    out: dict = {"deadline_ms": round(deadline_s * 1e3, 1)}
    ok = True
    if expect_event is not None:
        if expect_event == "mode":
            pred = lambda m: m.get("event") == "mode" and m.get("mode") == expect_mode  # noqa: E731
        else:
            pred = lambda m: m.get("event") == expect_event  # noqa: E731
        t = first_after(events, t_inj_s, pred)
        out["event_ms"] = None if t is None else round((t - t_inj_s) * 1e3, 1)
        if t is None or t - t_inj_s > deadline_s:
            ok = False
        if t is not None:
            msg = next(m for tt, m in events if tt == t and pred(m))
            out["event"] = {k: msg[k] for k in ("event", "source", "reason", "mode") if k in msg}
    if expect_mode is not None:
        before = [m.get("mode") for t, m in states if t < t_inj_s][-1:]
        if before == [expect_mode]:  # a latency of 0 would be a coincidence, not a reaction
            out["already_in_mode"] = True
            ok = False
        t_ev = first_after(events, t_inj_s, lambda m: m.get("event") == "mode" and m.get("mode") == expect_mode)
        t_st = first_after(states, t_inj_s, lambda m: m.get("mode") == expect_mode)
        ts = [t for t in (t_ev, t_st) if t is not None]
        t = min(ts) if ts else None
        out["mode_ms"] = None if t is None else round((t - t_inj_s) * 1e3, 1)
        if t is None or t - t_inj_s > deadline_s:
            ok = False
    out["ok"] = ok
    return out


def modes_between(events, states, t0_s: float, t1_s: float) -> list[str]:
    """Distinct modes seen (events and states) in [t0_s, t1_s], in order of first sight."""
    seen: list[str] = []
    msgs = sorted([(t, m.get("mode")) for t, m in events if m.get("event") == "mode"] +
                  [(t, m.get("mode")) for t, m in states], key=lambda x: x[0])
    for t, mode in msgs:
        if t0_s <= t <= t1_s and mode is not None and mode not in seen:
            seen.append(mode)
    return seen


def at_rest(samples: list[MotionSample], t_deadline_s: float, t_until_s: float, eps: float) -> dict:
    """The robot is at rest (every axis |v| <= eps) from ``t_deadline_s`` (CLOCK_MONOTONIC) to
    ``t_until_s``.  Reports ``rest_ms``: when it last started resting, relative to the deadline
    (negative: before it), and the largest speed after the deadline."""
    window = [s for s in samples if s.mono_s <= t_until_s]
    after = [s for s in window if s.mono_s >= t_deadline_s]
    if not after:
        return {"ok": False, "why": "no motion samples after the deadline"}
    peak = max(float(np.max(np.abs(s.v))) for s in after)
    t_rest = None
    for s in reversed(window):
        if float(np.max(np.abs(s.v))) > eps:
            break
        t_rest = s.mono_s
    return {"ok": peak <= eps, "max_speed_after": round(peak, 5),
            "rest_ms": None if t_rest is None else round((t_rest - t_deadline_s) * 1e3, 1)}


def limit_ratios(samples: list[MotionSample], v_max: np.ndarray, a_max: np.ndarray,
                 a_halt: np.ndarray | None, window_s: float) -> dict:
    """Largest |v| / v_max over all samples, and largest |a| / a_max, where a is the velocity
    change over ``window_s`` of the robot's own clock divided by that elapsed time, per driver
    class: ``daemon`` against ``a_max``, ``halt`` against ``a_halt``, ``robot`` reported only
    (its own safety stop).  Ratios > 1 mean a limit was exceeded."""
    out: dict = {"samples": len(samples)}
    if len(samples) < 2:
        return out
    v = np.array([s.v for s in samples], dtype=float)
    t = np.array([s.clock_s for s in samples], dtype=float)
    out["velocity"] = round(float(np.max(np.abs(v) / v_max)), 3)
    j = np.searchsorted(t, t + window_s - 1e-9)  # first sample at least window_s later
    acc: dict[str, float] = {}
    for i in range(len(samples)):
        k = j[i]
        if k >= len(samples):
            break
        dt = t[k] - t[i]
        if dt <= 0 or dt > 3 * window_s:  # a gap in the record (restart): no acceleration there
            continue
        drivers = {samples[m].driver for m in range(i, k + 1)}
        cls = "robot" if "robot" in drivers else ("halt" if "halt" in drivers else "daemon")
        ref = a_max if cls == "daemon" else (a_halt if cls == "halt" and a_halt is not None else None)
        a = np.abs(v[k] - v[i]) / dt
        r = float(np.max(a / ref)) if ref is not None else float(np.max(a))
        acc[cls] = max(acc.get(cls, 0.0), r)
    out["acceleration_daemon"] = round(acc.get("daemon", 0.0), 3)
    if "halt" in acc:
        out["acceleration_halt"] = round(acc["halt"], 3)
    if "robot" in acc:
        out["robot_own_stop_peak_acceleration"] = round(acc["robot"], 3)  # absolute units, not a ratio
    return out


def rss_growth(samples: list[tuple[float, float]], warmup_s: float, min_after_s: float = 30.0) -> dict:
    """RSS growth (MB) from the end of warm-up to the end of one daemon run.

    ``samples``: ``(t_s since the daemon started, rss_MB)``.  Medians of the first 3 samples after
    warm-up and of the last 3, so one transient allocation does not decide.  ``None`` growth when
    the run was too short to say (less than ``min_after_s`` after warm-up)."""
    after = [(t, r) for t, r in samples if t >= warmup_s]
    if len(after) < 6 or after[-1][0] - after[0][0] < min_after_s:
        return {"growth_mb": None, "why": f"run too short after {warmup_s:g} s of warm-up",
                "samples": len(samples)}
    start = float(np.median([r for _, r in after[:3]]))
    end = float(np.median([r for _, r in after[-3:]]))
    return {"growth_mb": round(end - start, 2), "start_mb": round(start, 1), "end_mb": round(end, 1),
            "peak_mb": round(max(r for _, r in samples), 1), "span_s": round(after[-1][0] - after[0][0], 1)}


def tracebacks(text: str) -> list[str]:
    """One line per Python traceback in ``text``: its final ``Error: message`` line."""
    out = []
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if TRACEBACK in line:
            last = line
            for nxt in lines[i + 1:]:
                if nxt.startswith((" ", "\t")) or TRACEBACK in nxt:
                    continue
                last = nxt
                break
            out.append(last.strip()[:300])
    return out
