"""The one numba decorator every kernel uses, and whether its on-disk cache works here.

Kernels are compiled with ``cache=True`` so a daemon start loads machine code from the cache
(``NUMBA_CACHE_DIR`` when set, else ``__pycache__`` beside the sources when writable, else the
user's cache directory) instead of compiling.  A service user with none of those writable
still runs: the kernels are then compiled at every start (``CACHE_ENABLED`` says which).
Never ``nogil``: the control thread must keep the GIL through its whole step (DESIGN.md).
"""

from __future__ import annotations

from numba import njit


def _cache_works() -> bool:
    # numba refuses cache=True at decoration time when it finds no writable place for this file
    try:
        njit(cache=True)(_probe)
    except RuntimeError:
        return False
    return True


def _probe() -> int:
    return 0


CACHE_ENABLED = _cache_works()


def helper(fn):
    """A kernel called only from other kernels: typed and compiled when a caller compiles, and
    cached inside that caller (a warm start never compiles or loads it on its own)."""
    return njit(cache=CACHE_ENABLED, nogil=False, fastmath=False, error_model="numpy")(fn)


def kernel(signature):
    """An entry point called from Python: eagerly compiled (at import, or loaded from the cache), GIL held, numpy error model
    (1/0 gives inf as in numpy instead of raising), no fastmath (bit-for-bit IEEE order)."""
    return njit(signature, cache=CACHE_ENABLED, nogil=False, fastmath=False, error_model="numpy")
