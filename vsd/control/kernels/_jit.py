"""The one numba decorator every kernel uses, and where its on-disk cache lives.

Kernels are compiled with ``cache=True`` so a daemon start loads machine code from the cache
instead of compiling.  numba keys each cached function on its own source file only, so a
cached caller would keep the old code of a callee edited in another file; hence the cache
directory is named after a hash of every kernel source (:func:`cache_dir`): any change starts
a fresh, consistent cache.  Its base is ``NUMBA_CACHE_DIR`` when set, else ``__pycache__``
beside the sources when writable, else ``~/.cache/vsd``; with none writable the kernels are
compiled at every start (``CACHE_ENABLED`` False).  This sets ``numba.config.CACHE_DIR`` for
the process (vsd has no other numba code).
Never ``nogil``: the control thread must keep the GIL through its whole step (DESIGN.md).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numba
from numba import njit

from vsd.control.kernels._jit_sources import SOURCES

_HERE = Path(__file__).resolve().parent
def sources_hash() -> str:
    """16 hex digits naming this version of the kernels (sources and numba version)."""
    h = hashlib.sha256()
    for name in SOURCES:
        h.update((_HERE / name).read_bytes())
    h.update(numba.__version__.encode())
    return h.hexdigest()[:16]


def _writable_base() -> Path | None:
    env = os.environ.get("NUMBA_CACHE_DIR")
    candidates = [Path(env)] if env else []
    candidates += [_HERE / "__pycache__", Path.home() / ".cache" / "vsd"]
    for d in candidates:
        try:
            d.mkdir(parents=True, exist_ok=True)
        except OSError:
            continue
        if os.access(d, os.W_OK):
            return d
    return None


def cache_dir() -> Path | None:
    """This version's cache directory (created), or None when nothing is writable."""
    base = _writable_base()
    if base is None:
        return None
    d = base / f"vsd-kernels-{sources_hash()}"
    try:
        d.mkdir(exist_ok=True)
    except OSError:
        return None
    return d


def _configure() -> bool:
    d = cache_dir()
    if d is None:
        return False
    numba.config.CACHE_DIR = str(d)
    return True


CACHE_ENABLED = _configure()


def helper(fn):
    """A kernel called only from other kernels: typed and compiled when a caller compiles, and
    cached inside that caller (a warm start never compiles or loads it on its own)."""
    return njit(cache=CACHE_ENABLED, nogil=False, fastmath=False, error_model="numpy")(fn)


def kernel(signature):
    """An entry point called from Python: eagerly compiled (at import, or loaded from the
    cache), GIL held, numpy error model (1/0 gives inf as in numpy instead of raising), no
    fastmath (bit-for-bit IEEE order)."""
    return njit(signature, cache=CACHE_ENABLED, nogil=False, fastmath=False, error_model="numpy")
