"""Realtime set-up for the control thread, with graceful fallback and a report of what worked.

Only the calling thread is raised to SCHED_FIFO (threads created after it would inherit
FIFO, so call this last, after the vision process and helper threads exist).  Holding
/dev/cpu_dma_latency at 0 keeps the CPU out of deep idle states (idle wake-ups are the main
source of lateness on this kind of VM).  mlockall avoids page faults in the loop.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import struct
from dataclasses import dataclass, field

MCL_CURRENT, MCL_FUTURE = 1, 2


@dataclass
class RealtimeReport:
    fifo: bool = False
    priority: int = 0
    memory_locked: bool = False
    dma_latency_fd: int | None = None
    dma_latency_held: bool = False
    warnings: list[str] = field(default_factory=list)

    def close(self) -> None:
        if self.dma_latency_fd is not None:
            try:
                os.close(self.dma_latency_fd)
            except OSError:
                pass
            self.dma_latency_fd = None


def make_current_thread_realtime(priority: int, lock_memory: bool, cpu_dma_latency: bool) -> RealtimeReport:
    rep = RealtimeReport()
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))  # 0 = this thread
            rep.fifo, rep.priority = True, priority
        except (PermissionError, OSError) as exc:
            rep.warnings.append(f"SCHED_FIFO {priority} not permitted ({exc.strerror or exc}); running SCHED_OTHER "
                                "(grant LimitRTPRIO or CAP_SYS_NICE for realtime timing)")
        try:  # FIFO threads get zero timer slack anyway; this helps the fallback
            libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
            libc.prctl(29, 1, 0, 0, 0)  # PR_SET_TIMERSLACK = 29, 1 ns
        except Exception:
            pass
    if lock_memory:
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
            if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
                rep.memory_locked = True
            else:
                rep.warnings.append(f"mlockall failed ({os.strerror(ctypes.get_errno())}); "
                                    "grant LimitMEMLOCK=infinity or CAP_IPC_LOCK")
        except Exception as exc:
            rep.warnings.append(f"mlockall unavailable: {exc}")
    if cpu_dma_latency:
        try:
            fd = os.open("/dev/cpu_dma_latency", os.O_WRONLY)
            os.write(fd, struct.pack("i", 0))
            rep.dma_latency_fd = fd
            rep.dma_latency_held = True
        except OSError as exc:
            rep.warnings.append(f"/dev/cpu_dma_latency not held ({exc.strerror}); idle wake-ups may be late")
    return rep


#: SCHED_FIFO priority of the daemon's helper threads (relay, log writer, driver workers, the
#: waiting main thread): the lowest, above every SCHED_OTHER thread and below everything else
#: realtime.  They share the control thread's GIL: a SCHED_OTHER helper preempted while holding
#: it (a loaded machine gives SCHED_OTHER only what FIFO threads leave) holds the control thread
#: back for as long (measured: 39 ms late with a second copy of the test suite running).  They
#: are mostly asleep and do little when awake, so FIFO costs nothing else CPU.
HELPER_FIFO_PRIORITY = 1
#: the helper threads of the daemon's process, by name prefix (never vision: it computes)
HELPER_THREAD_PREFIXES = ("vsd-relay", "vsd-watchdog", "vsd-reenable", "ur-connect", "ur-supervisor",
                          "dynamixel-", "vsd-journal")


#: the flag that makes a thread's children (threads and processes) start SCHED_OTHER again:
#: nothing a helper starts (ur-rtde's child process, a restarted bus process) inherits FIFO
_RESET_ON_FORK = getattr(os, "SCHED_RESET_ON_FORK", 0)


def _raise_from_other(tid: int, priority: int) -> tuple[int, int] | None:
    """Thread ``tid`` (0: the caller) from SCHED_OTHER to SCHED_FIFO ``priority``, reset on fork.
    Returns its former (policy, priority), or None when it was already realtime or it may not."""
    try:
        policy = os.sched_getscheduler(tid)
        if policy & ~_RESET_ON_FORK != os.SCHED_OTHER:
            return None
        old = (policy, os.sched_getparam(tid).sched_priority)
        os.sched_setscheduler(tid, os.SCHED_FIFO | _RESET_ON_FORK, os.sched_param(priority))
        return old
    except (PermissionError, OSError, AttributeError):
        return None


def raise_helper_threads(threads, priority: int = HELPER_FIFO_PRIORITY) -> list[str]:
    """Put each live helper thread (``threading.Thread``, by :data:`HELPER_THREAD_PREFIXES`) of
    ``threads`` that runs SCHED_OTHER at SCHED_FIFO ``priority`` (reset on fork).  Threads
    already realtime keep their policy.  Returns the names raised (none without permission)."""
    return [t.name for t in threads
            if getattr(t, "native_id", None) is not None and t.is_alive()
            and t.name.startswith(HELPER_THREAD_PREFIXES) and _raise_from_other(t.native_id, priority) is not None]


class HelperPriority:
    """``with HelperPriority(enabled):`` the calling thread at SCHED_FIFO
    :data:`HELPER_FIFO_PRIORITY` inside, its own policy restored after (the daemon's main thread
    while it waits on the run: it wakes every 20 ms and takes the GIL each time)."""

    def __init__(self, enabled: bool, priority: int = HELPER_FIFO_PRIORITY):
        self.enabled, self.priority = enabled, priority
        self._old: tuple[int, int] | None = None

    def __enter__(self) -> HelperPriority:
        self._old = _raise_from_other(0, self.priority) if self.enabled else None
        return self

    def __exit__(self, *exc) -> None:
        if self._old is not None:
            try:
                os.sched_setscheduler(0, self._old[0], os.sched_param(self._old[1]))
            except (PermissionError, OSError):
                pass
            self._old = None


@contextlib.contextmanager
def thread_nice(value: int):
    """The calling thread at nice ``value`` inside, its own after (Linux: nice is per thread and
    inherited by the threads it starts meanwhile); unchanged without permission."""
    try:
        old = os.getpriority(os.PRIO_PROCESS, 0)
        os.setpriority(os.PRIO_PROCESS, 0, value)
    except (OSError, AttributeError):
        yield
        return
    try:
        yield
    finally:
        try:
            os.setpriority(os.PRIO_PROCESS, 0, old)
        except OSError:
            pass
