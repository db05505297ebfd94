"""The fixed-period scheduler on a fake clock: absolute deadlines, overruns, missed ticks."""

from vsd.runtime.clock import FakeClock
from vsd.runtime.loop import FixedPeriodScheduler

PERIOD = 2_000_000  # 2 ms


class SteppingClock(FakeClock):
    """A fake clock whose every read advances time a little, so a spin loop terminates."""

    def __init__(self, step_ns=1_000):
        super().__init__()
        self.step_ns = step_ns

    def now_ns(self):
        self._t += self.step_ns
        return self._t


def test_deadlines_are_absolute_and_do_not_drift():
    clock = FakeClock()
    sched = FixedPeriodScheduler(clock, PERIOD, spin_ns=0)
    t0 = clock.now_ns()
    sched.start()
    wakeups = []
    for _ in range(100):
        sched.wait()
        wakeups.append(clock.now_ns())
        clock.advance_ns(300_000)  # 0.3 ms of work each cycle
        sched.done()
    assert wakeups == [t0 + (k + 1) * PERIOD for k in range(100)]
    assert sched.stats.missed == 0 and sched.stats.overruns == 0
    s = sched.stats.summary()
    assert s["cycles"] == 100 and s["lateness_us"]["max"] == 0.0
    assert abs(s["compute_us"]["p50"] - 300.0) < 1e-6


def test_overrun_counts_missed_ticks_and_keeps_the_grid():
    clock = FakeClock()
    sched = FixedPeriodScheduler(clock, PERIOD, spin_ns=0)
    t0 = clock.now_ns()
    sched.start()
    sched.wait()
    clock.advance_ns(int(5.5 * PERIOD))  # a stuck cycle: 5.5 periods
    sched.done()
    assert sched.stats.overruns == 1
    lateness = sched.wait()
    # Woke at t0 + 6.5 P: deadlines 2P..5P were missed (4), 6P is served 0.5 P late, 7P is next.
    assert sched.stats.missed == 4
    assert lateness == int(0.5 * PERIOD)  # against the deadline now served
    sched.done()
    assert sched.stats.max_lateness_ns == int(4.5 * PERIOD)  # stats: against the first one missed
    sched.wait()
    assert clock.now_ns() == t0 + 7 * PERIOD


def test_spin_wait_returns_at_the_deadline():
    clock = SteppingClock(step_ns=1_000)
    sched = FixedPeriodScheduler(clock, PERIOD, spin_ns=200_000)
    sched.start()
    for _ in range(10):
        late = sched.wait()
        assert 0 <= late <= 2_000  # within two clock steps of the deadline
        sched.done()
