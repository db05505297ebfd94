"""Realtime set-up for the control thread, with graceful fallback and a report of what worked.

Only the calling thread is raised to SCHED_FIFO (threads created after it would inherit
FIFO, so call this last, after the vision process and helper threads exist).  Holding
/dev/cpu_dma_latency at 0 keeps the CPU out of deep idle states (idle wake-ups are the main
source of lateness on this kind of VM).  mlockall avoids page faults in the loop.
"""

from __future__ import annotations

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
