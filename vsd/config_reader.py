"""A tiny validating reader for TOML tables: every error is one line naming the full key.

Usage: ``s = Section(table, "robot")``; ``s.float("rate_hz", 500.0, lo=1, hi=10000)``;
``s.finish()`` rejects any key nobody asked for.  Values are checked for type, finiteness
and range (and are never subnormal).  Booleans are never accepted where numbers are expected.
"""

from __future__ import annotations

import math
import sys
from typing import Any, Iterable

import numpy as np

from vsd.errors import ConfigError
from vsd.geometry.se3 import hom, is_pose, rpy_to_rot

_MISSING = object()


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _is_subnormal(v: float) -> bool:
    # Subnormals (0 < |v| < 2.2e-308) overflow as soon as something is divided by them.
    return v != 0.0 and abs(v) < sys.float_info.min


class Section:
    """One TOML table being validated; ``path`` is its dotted key (e.g. "robot.limits")."""

    def __init__(self, table: Any, path: str):
        if table is None:
            table = {}
        if not isinstance(table, dict):
            raise ConfigError(path, f"must be a table, got {type(table).__name__}")
        self.table = table
        self.path = path
        self.used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def _get(self, name: str, default: Any) -> Any:
        self.used.add(name)
        if name in self.table:
            return self.table[name]
        if default is _MISSING:
            raise ConfigError(self.key(name), "is required")
        return default

    def has(self, name: str) -> bool:
        return name in self.table

    def sub(self, name: str) -> "Section":
        self.used.add(name)
        return Section(self.table.get(name, {}), self.key(name))

    def raw(self, name: str, default: Any = None) -> Any:
        """The value unvalidated (for driver-owned option tables)."""
        return self._get(name, default)

    def float(self, name: str, default: Any = _MISSING, lo: float | None = None,
              hi: float | None = None, lo_open: bool = False) -> float:
        v = self._get(name, default)
        return check_float(v, self.key(name), lo, hi, lo_open)

    def int(self, name: str, default: Any = _MISSING, lo: int | None = None, hi: int | None = None) -> int:
        v = self._get(name, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise ConfigError(self.key(name), f"must be an integer, got {v!r}")
        if lo is not None and v < lo:
            raise ConfigError(self.key(name), f"must be >= {lo}, got {v}")
        if hi is not None and v > hi:
            raise ConfigError(self.key(name), f"must be <= {hi}, got {v}")
        return v

    def bool(self, name: str, default: Any = _MISSING) -> bool:
        v = self._get(name, default)
        if not isinstance(v, bool):
            raise ConfigError(self.key(name), f"must be true or false, got {v!r}")
        return v

    def str(self, name: str, default: Any = _MISSING, choices: Iterable[str] | None = None) -> str:
        v = self._get(name, default)
        if not isinstance(v, str):
            raise ConfigError(self.key(name), f"must be a string, got {v!r}")
        if choices is not None:
            choices = list(choices)
            if v not in choices:
                raise ConfigError(self.key(name), f"must be one of {', '.join(choices)}; got {v!r}")
        return v

    def str_list(self, name: str, default: Any = _MISSING) -> list[str]:
        v = self._get(name, default)
        if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
            raise ConfigError(self.key(name), f"must be a list of strings, got {v!r}")
        return list(v)

    def array(self, name: str, shape: tuple[int | None, ...], default: Any = _MISSING,
              lo: float | None = None, hi: float | None = None, lo_open: bool = False) -> np.ndarray:
        v = self._get(name, default)
        return check_array(v, self.key(name), shape, lo, hi, lo_open)

    def vec(self, name: str, n: int, default: Any = _MISSING, lo: float | None = None,
            hi: float | None = None, lo_open: bool = False) -> np.ndarray:
        """A list of n numbers; a single number is broadcast to all n."""
        v = self._get(name, default)
        if _is_number(v):
            v = [v] * n
        return check_array(v, self.key(name), (n,), lo, hi, lo_open)

    def pose(self, name: str, default: Any = _MISSING) -> np.ndarray:
        v = self._get(name, default)
        return parse_pose(v, self.key(name))

    def finish(self) -> None:
        unknown = sorted(set(self.table) - self.used)
        if unknown:
            raise ConfigError(self.key(unknown[0]), "unknown key")


def check_float(v: Any, key: str, lo: float | None = None, hi: float | None = None,
                lo_open: bool = False) -> float:
    if not _is_number(v):
        raise ConfigError(key, f"must be a number, got {v!r}")
    v = float(v)
    if not math.isfinite(v):
        raise ConfigError(key, f"must be finite, got {v}")
    if _is_subnormal(v):
        raise ConfigError(key, f"{v!r} is subnormal (too small to compute with)")
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise ConfigError(key, f"must be {'>' if lo_open else '>='} {lo:g}, got {v:g}")
    if hi is not None and v > hi:
        raise ConfigError(key, f"must be <= {hi:g}, got {v:g}")
    return v


def check_array(v: Any, key: str, shape: tuple[int | None, ...], lo: float | None = None,
                hi: float | None = None, lo_open: bool = False) -> np.ndarray:
    def numbers_only(x: Any) -> bool:
        if isinstance(x, list):
            return all(numbers_only(y) for y in x)
        return _is_number(x)

    if not isinstance(v, list) or not numbers_only(v):
        raise ConfigError(key, f"must be an array of numbers of shape {_shape_str(shape)}")
    try:
        a = np.array(v, dtype=float)
    except ValueError:
        raise ConfigError(key, f"must be a rectangular array of shape {_shape_str(shape)}") from None
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        raise ConfigError(key, f"must have shape {_shape_str(shape)}, got {_shape_str(a.shape)}")
    if not np.all(np.isfinite(a)):
        raise ConfigError(key, "must contain only finite numbers")
    tiny = np.flatnonzero((a != 0.0) & (np.abs(a) < np.finfo(float).tiny))
    if tiny.size:
        i = np.unravel_index(int(tiny[0]), a.shape)
        raise ConfigError(key, f"{''.join(f'[{k}]' for k in i)} = {float(a[i])!r} is subnormal "
                               "(too small to compute with)")
    if lo is not None and (np.any(a < lo) or (lo_open and np.any(a == lo))):
        raise ConfigError(key, f"every value must be {'>' if lo_open else '>='} {lo:g}")
    if hi is not None and np.any(a > hi):
        raise ConfigError(key, f"every value must be <= {hi:g}")
    return a


def _shape_str(shape) -> str:
    return "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"


def parse_pose(v: Any, key: str) -> np.ndarray:
    """A pose is either a 4x4 matrix (list of 4 rows) or a table
    ``{xyz = [x, y, z] (m), rpy_deg = [roll, pitch, yaw] (deg, R = Rz Ry Rx)}``."""
    if isinstance(v, list):
        T = check_array(v, key, (4, 4))
        if not is_pose(T, tol=1e-4):
            raise ConfigError(key, "must be a rigid transform (orthonormal rotation, last row 0 0 0 1)")
        return T
    if isinstance(v, dict):
        s = Section(v, key)
        xyz = s.vec("xyz", 3, [0.0, 0.0, 0.0])
        rpy = s.vec("rpy_deg", 3, [0.0, 0.0, 0.0], lo=-360, hi=360)
        s.finish()
        return hom(rpy_to_rot(np.radians(rpy)), xyz)
    raise ConfigError(key, "must be a 4x4 matrix or a table {xyz = [...], rpy_deg = [...]}")
