"""Fixed-period scheduling on absolute deadlines, with timing statistics.

``FixedPeriodScheduler.wait()`` sleeps until ``deadline - spin`` and busy-waits the rest
(sleep-then-spin: on this kind of VM a plain sleep wakes up to ~1.2 ms late at p99).  When a
cycle overruns so far that whole periods were skipped, the missed ticks are counted and the
grid is kept (``next += k * period``): commands stay on the robot's cycle, never bunch up.
Timing samples go into preallocated arrays so the hot path does not allocate.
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
        }


class FixedPeriodScheduler:
    """Absolute-deadline scheduler.

    ``clock``: object with ``now_ns()`` and ``sleep_until(ns)``; ``period_ns``; ``spin_ns``:
    busy-wait window before each deadline (0 disables spinning).  Use::

        sched.start()
        while running:
            lateness_ns = sched.wait()      # returns at (or after) the next deadline
            ... cycle work ...
            sched.done()                    # records compute time, detects overruns
    """

    def __init__(self, clock, period_ns: int, spin_ns: int = 200_000, stats: TimingStats | None = None):
        if period_ns <= 0:
            raise ValueError("period_ns must be > 0")
        self.clock = clock
        self.period_ns = int(period_ns)
        self.spin_ns = int(spin_ns)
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
            clock.sleep_until(deadline - self.spin_ns)
            now = clock.now_ns()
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

    def done(self) -> int:
        """Call at the end of the cycle's work; returns the compute time in ns."""
        end = self.clock.now_ns()
        compute = end - self.cycle_start_ns
        if end > self.next_deadline_ns:
            self.stats.overruns += 1
        self.stats.record(self.raw_lateness_ns, compute)
        return compute
