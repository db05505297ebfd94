"""Fixed-period scheduling on absolute deadlines, with timing statistics.

``FixedPeriodScheduler.wait()`` sleeps until ``deadline - window`` and busy-waits the rest
(sleep-then-spin: on this kind of VM a plain sleep wakes up to ~1.2 ms late at p99).  When a
cycle overruns so far that whole periods were skipped, the missed ticks are counted and the
grid is kept (``next += k * period``): commands stay on the robot's cycle, never bunch up.
Timing samples go into preallocated arrays so the hot path does not allocate.

The spin window adapts to how late the sleep actually wakes up (``adaptive``, the default):
it tracks a high quantile (``SPIN_QUANTILE``) of the sleep's wake-up overshoot with a
Robbins-Monro step (up ``SPIN_STEP_UP_NS`` on an overshoot beyond the estimate, down by
``(1 - q) / q`` of that otherwise), plus ``SPIN_MARGIN_NS``, bounded by the configured
``spin_ns`` (the most it ever spins; also where it starts) and ``SPIN_MIN_NS``.  Spinning is
pure CPU: at 500 Hz a 200 us window is 10 % of a core, while a SCHED_FIFO sleep on this VM
wakes ~35 us late at p50 and ~70 us at p99 under load (measure it: ``vsd bench wake``).  A wake-up later
than the window makes that cycle late by the excess, as with a fixed window too short.
"""

from __future__ import annotations

import numpy as np


class TimingStats:
    """Per-cycle lateness and compute time (ns) in preallocated rings of ``capacity``."""

    def __init__(self, capacity: int = 1 << 20):
        self.capacity = capacity
        self.lateness_ns = np.zeros(capacity, dtype=np.int64)
        self.compute_ns = np.zeros(capacity, dtype=np.int64)
        self.cycles = 0
        self.missed = 0  # periods skipped entirely (no command sent in them)
        self.overruns = 0  # cycles whose compute ran past the next deadline
        self.max_lateness_ns = 0
        self.spin_window_sum_ns = 0  # sum over the waits of the spin window used (ns)
        self.spin_waits = 0
        self.spin_window_ns = 0  # the window of the last wait

    def record(self, lateness_ns: int, compute_ns: int) -> None:
        i = self.cycles % self.capacity
        self.lateness_ns[i] = lateness_ns
        self.compute_ns[i] = compute_ns
        self.cycles += 1
        if lateness_ns > self.max_lateness_ns:
            self.max_lateness_ns = lateness_ns

    def _window(self, arr: np.ndarray) -> np.ndarray:
        n = min(self.cycles, self.capacity)
        return arr[:n]

    def summary(self, skip: int = 0) -> dict:
        """Percentiles in microseconds over the recorded cycles (after ``skip`` warm-up cycles)."""
        lat = self._window(self.lateness_ns)[skip:] / 1000.0
        comp = self._window(self.compute_ns)[skip:] / 1000.0

        def pct(a: np.ndarray) -> dict:
            if a.size == 0:
                return {"p50": 0.0, "p99": 0.0, "p999": 0.0, "max": 0.0, "mean": 0.0}
            p50, p99, p999 = np.percentile(a, [50, 99, 99.9])
            return {"p50": round(float(p50), 2), "p99": round(float(p99), 2),
                    "p999": round(float(p999), 2), "max": round(float(a.max()), 2),
                    "mean": round(float(a.mean()), 2)}

        late = lat[lat > 100.0].size
        return {
            "cycles": self.cycles,
            "missed_deadlines": self.missed,
            "overruns": self.overruns,
            "late_over_100us_pct": round(100.0 * late / max(1, lat.size), 4),
            "lateness_us": pct(lat),
            "compute_us": pct(comp),
            "spin_window_us": {"mean": round(self.spin_window_sum_ns / max(1, self.spin_waits) / 1000.0, 1),
                               "last": round(self.spin_window_ns / 1000.0, 1)},
        }


SPIN_QUANTILE = 0.995  # the wake-up overshoot the window covers (1 cycle in 200 may be late)
SPIN_STEP_UP_NS = 25_000
SPIN_MARGIN_NS = 10_000
SPIN_MIN_NS = 20_000


class FixedPeriodScheduler:
    """Absolute-deadline scheduler.

    ``clock``: object with ``now_ns()`` and ``sleep_until(ns)``; ``period_ns``; ``spin_ns``:
    busy-wait window before each deadline (0 disables spinning); ``adaptive``: the window
    follows the measured wake-up overshoot, at most ``spin_ns`` (see the module docstring;
    False: always ``spin_ns``).  ``window_ns`` is the current window; ``mean_window_ns()``
    its mean over the cycles waited.  Use::

        sched.start()
        while running:
            lateness_ns = sched.wait()      # returns at (or after) the next deadline
            ... cycle work ...
            sched.done()                    # records compute time, detects overruns
    """

    def __init__(self, clock, period_ns: int, spin_ns: int = 200_000, stats: TimingStats | None = None,
                 adaptive: bool = True):
        if period_ns <= 0:
            raise ValueError("period_ns must be > 0")
        self.clock = clock
        self.period_ns = int(period_ns)
        self.spin_ns = int(spin_ns)
        self.adaptive = bool(adaptive)
        self.window_ns = self.spin_ns
        self._overshoot_q_ns = max(0, self.spin_ns - SPIN_MARGIN_NS)  # the quantile estimate
        self._step_down_ns = SPIN_STEP_UP_NS * (1.0 - SPIN_QUANTILE) / SPIN_QUANTILE
        self.stats = stats or TimingStats()
        self.next_deadline_ns = 0
        self.cycle_start_ns = 0
        self.last_lateness_ns = 0
        self.raw_lateness_ns = 0

    def start(self, t0_ns: int | None = None) -> None:
        now = self.clock.now_ns() if t0_ns is None else t0_ns
        self.next_deadline_ns = now + self.period_ns

    def wait(self) -> int:
        clock = self.clock
        deadline = self.next_deadline_ns
        if self.spin_ns > 0:
            wake = deadline - self.window_ns
            slept = self.adaptive and clock.now_ns() < wake
            clock.sleep_until(wake)
            now = clock.now_ns()
            if slept:
                self._track_overshoot(now - wake)
            st = self.stats
            st.spin_window_sum_ns += self.window_ns
            st.spin_waits += 1
            st.spin_window_ns = self.window_ns
            while now < deadline:
                now = clock.now_ns()
        else:
            clock.sleep_until(deadline)
            now = clock.now_ns()
        lateness = now - deadline
        # Stats keep the raw lateness against the first deadline not met (a 6 ms stall shows as
        # 6 ms, not as "missed 2, 2 ms late").
        self.raw_lateness_ns = lateness
        # Re-grid after an overrun: skip the deadlines already passed, count them as missed.
        if lateness >= self.period_ns:
            skipped = lateness // self.period_ns
            self.stats.missed += int(skipped)
            deadline += skipped * self.period_ns
            lateness = now - deadline
        self.next_deadline_ns = deadline + self.period_ns
        self.cycle_start_ns = now
        self.last_lateness_ns = lateness
        return lateness

    def _track_overshoot(self, overshoot_ns: int) -> None:
        """One wake-up overshoot (ns) into the quantile estimate and the window."""
        q = self._overshoot_q_ns
        if overshoot_ns > q:
            q += SPIN_STEP_UP_NS
        else:
            q = max(0.0, q - self._step_down_ns)
        self._overshoot_q_ns = q
        self.window_ns = int(min(self.spin_ns, max(SPIN_MIN_NS, q + SPIN_MARGIN_NS)))

    def mean_window_ns(self) -> float:
        """The mean spin window (ns) over the waits so far (0 before the first)."""
        st = self.stats
        return st.spin_window_sum_ns / st.spin_waits if st.spin_waits else 0.0

    def done(self) -> int:
        """Call at the end of the cycle's work; returns the compute time in ns."""
        end = self.clock.now_ns()
        compute = end - self.cycle_start_ns
        if end > self.next_deadline_ns:
            self.stats.overruns += 1
        self.stats.record(self.raw_lateness_ns, compute)
        return compute
