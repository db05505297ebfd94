"""Fixed-layout records that cross the control/bus process boundary.

* The state record (float64, written by the control thread into a seqlock slot, read by the
  bus process, which turns it into the JSON state message): see :class:`StateLayout`.
* Validated setpoint commands (bus process -> control thread, through a ShmRing): float64
  ``[code, args...]`` -- the control thread decodes numbers, never JSON.

Names are sent as indices into tuples both processes build the same way (SERVO_MODES, the
sorted law names).
"""

from __future__ import annotations

import math

import numpy as np

from vsd.config import AdaptiveGain
from vsd.control.envelope import reason_names
from vsd.control.laws import LAWS
from vsd.modes import SERVO_MODES

LAW_NAMES = tuple(sorted(LAWS))

# Scalar slots of the state record, in order; then the observer block, command (n), b_T_e (16).
_SCALARS = ("t_s", "cycle", "mode", "law", "feature_error_px", "measurement_age_s", "limits_hit",
            "gain", "gain_bound", "gain_clamped", "rank", "lateness_us", "compute_us", "missed",
            "frames", "frames_dropped", "meas_valid", "fault", "has_pose", "limits_reason",
            "has_observer", "obs_accepted", "obs_rejected", "obs_restarts")
S = {name: i for i, name in enumerate(_SCALARS)}
#: the observer block after the scalars (control.target_motion = "kalman"): its posterior's time (s),
#: b_p_o (m), b_thetau_o (rad), v (m/s), w (rad/s), and the 1-sigma of those 12 states
#: (vsd.control.observer.TargetObserver.export_into)
OBSERVER_VALUES = 25


class StateLayout:
    """Offsets of a state record for ``n_axes`` command values."""

    def __init__(self, n_axes: int):
        self.n_axes = n_axes
        self.observer = len(_SCALARS)
        self.cmd = self.observer + OBSERVER_VALUES
        self.pose = self.cmd + n_axes
        self.size = self.pose + 16

    def decode(self, rec: np.ndarray) -> dict:
        """The record as plain values (mode/law names, NaN kept as float nan)."""
        out = {name: float(rec[i]) for name, i in S.items()}
        for k in ("cycle", "rank", "missed", "frames", "frames_dropped", "limits_reason",
                  "obs_accepted", "obs_rejected", "obs_restarts"):
            out[k] = int(out[k])
        for k in ("limits_hit", "gain_clamped", "meas_valid", "fault", "has_pose", "has_observer"):
            out[k] = bool(out[k])
        out["mode"] = SERVO_MODES[int(rec[S["mode"]])]
        li = int(rec[S["law"]])
        out["law"] = LAW_NAMES[li] if 0 <= li < len(LAW_NAMES) else "?"
        out["command"] = rec[self.cmd:self.pose].tolist()
        out["b_T_e"] = rec[self.pose:self.size].tolist() if out["has_pose"] else []
        if out["has_observer"]:
            o = rec[self.observer:self.cmd].tolist()
            out["observer"] = {"t_s": o[0], "b_p_o": o[1:4], "b_thetau_o": o[4:7], "v": o[7:10], "w": o[10:13],
                               "sigma": o[13:25], "accepted": out["obs_accepted"],
                               "rejected": out["obs_rejected"], "restarts": out["obs_restarts"]}
        return out


def state_message(s: dict, command_space: str) -> dict:
    """The JSON state message (``vsd/<name>/state``) from a decoded state record (with the
    target observer: its state, 1-sigma and counters under ``observer``)."""
    msg = {
        "t_s": s["t_s"], "cycle": s["cycle"], "mode": s["mode"], "law": s["law"],
        "feature_error_px": s["feature_error_px"], "measurement_age_s": s["measurement_age_s"],
        "command": s["command"], "command_space": command_space,
        "limits_hit": s["limits_hit"], "limits_reason": reason_names(s["limits_reason"]),
        "gain": s["gain"], "rank": s["rank"],
        "gain_bound": s["gain_bound"], "gain_clamped": s["gain_clamped"],
        "timing": {"lateness_us": s["lateness_us"], "compute_us": s["compute_us"], "missed": s["missed"]},
        "b_T_e": s["b_T_e"], "frames": s["frames"], "frames_dropped": s["frames_dropped"],
    }
    if "observer" in s:
        msg["observer"] = s["observer"]
    return msg


# -- commands -----------------------------------------------------------------------------------
CMD_LAW, CMD_GAIN, CMD_ADAPTIVE, CMD_GOAL, CMD_TEACH, CMD_LIMITS, CMD_TIMEOUT = range(1, 8)


def command_record_bytes(n_points: int, n_axes: int) -> int:
    """The largest command record: [code, 2N goal pixels] or [code, 3n limits]."""
    return 8 * (1 + max(2 * n_points, 3 * n_axes, 3))


def encode_command(code: int, *values) -> bytes:
    parts = [float(code)]
    for v in values:
        if isinstance(v, np.ndarray):
            parts.extend(float(x) for x in v.reshape(-1))
        else:
            parts.append(float(v))
    return np.asarray(parts, dtype=np.float64).tobytes()


def apply_command(ctl, data: bytes, n_points: int, n_axes: int) -> bool:
    """Submit one command record to the controller (control thread).  False: malformed (a
    record the bus process could not have made; ignored)."""
    a = np.frombuffer(data, dtype=np.float64)
    if a.size == 0:
        return False
    code = int(a[0])
    if code == CMD_LAW and a.size == 2 and 0 <= int(a[1]) < len(LAW_NAMES):
        return ctl.submit("law", LAW_NAMES[int(a[1])])
    if code == CMD_GAIN and a.size == 2:
        return ctl.submit("gain", float(a[1]), None)
    if code == CMD_ADAPTIVE and a.size == 4:
        return ctl.submit("gain", ctl.gain, AdaptiveGain(float(a[1]), float(a[2]), float(a[3])))
    if code == CMD_GOAL and a.size == 1 + 2 * n_points:
        return ctl.submit("goal_pixels", a[1:].reshape(n_points, 2).copy())
    if code == CMD_TEACH and a.size == 1:
        return ctl.submit("teach")
    if code == CMD_LIMITS and a.size == 1 + 3 * n_axes:
        v = a[1:].reshape(3, n_axes)
        return ctl.submit("limits", v[0].copy(), v[1].copy(), v[2].copy())
    if code == CMD_TIMEOUT and a.size == 2 and math.isfinite(a[1]):
        return ctl.submit("timeout", float(a[1]))
    return False
