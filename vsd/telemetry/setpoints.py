"""Setpoints: validation and application of every ``vsd/<name>/setpoint/<field>`` request.

The zenoh bus (bus.py) hands every query or put on ``vsd/<name>/setpoint/**`` to
:meth:`SetpointHandler.handle`, which parses the payload, validates it completely (type, range,
finiteness, size, the daemon's current mode) and only then applies it through the daemon's
:class:`DaemonControls`.  It never raises: anything unexpected becomes a rejection with a reason.
A rejected setpoint changes nothing.

Payloads are JSON or a plain value (``0.5``, ``ibvs``, ``true``, ``{"velocity": [...]}``), so a
generic zenoh client can send them.  Numbers are JSON numbers (``01``, ``+1``, ``.5`` are
refused with the reason) and never subnormal; at most 16 whitespace characters may pad the
value.  The fields, their payloads and examples are in :data:`FIELDS` (also printed by
``vsd set --help`` and listed in the README).

Mode rules: ``stop`` and ``disable`` are accepted in every mode (they only ever bring the robot
to rest); ``enable`` in every mode (a no-op when the servo is already engaged; in ``fault`` the
daemon decides whether it can re-arm); ``law`` only while the servo is not engaged (``disabled``,
``stopped``, ``fault``), because switching laws under motion changes the command discontinuously;
``teach`` and ``desired_features`` in every mode but ``fault``; ``gain``, ``limits`` and
``target_lost_timeout_s`` in every mode (they take effect at the next control cycle, and limits
can only tighten).
"""

from __future__ import annotations

import json
import logging
import math
import re
import sys
import threading
from dataclasses import dataclass
from typing import Any, Protocol, Sequence

import numpy as np

from vsd.control.limit_bounds import limit_problem
from vsd.modes import SERVO_MODES as MODES

log = logging.getLogger("vsd.setpoints")

ENGAGED_MODES = frozenset({"servoing", "target_lost", "converged", "armed"})  # the servo commands motion

MAX_PAYLOAD_BYTES = 8192  # a 100-point desired_features payload is about 2.5 kB
MAX_BRACKETS = 512  # bounds JSON nesting (and parser recursion) before parsing
MAX_TEXT_IN_REASON = 40
MAX_PADDING_CHARS = 16  # whitespace allowed before and after the value (a newline, some spaces)

# Same bounds as the config schema (vsd/config.py), so a setpoint can set what a config can.
GAIN_RANGE = (0.0, 100.0)  # fixed gain lambda, 1/s: (lo, hi], lo open
ADAPTIVE_LAMBDA_RANGE = (0.0, 1000.0)  # lambda_0, lambda_inf: (lo, hi]
ADAPTIVE_SLOPE_RANGE = (0.0, 1e6)  # slope_0 = lambda'(0): (lo, hi]
TARGET_LOST_TIMEOUT_RANGE = (0.001, 60.0)  # s, closed
MIN_POINT_SEPARATION_PX = 1.0  # desired points closer than this make the interaction matrix singular
MIN_POINT_SPREAD_PX = 1.0  # smallest singular value of the centred points (collinearity test)

_NUMBER_LIKE_RE = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")  # what people type
_PLAIN_RE = re.compile(r"[A-Za-z0-9_.+\-]{1,64}")
_FIELD_RE = re.compile(r"[A-Za-z0-9_]{1,64}")
_CONTROL_CHARS = re.compile(r"[\x00-\x08\x0b\x0c\x0e-\x1f\x7f]")


class DaemonControls(Protocol):
    """What the daemon exposes to the setpoint handler (implemented by vsd run).

    Every setter either applies its whole argument or raises (with a one-line message) and
    changes nothing.  The handler has already validated the argument; a setter raises only for
    reasons the handler cannot see (e.g. the hardware refuses to re-arm).
    """

    def mode(self) -> str:
        """One of :data:`MODES`."""

    def enable(self) -> None:
        """Start (or resume) servoing."""

    def disable(self) -> None:
        """Stop commanding motion, bring the robot to rest smoothly, keep running."""

    def stop(self) -> None:
        """Halt now (the driver's halt: decelerate to zero within the hard limits)."""

    def known_laws(self) -> list[str]:
        """Names accepted by :meth:`set_law`."""

    def set_law(self, name: str) -> None: ...

    def set_gain(self, gain: float | None, adaptive: tuple[float, float, float] | None) -> None:
        """A fixed gain lambda (1/s), or adaptive (lambda_0, lambda_inf, slope_0); exactly one is
        not None."""

    def n_points(self) -> int:
        """Number N of target points (rows of desired_features)."""

    def image_size(self) -> tuple[int, int]:
        """(width, height) of the camera image in pixels."""

    def set_desired_features(self, points_px: np.ndarray) -> None:
        """(N,2) desired pixel coordinates (u right, v down), in target-point order."""

    def teach(self) -> bool:
        """Take the current measurement as the goal; False if there is no valid measurement."""

    def hard_limits(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(velocity, acceleration, jerk), each (n,): the config's hard limits (SI units)."""

    def set_limits(self, velocity: np.ndarray, acceleration: np.ndarray, jerk: np.ndarray) -> None:
        """Operating limits, each (n,), finite, > 0 and <= the hard limit (checked here)."""

    def set_target_lost_timeout(self, timeout_s: float) -> None: ...

    def status(self) -> dict:
        """JSON-friendly status."""


@dataclass(frozen=True)
class FieldSpec:
    """Documentation of one setpoint field (README, ``vsd set --help``)."""

    name: str
    payload: str
    example: str
    modes: str
    summary: str


FIELDS: tuple[FieldSpec, ...] = (
    FieldSpec("enable", "empty or true", "true", "any (no-op when already engaged)",
              "start or resume servoing"),
    FieldSpec("disable", "empty or true", "true", "any",
              "stop commanding motion, bring the robot to rest smoothly, keep running"),
    FieldSpec("stop", "empty or true", "true", "any", "halt now"),
    FieldSpec("law", "law name (plain or JSON string)", "ibvs", "disabled, stopped, fault",
              "select the control law (one of the daemon's known laws)"),
    FieldSpec("gain", "number in (0, 100], or {lambda_0, lambda_inf, slope_0} (each > 0, "
              "lambda_0 >= lambda_inf, lambdas <= 1000, slope_0 <= 1e6)",
              '0.8  or  {"lambda_0": 4.0, "lambda_inf": 0.4, "slope_0": 30.0}', "any",
              "fixed gain lambda (1/s) or adaptive gain"),
    FieldSpec("desired_features", "[[u, v], ...] N pixel points inside the image, target order "
              "(or {\"points_px\": [...]}); distinct, not collinear",
              "[[270, 190], [370, 190], [370, 290], [270, 290]]", "all but fault",
              "explicit goal in pixels"),
    FieldSpec("teach", "empty or true", "true", "all but fault",
              "take the current measurement as the goal (rejected if the target is not seen)"),
    FieldSpec("limits", "{velocity?, acceleration?, jerk?}: lists of n numbers, each >= 1e-4 "
              "(SI; see vsd/control/limit_bounds.py) and <= the hard limit; null resets one to the "
              "hard limit; 'reset' resets all; "
              "omitted keys keep their current value",
              '{"velocity": [0.1, 0.1, 0.1, 0.5, 0.5, 0.5]}', "any",
              "tighten the operating limits (never beyond the config's hard limits)"),
    FieldSpec("target_lost_timeout_s", "number in [0.001, 60] (s)", "0.5", "any",
              "how long the target may be unseen before the robot is brought to rest"),
)
FIELD_NAMES = tuple(f.name for f in FIELDS)


class Rejected(Exception):
    """A setpoint is refused; the message (one line) is the reason sent back."""


class Busy(Exception):
    """The daemon cannot take the change now (its bounded setpoint queue is full): the setpoint
    is rejected with reason "busy" and changes nothing; the sender may retry."""


class _Empty:
    def __repr__(self) -> str:
        return "<empty>"


EMPTY = _Empty()


class _Plain(str):
    """A payload that was not JSON: a single plain token such as ``ibvs`` or ``nan``."""


def _reject_constant(name: str) -> Any:
    raise Rejected(f"{name} is not allowed (numbers must be finite)")


def _short(text: str) -> str:
    text = text if len(text) <= MAX_TEXT_IN_REASON else text[: MAX_TEXT_IN_REASON - 3] + "..."
    return repr(text)


def describe(value: Any) -> str:
    """A short, one-line description of a parsed payload value for reasons."""
    if value is EMPTY:
        return "an empty payload"
    if isinstance(value, bool):
        return f"boolean {json.dumps(value)}"
    if value is None:
        return "null"
    if isinstance(value, (int, float)):
        return f"number {value!r}" if len(repr(value)) <= MAX_TEXT_IN_REASON else "a huge number"
    if isinstance(value, str):
        return f"text {_short(value)}"
    if isinstance(value, list):
        return f"a list of {len(value)}"
    if isinstance(value, dict):
        return "an object"
    return type(value).__name__


def decode_payload(payload: Any) -> Any:
    """Bytes from zenoh -> EMPTY, a JSON value, or a :class:`_Plain` token; Rejected otherwise."""
    if payload is None:
        data = b""
    elif isinstance(payload, (bytes, bytearray, memoryview)):
        data = bytes(payload)
    elif isinstance(payload, str):
        data = payload.encode("utf-8", "surrogatepass")
    else:
        raise Rejected(f"payload must be bytes, got {type(payload).__name__}")
    if len(data) > MAX_PAYLOAD_BYTES:
        raise Rejected(f"payload too large ({len(data)} bytes, max {MAX_PAYLOAD_BYTES})")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise Rejected("payload is not UTF-8 text") from None
    stripped = text.strip()
    if not stripped:
        if len(text) > MAX_PADDING_CHARS:
            raise Rejected(f"payload is {len(text)} whitespace characters (an empty payload is at most "
                           f"{MAX_PADDING_CHARS})")
        return EMPTY
    lead = len(text) - len(text.lstrip())
    trail = len(text) - len(text.rstrip())
    for where, n in (("leading", lead), ("trailing", trail)):
        if n > MAX_PADDING_CHARS:
            raise Rejected(f"payload has {n} {where} whitespace characters (at most {MAX_PADDING_CHARS})")
    text = stripped
    if _CONTROL_CHARS.search(text):
        raise Rejected("payload contains control characters")
    if text.count("[") + text.count("{") > MAX_BRACKETS:
        raise Rejected(f"payload has more than {MAX_BRACKETS} arrays/objects")
    try:
        return json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        if _PLAIN_RE.fullmatch(text):
            return _Plain(text)
        if text[0] in "[{\"-0123456789tfn":
            raise Rejected(f"broken JSON: {exc.msg} at character {exc.pos}") from None
        raise Rejected("payload is neither JSON nor a plain value (letters, digits, _ . + -)") from None
    except (ValueError, RecursionError):  # e.g. an integer with more than 4300 digits
        raise Rejected("payload is not a usable JSON value") from None


def as_number(value: Any, what: str, lo: float, hi: float, lo_open: bool = False) -> float:
    """A finite, normal (not subnormal) float in [lo, hi] (or (lo, hi] with lo_open) from a JSON
    number; booleans and strings are not numbers.  A plain token that looks like a number but
    is not a JSON number (``01``, ``+1``, ``.5``, ``1.``) is rejected with what is wrong: JSON
    is the payload format, and a number it would refuse is a client bug to report, not guess."""
    if isinstance(value, _Plain) and _NUMBER_LIKE_RE.fullmatch(value):
        raise Rejected(f"{what}: {_short(value)} is not a JSON number ({_json_number_problem(value)})")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        if isinstance(value, _Plain) and value.lower().lstrip("+-") in ("nan", "inf", "infinity"):
            raise Rejected(f"{what} must be a finite number, got {value}")
        raise Rejected(f"{what} must be a number, got {describe(value)}")
    try:
        x = float(value)
    except OverflowError:
        raise Rejected(f"{what} is too large") from None
    if not math.isfinite(x):
        raise Rejected(f"{what} must be a finite number, got {x}")
    if x != 0.0 and abs(x) < sys.float_info.min:
        raise Rejected(f"{what} = {x!r} is subnormal (too small to compute with)")
    if (lo_open and x <= lo) or x < lo:
        raise Rejected(f"{what} must be {'>' if lo_open else '>='} {lo:g}, got {x:.10g}")
    if x > hi:
        raise Rejected(f"{what} must be <= {hi:g}, got {x:.10g}")
    return x


def as_vector(value: Any, what: str, n: int) -> np.ndarray:
    """(n,) finite float array from a JSON list of n numbers."""
    if not isinstance(value, list):
        raise Rejected(f"{what} must be a list of {n} numbers, got {describe(value)}")
    if len(value) != n:
        raise Rejected(f"{what} must have {n} values, got {len(value)}")
    out = np.empty(n)
    for i, v in enumerate(value):
        out[i] = as_number(v, f"{what}[{i}]", -math.inf, math.inf)
    return out


def _json_number_problem(token: str) -> str:
    """Why a number-like plain token (see :data:`_NUMBER_LIKE_RE`) is not a JSON number."""
    body = token.lstrip("+-")
    if token.startswith("+"):
        return "no '+' sign"
    if body.startswith("."):
        return "a digit is needed before '.'"
    mantissa = re.split(r"[eE]", body)[0]
    if mantissa.endswith("."):
        return "a digit is needed after '.'"
    if len(mantissa.split(".")[0]) > 1 and mantissa.startswith("0"):
        return "no leading zeros"
    return "malformed"


def parse_limit_vector(value: Any, quantity: str, hard: np.ndarray) -> np.ndarray:
    """(n,) operating limits for ``quantity`` ("velocity", "acceleration", "jerk") from a JSON
    list of n numbers: each inside :data:`vsd.control.limit_bounds.LIMIT_RANGES` (a floor that
    keeps the limiter's arithmetic sound) and <= the hard limit ``hard`` (n,)."""
    what = f"limits.{quantity}"
    vec = as_vector(value, what, hard.size)
    for i, (x, h) in enumerate(zip(vec, hard)):
        if x <= 0.0:
            raise Rejected(f"{what}[{i}] must be > 0, got {x:g}")
        if x > h:
            raise Rejected(f"{what}[{i}] = {x:.10g} exceeds the hard limit {h:.10g} (limits may only tighten)")
    problem = limit_problem(quantity, vec)
    if problem is not None:
        raise Rejected(f"{what}{problem}")
    return vec


def as_trigger(value: Any, field: str) -> None:
    """enable/disable/stop/teach carry no value: an empty payload or ``true``."""
    if value is EMPTY or value is True or (isinstance(value, _Plain) and value == "true"):
        return
    raise Rejected(f"{field} takes an empty payload or true, got {describe(value)}")


def parse_gain(value: Any) -> tuple[float | None, tuple[float, float, float] | None]:
    """Fixed gain (number) or adaptive gain (object with lambda_0, lambda_inf, slope_0)."""
    if isinstance(value, dict):
        keys = {"lambda_0", "lambda_inf", "slope_0"}
        extra = sorted(set(value) - keys)
        if extra:
            raise Rejected(f"gain: unknown key {_short(extra[0])} (expected lambda_0, lambda_inf, slope_0)")
        missing = sorted(keys - set(value))
        if missing:
            raise Rejected(f"gain: missing {', '.join(missing)}")
        l0 = as_number(value["lambda_0"], "gain.lambda_0", *ADAPTIVE_LAMBDA_RANGE, lo_open=True)
        linf = as_number(value["lambda_inf"], "gain.lambda_inf", *ADAPTIVE_LAMBDA_RANGE, lo_open=True)
        s0 = as_number(value["slope_0"], "gain.slope_0", *ADAPTIVE_SLOPE_RANGE, lo_open=True)
        if l0 < linf:
            raise Rejected(f"gain.lambda_0 ({l0:g}) must be >= gain.lambda_inf ({linf:g})")
        return None, (l0, linf, s0)
    return as_number(value, "gain", *GAIN_RANGE, lo_open=True), None


def parse_desired_features(value: Any, n_points: int, image_size: tuple[int, int]) -> np.ndarray:
    """(N,2) pixel points inside the image, pairwise distinct and not all collinear."""
    if isinstance(value, dict):
        extra = sorted(set(value) - {"points_px"})
        if extra or "points_px" not in value:
            raise Rejected('desired_features object must be {"points_px": [[u, v], ...]}')
        value = value["points_px"]
    if not isinstance(value, list):
        raise Rejected(f"desired_features must be a list of {n_points} [u, v] points, got {describe(value)}")
    if len(value) != n_points:
        raise Rejected(f"desired_features must have {n_points} points (one per target point), got {len(value)}")
    width, height = image_size
    pts = np.empty((n_points, 2))
    for i, p in enumerate(value):
        if not isinstance(p, list) or len(p) != 2:
            raise Rejected(f"desired_features[{i}] must be [u, v], got {describe(p)}")
        pts[i, 0] = as_number(p[0], f"desired_features[{i}].u", 0.0, float(width))
        pts[i, 1] = as_number(p[1], f"desired_features[{i}].v", 0.0, float(height))
        if pts[i, 0] >= width or pts[i, 1] >= height:
            raise Rejected(f"desired_features[{i}] = ({pts[i, 0]:g}, {pts[i, 1]:g}) is outside the "
                           f"{width}x{height} image")
    for i in range(n_points):
        d = np.hypot(*(pts[i + 1:] - pts[i]).T)
        if d.size and d.min() < MIN_POINT_SEPARATION_PX:
            j = i + 1 + int(np.argmin(d))
            raise Rejected(f"desired_features[{i}] and [{j}] coincide (closer than {MIN_POINT_SEPARATION_PX:g} px)")
    if n_points >= 3:
        spread = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
        if spread[-1] < MIN_POINT_SPREAD_PX:
            raise Rejected("desired_features are collinear (the goal would not fix the pose)")
    return pts


class SetpointHandler:
    """Validates and applies setpoints to a :class:`DaemonControls`.

    ``handle(field, payload, via)`` is safe to call from any thread (calls are serialized) and
    returns ``{"applied": bool, "reason": str, "field": str, "value": <applied value or None>}``.
    The handler remembers the operating limits it set, so a ``limits`` payload naming only some
    of velocity/acceleration/jerk keeps the others.
    """

    def __init__(self, controls: DaemonControls, limits: dict | None = None):
        """``limits``: the operating limits in force (velocity/acceleration/jerk arrays), when the
        handler starts on a daemon that already has some (a restarted bus process); None: the
        hard limits."""
        self._controls = controls
        self._lock = threading.Lock()
        # last applied, None: the hard limits
        self._limits: dict[str, np.ndarray] | None = (
            None if limits is None else {k: np.asarray(v, float).copy() for k, v in limits.items()})
        self._dispatch = {
            "enable": self._enable, "disable": self._disable, "stop": self._stop,
            "law": self._law, "gain": self._gain, "desired_features": self._desired_features,
            "teach": self._teach, "limits": self._limits_field,
            "target_lost_timeout_s": self._target_lost_timeout,
        }
        self._modes = {
            "law": frozenset({"disabled", "stopped", "fault"}),
            "desired_features": frozenset(MODES) - {"fault"},
            "teach": frozenset(MODES) - {"fault"},
        }

    def handle(self, field: str, payload: bytes, via: str = "query") -> dict:
        """Validate and apply one setpoint; never raises."""
        name = field if isinstance(field, str) else repr(field)
        name = name if len(name) <= 64 else name[:61] + "..."
        try:
            with self._lock:
                value, reason = self._handle(field, payload)
            log.info("setpoint %s applied via %s: %s", name, via, reason)
            return {"applied": True, "reason": reason, "field": name, "value": value}
        except Rejected as exc:
            reason = str(exc)
        except Busy:
            reason = "busy"
        except Exception as exc:  # the daemon's setter refused, or a bug: never crash the bus
            reason = f"daemon refused: {_one_line(exc)}"
        # Rejections are logged once, by the bus, as the setpoint_rejected event.
        log.debug("setpoint %s rejected via %s: %s", name, via, reason)
        return {"applied": False, "reason": reason, "field": name, "value": None}

    # -- dispatch ---------------------------------------------------------------------------

    def _handle(self, field: Any, payload: Any) -> tuple[Any, str]:
        if not isinstance(field, str) or not _FIELD_RE.fullmatch(field) or field not in self._dispatch:
            shown = _short(field) if isinstance(field, str) else type(field).__name__
            raise Rejected(f"unknown field {shown} (known: {', '.join(FIELD_NAMES)})")
        value = decode_payload(payload)
        mode = self._mode(field)
        allowed = self._modes.get(field)
        if allowed is not None and mode not in allowed:
            raise Rejected(f"{field} is not allowed in mode {mode} (allowed in: {', '.join(sorted(allowed))})")
        return self._dispatch[field](value, mode)

    def _mode(self, field: str) -> str:
        try:
            mode = self._controls.mode()
        except Exception as exc:
            if field == "stop":
                return "unknown"
            raise Rejected(f"daemon mode unavailable: {_one_line(exc)}") from None
        if mode not in MODES and field not in ("stop", "disable"):
            raise Rejected(f"daemon is in unknown mode {_short(str(mode))}")
        return mode

    # -- fields -----------------------------------------------------------------------------

    def _enable(self, value: Any, mode: str) -> tuple[Any, str]:
        as_trigger(value, "enable")
        if mode in ENGAGED_MODES:
            return True, f"already enabled (mode {mode})"
        self._controls.enable()
        return True, "enabled"

    def _disable(self, value: Any, mode: str) -> tuple[Any, str]:
        as_trigger(value, "disable")
        if mode == "disabled":
            return True, "already disabled"
        self._controls.disable()
        return True, "disabled: bringing the robot to rest"

    def _stop(self, value: Any, mode: str) -> tuple[Any, str]:
        as_trigger(value, "stop")
        self._controls.stop()
        return True, "stopped"

    def _law(self, value: Any, mode: str) -> tuple[Any, str]:
        if not isinstance(value, str) or isinstance(value, bool):
            raise Rejected(f"law must be a law name, got {describe(value)}")
        known = [str(k) for k in self._controls.known_laws()]
        if value not in known:
            raise Rejected(f"unknown law {_short(value)} (known: {', '.join(sorted(known))})")
        name = str(value)
        self._controls.set_law(name)
        return name, f"law set to {name}"

    def _gain(self, value: Any, mode: str) -> tuple[Any, str]:
        gain, adaptive = parse_gain(value)
        self._controls.set_gain(gain, adaptive)
        if adaptive is None:
            return gain, f"fixed gain set to {gain:g}"
        l0, linf, s0 = adaptive
        return ({"lambda_0": l0, "lambda_inf": linf, "slope_0": s0},
                f"adaptive gain set to lambda_0={l0:g} lambda_inf={linf:g} slope_0={s0:g}")

    def _desired_features(self, value: Any, mode: str) -> tuple[Any, str]:
        n = int(self._controls.n_points())
        width, height = (int(v) for v in self._controls.image_size())
        pts = parse_desired_features(value, n, (width, height))
        self._controls.set_desired_features(pts.copy())
        return pts.tolist(), f"desired features set ({n} points)"

    def _teach(self, value: Any, mode: str) -> tuple[Any, str]:
        as_trigger(value, "teach")
        if not self._controls.teach():
            raise Rejected("no valid current measurement to teach from (is the target in view?)")
        return True, "current measurement taken as the goal"

    def _limits_field(self, value: Any, mode: str) -> tuple[Any, str]:
        hard = self._hard_limits()
        current = dict(hard) if self._limits is None else {k: v.copy() for k, v in self._limits.items()}
        if value == "reset":
            new = dict(hard)
        elif isinstance(value, dict):
            if not value:
                raise Rejected("limits needs at least one of velocity, acceleration, jerk")
            extra = sorted(set(value) - set(hard))
            if extra:
                raise Rejected(f"limits: unknown key {_short(str(extra[0]))} (expected velocity, acceleration, jerk)")
            new = current
            for key, v in value.items():
                if v is None:
                    new[key] = hard[key].copy()
                    continue
                new[key] = parse_limit_vector(v, key, hard[key])
        else:
            raise Rejected(f"limits must be an object {{velocity, acceleration, jerk}} or 'reset', "
                           f"got {describe(value)}")
        self._controls.set_limits(new["velocity"].copy(), new["acceleration"].copy(), new["jerk"].copy())
        self._limits = new
        shown = {k: new[k].tolist() for k in ("velocity", "acceleration", "jerk")}
        return shown, "limits set"

    def _hard_limits(self) -> dict[str, np.ndarray]:
        v, a, j = self._controls.hard_limits()
        hard = {"velocity": np.asarray(v, float).copy(), "acceleration": np.asarray(a, float).copy(),
                "jerk": np.asarray(j, float).copy()}
        for k, arr in hard.items():
            if arr.ndim != 1 or arr.size == 0 or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
                raise Rejected(f"daemon hard limits for {k} are unusable")
        return hard

    def _target_lost_timeout(self, value: Any, mode: str) -> tuple[Any, str]:
        t = as_number(value, "target_lost_timeout_s", *TARGET_LOST_TIMEOUT_RANGE)
        self._controls.set_target_lost_timeout(t)
        return t, f"target lost timeout set to {t:g} s"


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 200 else text[:197] + "..."


def field_help(fields: Sequence[FieldSpec] = FIELDS) -> str:
    """A plain-text table of the fields (for ``vsd set --help``)."""
    lines = []
    for f in fields:
        lines.append(f"  {f.name}: {f.summary}")
        lines.append(f"      payload: {f.payload}; modes: {f.modes}; example: {f.example}")
    return "\n".join(lines)
