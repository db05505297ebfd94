"""The skeleton both interface-level robots share (sim arm, sim pan-tilt unit).

A commanded velocity target, a command watchdog, and lazy integration in fixed substeps of
1/rate up to "now" on an explicit clock, so the model behaves the same under the real clock
and a fake one.  Subclasses implement :meth:`_step` (one substep of their dynamics) and their
own ``read_state``/``write_command`` validation; they call :meth:`_set_target` with a command
that passed it.
"""

from __future__ import annotations

import threading

import numpy as np


class ClockedVelocityModel:
    def __init__(self, clock_ns, rate_hz: float, n_axes: int, watchdog_s: float):
        """``watchdog_s``: ramp to rest when no command arrived for that long (0 disables)."""
        self._clock_ns = clock_ns
        self._dt_ns = int(round(1e9 / rate_hz))
        self._watchdog_ns = int(watchdog_s * 1e9)
        self._n_axes = n_axes
        self._lock = threading.Lock()
        self._open = False
        self._target = np.zeros(n_axes)
        self._t_ns = clock_ns()
        self._last_cmd_ns = self._t_ns
        self._open_ns = self._t_ns

    def open(self) -> None:
        with self._lock:
            self._t_ns = self._clock_ns()
            self._last_cmd_ns = self._t_ns
            self._open_ns = self._t_ns
            self._open = True

    def close(self) -> None:
        if self._open:
            self.halt()
        self._open = False

    def halt(self) -> None:
        try:
            with self._lock:
                self._advance()
                self._target = np.zeros(self._n_axes)
        except Exception:  # halt never raises
            pass

    @property
    def target_velocity(self) -> np.ndarray:
        return self._target.copy()

    def command_effect_ns(self, write_ns: int) -> int:
        """The substep (ns, on the model's clock) from which a command written at ``write_ns``
        is applied: the first one after it (a write first integrates up to now with the old
        target).  The daemon's limiter steps by these times."""
        t_ns, dt_ns = self._t_ns, self._dt_ns  # t_ns: the last substep integrated, on the grid
        return t_ns + dt_ns * ((write_ns - t_ns) // dt_ns + 1)

    def _set_target(self, v: np.ndarray) -> None:
        with self._lock:
            self._advance()
            self._target = v
            self._last_cmd_ns = self._t_ns

    def _advance(self) -> None:
        """Integrate up to now (call with the lock held)."""
        now = self._clock_ns()
        dt_ns = self._dt_ns
        dt = dt_ns * 1e-9
        zero = None
        while self._t_ns + dt_ns <= now:
            self._t_ns += dt_ns
            target = self._target
            if self._watchdog_ns and self._t_ns - self._last_cmd_ns > self._watchdog_ns:
                if zero is None:
                    zero = np.zeros(self._n_axes)
                target = zero
            self._step(target, dt)

    def _step(self, target: np.ndarray, dt: float) -> None:
        raise NotImplementedError
