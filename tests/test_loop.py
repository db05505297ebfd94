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


class OvershootClock(SteppingClock):
    """A stepping clock whose sleep wakes ``overshoot_ns`` after the time asked for."""

    def __init__(self, overshoot_ns=0):
        super().__init__(step_ns=500)
        self.overshoot_ns = overshoot_ns
        self.sleeps = []

    def sleep_until(self, t_ns):
        if t_ns > self._t:
            self.sleeps.append(t_ns)
            self._t = t_ns + self.overshoot_ns


def run_cycles(sched, clock, n, work_ns=300_000):
    lates = []
    for _ in range(n):
        lates.append(sched.wait())
        clock.advance_ns(work_ns)
        sched.done()
    return lates


def test_adaptive_spin_window_shrinks_to_what_the_wake_up_needs_and_grows_back():
    from vsd.runtime.loop import SPIN_MARGIN_NS, SPIN_MIN_NS, SPIN_STEP_UP_NS

    clock = OvershootClock(overshoot_ns=5_000)
    sched = FixedPeriodScheduler(clock, PERIOD, spin_ns=200_000)
    sched.start()
    assert sched.window_ns == 200_000  # starts at the configured (largest) window
    lates = run_cycles(sched, clock, 3000)
    # 5 us overshoot: down to the floor, stepping up when an overshoot passes the estimate
    assert SPIN_MIN_NS <= sched.window_ns <= 5_000 + SPIN_STEP_UP_NS + SPIN_MARGIN_NS
    assert max(lates) <= 2_000  # and every cycle still started at its deadline
    # The sleep got slower (80 us late): the window follows, every cycle on time again.
    clock.overshoot_ns = 80_000
    lates = run_cycles(sched, clock, 3000)
    assert 80_000 < sched.window_ns <= 80_000 + SPIN_MARGIN_NS + SPIN_STEP_UP_NS
    assert sum(late > 2_000 for late in lates[-1000:]) <= 10  # ~0.5 % may be late
    # Never more than the configured window, however late the sleep wakes.
    clock.overshoot_ns = 500_000
    run_cycles(sched, clock, 500)
    assert sched.window_ns == 200_000
    assert 0 < sched.mean_window_ns() <= 200_000


def test_fixed_spin_window_when_not_adaptive_and_no_spin_at_zero():
    clock = OvershootClock(overshoot_ns=5_000)
    sched = FixedPeriodScheduler(clock, PERIOD, spin_ns=200_000, adaptive=False)
    sched.start()
    run_cycles(sched, clock, 500)
    assert sched.window_ns == 200_000
    t0 = clock.sleeps[0]
    assert (t0 + 200_000) % PERIOD == sched.next_deadline_ns % PERIOD  # slept to deadline - 200 us
    clock = OvershootClock(overshoot_ns=5_000)
    sched = FixedPeriodScheduler(clock, PERIOD, spin_ns=0)
    sched.start()
    lates = run_cycles(sched, clock, 100)
    assert sched.window_ns == 0 and min(lates) >= 5_000  # no spin: the sleep's overshoot is the lateness
