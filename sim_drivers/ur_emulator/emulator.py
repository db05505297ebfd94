"""Wiring of the emulated controller: servers, the control-cycle thread, scheduled faults.

``URControllerEmulator(options).start()`` binds every port on ``options.address`` (RTDE 30004,
dashboard 29999, script 30003, fault port), starts the tick thread, and returns; ``close()``
stops everything.  Run it in its own process (``python -m vsd.sim_drivers.ur_emulator`` or
``vsd emulate ur``): ur_rtde's constructors hold the GIL while connecting, so an emulator in
the client's process would deadlock.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np

from .controller import VERSIONS, Controller
from .fault_port import DEFAULT_PORT, FaultPort, apply_fault
from .kinematics import MODELS
from .line_servers import DashboardServer, ScriptServer
from .rtde_server import Faults, RTDEServer


def set_fifo(priority: int) -> None:
    """SCHED_FIFO for the calling thread (a real controller's cycle is hard realtime; on a shared
    machine this keeps the 500 Hz stream steady).  Silently stays normal without the right."""
    if priority <= 0:
        return
    import os

    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError):
        pass


@dataclass
class EmulatorOptions:
    address: str = "127.0.0.1"
    controller_version: str = "5.11"
    model: str = "ur5e"
    q0: np.ndarray = field(default_factory=lambda: np.zeros(6))
    flange_T_tcp: np.ndarray | None = None
    fault_port: int = DEFAULT_PORT
    unlock_delay_s: float = 5.0
    seed: int = 0
    echo_registers: bool = True
    #: SCHED_FIFO priority of the control-cycle and RTDE threads (0: normal scheduling)
    rt_priority: int = 0
    #: (time_s after start, command, args) faults to inject on schedule
    scheduled_faults: list = field(default_factory=list)


class URControllerEmulator:
    def __init__(self, options: EmulatorOptions):
        self.options = options
        version = VERSIONS[options.controller_version]
        self.ctrl = Controller(MODELS[options.model], version, options.q0, options.flange_T_tcp,
                               unlock_delay_s=options.unlock_delay_s,
                               echo_registers=options.echo_registers)
        self.faults = Faults(options.seed)
        refuse = lambda: self.faults.refuse_until_ns  # noqa: E731
        a = options.address
        made = []
        try:  # bind everything or nothing (a caller may retry while the address frees up)
            self.rtde = RTDEServer(self.ctrl, a, 30004, self.faults, rt_priority=options.rt_priority)
            made.append(self.rtde)
            self.dashboard = DashboardServer(self.ctrl, a, 29999, refuse)
            made.append(self.dashboard)
            self.script = ScriptServer(self.ctrl, a, 30003, refuse)
            made.append(self.script)
            self.fault_port = FaultPort(self, a, options.fault_port)
        except OSError:
            for server in made:
                server.close()
            raise
        self.ctrl.unread_input_bytes = self.rtde.unread_input_bytes
        self._stop = threading.Event()
        self._tick_thread = threading.Thread(target=self._run_ticks, name="control-cycle", daemon=True)
        self._fault_thread = threading.Thread(target=self._run_scheduled, name="faults", daemon=True)

    def start(self) -> None:
        for s in (self.rtde, self.dashboard, self.script, self.fault_port):
            s.start()
        self._tick_thread.start()
        if self.options.scheduled_faults:
            self._fault_thread.start()

    def drop_connections(self) -> int:
        return self.rtde.drop_all() + self.dashboard.drop_all() + self.script.drop_all()

    def _run_ticks(self) -> None:
        """The control cycle on absolute deadlines; model time follows wall time.

        When the thread wakes late it runs the missed cycles (up to 10) back to back and
        streams once, which is what a loaded controller's RTDE does (packages are dropped,
        the motion stays on time).
        """
        set_fifo(self.options.rt_priority)
        period_ns = int(round(1e9 / self.ctrl.rate_hz))
        nxt = time.monotonic_ns()
        while not self._stop.is_set():
            now = time.monotonic_ns()
            if now < nxt:
                time.sleep((nxt - now) * 1e-9)
                continue
            n = 0
            self.ctrl.tick_late_ns = now - nxt
            while nxt <= now and n < 10:
                self.ctrl.tick()
                nxt += period_ns
                n += 1
            if n > 1:
                self.ctrl.stats["late_ticks"] += n - 1
            if nxt <= now:
                nxt = now + period_ns
            self.rtde.stream()

    def _run_scheduled(self) -> None:
        t0 = time.monotonic()
        for at_s, cmd, args in sorted(self.options.scheduled_faults, key=lambda f: f[0]):
            if self._stop.wait(max(0.0, t0 + at_s - time.monotonic())):
                return
            apply_fault(self, cmd, args)

    def wait(self, timeout_s: float | None = None) -> bool:
        return self._stop.wait(timeout_s)

    def close(self) -> None:
        self._stop.set()
        for s in (self.fault_port, self.rtde, self.dashboard, self.script):
            s.close()
        if self._tick_thread.is_alive():
            self._tick_thread.join(timeout=1.0)
