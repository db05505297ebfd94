"""The laws must keep the GIL through their hot path (DESIGN.md pitfalls): the daemon's FIFO
control thread would otherwise hand the interpreter to another thread mid-cycle and wait up
to a whole switch interval to get it back."""

import sys
import threading
import time

import numpy as np
import pytest

from vsd.control.laws import LAWS, Features
from vsd.sim.cases import builtin_case
from vsd.sim.closed_loop import IdealCamera, goal_for

SWITCH_S = 0.005
CALLS = 20


def times(fn, repeats):
    """Seconds taken by CALLS calls of ``fn``, ``repeats`` times."""
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(CALLS):
            fn()
        out.append(time.perf_counter() - t0)
    return out


def best_time(fn, repeats):
    return min(times(fn, repeats))


@pytest.mark.timeout(60)
def test_no_law_releases_the_gil_next_to_a_busy_thread():
    case = builtin_case("general")
    m = IdealCamera(case).measure(case.w_T_c0, 0)
    goal = goal_for(case)
    J = np.zeros((6, 2))
    J[4, 0] = J[3, 1] = 1.0
    calls = {name: (lambda law=law, f=Features(m.xy, m.Z, m.c_T_o, J if name == "ptu" else None):
                    law(f, goal, 1.0)) for name, law in LAWS.items()}
    old = sys.getswitchinterval()
    stop = threading.Event()

    def spin():  # a pure-Python thread that always wants the GIL
        while not stop.is_set():
            pass

    t = threading.Thread(target=spin)
    sys.setswitchinterval(SWITCH_S)
    t.start()
    try:
        # positive control: a call that releases the GIL pays about a switch interval each time
        # the busy thread holds it.  The slowest repeat: on a loaded machine the busy thread is
        # often off the CPU, and a release then costs nothing (best of 3 was 1.1 ms once)
        control = max(times(lambda: time.sleep(0), 10))
        assert control > 0.5 * CALLS * SWITCH_S
        for name, fn in calls.items():
            fn()
            assert best_time(fn, 10) < 0.25 * CALLS * SWITCH_S, name
    finally:
        stop.set()
        t.join()
        sys.setswitchinterval(old)
