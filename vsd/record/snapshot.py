"""The controller's state at a cycle boundary, so a replay can start exactly from a file that
begins mid-run (a recording started by the ``record`` setpoint, or a rotated file).

At every new file the recorder asks (ShmSwitch word 2); the control thread answers at the end
of its next cycle k (after the step, the write and the limiter's ``took_effect``: nothing of
cycle k changes the controller afterwards) with :func:`capture`: the ServoController's
attributes pickled, minus what the replay builds itself (:data:`SKIP`: the config, the robot's
info, the command-time source, the compiled-kernel plumbing).  The blob travels through the
per-cycle ring as chunk records (:func:`chunk_records`; a negative first float tells them from
cycle records) and is logged on ``/vsd/replay_state``; a replay restores it into a controller
built from the recorded config (:func:`restore`) and continues at cycle k + 1.

ruckig's objects do not pickle: the limiter's ``Ruckig`` is rebuilt from its degrees of freedom
and ``delta_time``, its ``InputParameter`` from its public fields (the current velocity,
acceleration, limits...), its ``OutputParameter`` fresh.  A rebuilt ``Ruckig`` has no cached
trajectory, so its first update recalculates from the same input: equal to rounding, not
bit for bit.  The trackers' state is not here (the vision process's): the dots tracker has
none; a stateful tracker (klt, planar) re-made from frames starts afresh.

Reading a pickle runs code named in it: :func:`restore` unpickles with an allow-list of
modules (vsd, numpy, ruckig, collections, builtins' plain types); anything else is refused.
"""

from __future__ import annotations

import io
import itertools
import pickle

import numpy as np

TOPIC = "/vsd/replay_state"
ENCODING = "vsd.controller-pickle.v1"  # the MCAP message and schema encoding (no schema text)
SCHEMA = "vsd.ControllerState"
MARKER = -1.0  # first float of a chunk record (a cycle record's first float is its cycle >= 0)
HEADER_FLOATS = 6  # marker, snapshot id, chunk index, chunk count, blob bytes, after-cycle

# rebuilt by the replay from its own config and driver, or replay-only (the recorded clock)
SKIP = frozenset({
    "cfg", "info", "jacobian", "command_time_s", "kernels", "_servo_kernel", "_kstep", "_law_ids",
    "_consts", "_kernel_loader", "_loaded", "_twist", "_flags", "_command", "_goal_packed",
    "_blend_factor",
})

_ALLOWED_MODULES = ("vsd.", "numpy", "ruckig", "collections", "copyreg", "_codecs")
_ALLOWED_BUILTINS = frozenset({"list", "dict", "set", "frozenset", "tuple", "bytes", "bytearray", "complex",
                               "float", "int", "bool", "str", "slice", "range", "object", "getattr"})


# -- ruckig's objects as plain data -------------------------------------------------------------
def _make_ruckig(dof: int, delta_time: float):
    from ruckig import Ruckig

    return Ruckig(dof, delta_time)


def _make_input(dof: int, fields: dict):
    from ruckig import InputParameter

    inp = InputParameter(dof)
    for k, v in fields.items():
        setattr(inp, k, v)
    return inp


def _make_output(dof: int):
    from ruckig import OutputParameter

    return OutputParameter(dof)


def _make_count(start: int):
    return itertools.count(start)


def _input_fields(inp) -> dict:
    out = {}
    for k in dir(inp):
        if k.startswith("_") or k == "degrees_of_freedom":
            continue
        v = getattr(inp, k)
        if v is None or callable(v):
            continue
        out[k] = v
    return out


class _Pickler(pickle.Pickler):
    def reducer_override(self, obj):
        name = type(obj).__module__ or ""
        if name.startswith("ruckig"):
            kind = type(obj).__name__
            if kind == "Ruckig":
                return _make_ruckig, (int(obj.degrees_of_freedom), float(obj.delta_time))
            if kind == "InputParameter":
                return _make_input, (int(obj.degrees_of_freedom), _input_fields(obj))
            if kind == "OutputParameter":
                return _make_output, (int(obj.degrees_of_freedom),)
        if type(obj) is itertools.count:  # its pickling is deprecated: by its next value
            return _make_count, (int(repr(obj)[6:-1]),)
        return NotImplemented


def _dumps(obj) -> bytes:
    buf = io.BytesIO()
    _Pickler(buf, protocol=pickle.HIGHEST_PROTOCOL).dump(obj)
    return buf.getvalue()


def capture(controller, after_cycle: int) -> bytes:
    """The controller's state after cycle ``after_cycle`` as bytes.  An attribute that does not
    pickle is left out and named in the blob's ``missing`` list (the replay reports it)."""
    state, missing = {}, []
    for k, v in vars(controller).items():
        if k in SKIP:
            continue
        state[k] = v
    try:
        body = _dumps(state)
    except Exception:  # find the culprits (rare: one pass per attribute)
        keep = {}
        for k, v in state.items():
            try:
                _dumps(v)
                keep[k] = v
            except Exception:
                missing.append(k)
        body = _dumps(keep)
    return _dumps({"after_cycle": int(after_cycle), "missing": missing, "state": body})


class _Unpickler(pickle.Unpickler):
    def find_class(self, module, name):
        if module == "builtins" and name in _ALLOWED_BUILTINS:
            return super().find_class(module, name)
        if module == __name__ or any(module == m.rstrip(".") or module.startswith(m) for m in _ALLOWED_MODULES):
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"{module}.{name} is not allowed in a controller snapshot")


def _loads(data: bytes):
    return _Unpickler(io.BytesIO(data)).load()


def read(data: bytes) -> dict:
    """``{"after_cycle", "missing", "state": {attribute: value}}``; ValueError when unreadable."""
    try:
        outer = _loads(data)
        if not isinstance(outer, dict) or "state" not in outer:
            raise ValueError("not a controller snapshot")
        state = _loads(outer["state"])
    except (pickle.UnpicklingError, EOFError, AttributeError, ImportError, TypeError, IndexError) as exc:
        raise ValueError(f"unreadable controller snapshot ({type(exc).__name__}: {exc})") from None
    if not isinstance(state, dict):
        raise ValueError("unreadable controller snapshot (state is not a dict)")
    return {"after_cycle": int(outer["after_cycle"]), "missing": list(outer.get("missing", [])), "state": state}


def restore(controller, snap: dict) -> None:
    """Set the snapshot's attributes on ``controller`` (built from the recorded config)."""
    for k, v in snap["state"].items():
        if k not in SKIP:
            setattr(controller, k, v)


# -- through the per-cycle ring -------------------------------------------------------------------
def chunk_records(blob: bytes, snap_id: int, after_cycle: int, record_bytes: int) -> list[bytes]:
    """``blob`` cut into ring records: a float64 header (:data:`HEADER_FLOATS`) then payload."""
    head = 8 * HEADER_FLOATS
    room = record_bytes - head
    if room <= 0:
        raise ValueError(f"ring records of {record_bytes} bytes cannot carry a snapshot")
    n = max(1, -(-len(blob) // room))
    out = []
    for i in range(n):
        hdr = np.array([MARKER, snap_id, i, n, len(blob), after_cycle], dtype=np.float64).tobytes()
        part = blob[i * room:(i + 1) * room]
        out.append(hdr + part + b"\0" * (-len(part) % 8))  # whole float64s, as every ring record
    return out


def is_chunk(rec: np.ndarray) -> bool:
    return rec.size >= HEADER_FLOATS and rec[0] == MARKER


class Assembler:
    """Chunks in, whole blobs out (a snapshot with a missing chunk is dropped, never half-used)."""

    def __init__(self):
        self._id = None
        self._parts: list[bytes] = []

    def add(self, data: bytes) -> tuple[int, bytes] | None:
        """``(after_cycle, blob)`` when ``data`` completes a snapshot, else None."""
        hdr = np.frombuffer(data[:8 * HEADER_FLOATS], dtype=np.float64)
        snap_id, i, n, size, after = (int(x) for x in hdr[1:])
        if i == 0:
            self._id, self._parts = snap_id, []
        if snap_id != self._id or i != len(self._parts):
            self._id, self._parts = None, []  # a chunk went missing: wait for the next snapshot
            return None
        self._parts.append(data[8 * HEADER_FLOATS:])
        if len(self._parts) < n:
            return None
        blob = b"".join(self._parts)
        self._id, self._parts = None, []
        return (after, blob[:size]) if len(blob) >= size else None
