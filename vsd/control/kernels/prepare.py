"""Loading the compiled step at start-up without ever compiling on the control thread.

``load_servo_command(mode)``:
  * ``"numpy"``: None (the controller runs the numpy reference);
  * ``"compiled"``: import the kernels here and now (compiling them if the cache is cold:
    ~10-30 s on a 2-vCPU VM; benchmarks and tests use this);
  * ``"auto"`` (the daemon): when a stamp says a previous build of these very sources
    completed with this numba and Python, import (a warm load: ~0.5-1 s, see ``vsd bench
    step``); otherwise start one background build process (niced, SCHED_OTHER, one at a time:
    a lock file) that fills numba's cache and writes the stamp, and return None, so this run
    uses the numpy path and the next start the compiled one.  Without numba: None.

``python -m vsd.control.kernels.prepare`` is that build (also usable after an install).
The stamp lives in the cache directory of exactly these sources (``vsd-kernels-<hash>``
under ``NUMBA_CACHE_DIR`` when set, else the kernels' ``__pycache__`` when writable, else
``~/.cache/vsd``; see :mod:`vsd.control.kernels._jit`).
"""

from __future__ import annotations

import fcntl
import hashlib
import importlib.util
import os
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path

_STAMP = "vsd-kernels.stamp"


def _stamp_dir() -> Path | None:
    # beside the cache of exactly these sources (see vsd.control.kernels._jit); without
    # importing numba, which a stale cache must not cost the start-up
    base = None
    env = os.environ.get("NUMBA_CACHE_DIR")
    here = Path(__file__).resolve().parent
    for d in ([Path(env)] if env else []) + [here / "__pycache__", Path.home() / ".cache" / "vsd"]:
        try:
            d.mkdir(parents=True, exist_ok=True)
        except OSError:
            continue
        if os.access(d, os.W_OK):
            base = d
            break
    if base is None:
        return None
    return base / f"vsd-kernels-{_sources_hash(here)}"


def _sources_hash(here: Path) -> str:
    # the same hash as vsd.control.kernels._jit.sources_hash, computed without numba
    from vsd.control.kernels import _jit_sources  # noqa: PLC0415

    h = hashlib.sha256()
    for name in _jit_sources.SOURCES:
        h.update((here / name).read_bytes())
    h.update(metadata.version("numba").encode())
    return h.hexdigest()[:16]


def _fingerprint() -> str:
    return f"{_sources_hash(Path(__file__).resolve().parent)} {sys.version} {platform.machine()}"


def stamp_is_fresh() -> bool:
    """True when a completed build of these sources is recorded (the cache should be warm)."""
    d = _stamp_dir()
    try:
        return d is not None and (d / _STAMP).read_text().strip() == _fingerprint()
    except OSError:
        return False


def _write_stamp() -> None:
    d = _stamp_dir()
    if d is None:
        return
    d.mkdir(parents=True, exist_ok=True)
    tmp = d / f"{_STAMP}.{os.getpid()}"
    try:
        tmp.write_text(_fingerprint() + "\n")
        tmp.replace(d / _STAMP)
    except OSError:
        pass


def numba_available() -> bool:
    """Without importing it (0.3-0.8 s): a stale cache must not cost the start-up that."""
    return importlib.util.find_spec("numba") is not None


def compiled_ready() -> bool:
    """"auto"'s choice: numba is installed and the cache holds a build of these sources."""
    return numba_available() and stamp_is_fresh()


def import_servo_command():
    """Import (compile or load) the fused kernel; records the stamp."""
    from vsd.control.kernels.step import servo_command  # noqa: PLC0415

    _write_stamp()
    return servo_command


def start_background_build() -> subprocess.Popen | None:
    """One niced build process filling the cache (None if it could not start)."""
    try:
        return subprocess.Popen([sys.executable, "-P", "-m", "vsd.control.kernels.prepare"],
                                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL, start_new_session=True,
                                preexec_fn=lambda: os.nice(19))
    except OSError:
        return None


def load_servo_command(mode: str = "auto"):
    """The compiled ``servo_command`` kernel, or None for the numpy path (see module doc)."""
    if mode == "numpy":
        return None
    if mode not in ("auto", "compiled"):
        raise ValueError(f"kernels must be auto, compiled or numpy, got {mode!r}")
    if not numba_available():
        if mode == "compiled":
            raise ImportError("the compiled control kernels need numba (pip install numba)")
        return None
    if mode == "compiled" or compiled_ready():
        return import_servo_command()
    start_background_build()
    return None


def _build() -> int:
    d = _stamp_dir()
    if d is not None:
        d.mkdir(parents=True, exist_ok=True)
    lock = open(d / f"{_STAMP}.lock", "w") if d is not None else None
    if lock is not None:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return 0  # another build is running
    import_servo_command()
    from vsd.control.kernels import laws  # noqa: F401, PLC0415
    return 0


if __name__ == "__main__":
    sys.exit(_build())
