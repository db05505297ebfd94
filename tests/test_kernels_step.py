"""The compiled control step against the numpy one: ServoController(kernels="compiled")
stepped with the very inputs of a numpy controller driving the simulated robot gives the same
command every cycle (1e-12, relative to its size, floor 1), for every law, with prediction
and target-motion estimation on and off; and its step keeps the GIL (a busy Python thread
cannot delay it by a switch interval)."""

import sys
import threading
import time

import numpy as np
import pytest

from vsd.bench.step import Rig, max_relative_difference
from vsd.control.laws import LAWS

CONTROL_OPTIONS = [{}, {"predict": False}, {"target_motion": "none"}]


def run_pair(law, cycles=600, control=None):
    rig = Rig(law)
    if control:
        # the same rig with other control options: rebuild both controllers on a patched config
        from dataclasses import replace

        from vsd.runtime.controller import ServoController

        cfg = replace(rig.cfg, control=replace(rig.cfg.control, **control))
        rig.cfg = cfg
        jac = getattr(rig.robot, "jacobian", None)
        rig.controllers = [ServoController(cfg, rig.robot.info, jac, kernels=k) for k in ("numpy", "compiled")]
    try:
        commands = [[], []]
        rig.run(cycles, None, commands)
        modes = {c.status.mode for c in rig.controllers}
        assert [c.kernels for c in rig.controllers] == ["numpy", "compiled"]
        return np.array(commands[0]), np.array(commands[1]), modes, rig
    finally:
        rig.close()


@pytest.mark.parametrize("law", list(LAWS))
@pytest.mark.parametrize("control", CONTROL_OPTIONS, ids=["default", "no-predict", "no-estimate"])
def test_compiled_step_gives_the_numpy_command(law, control):
    ref, fast, modes, rig = run_pair(law, control=control)
    assert np.any(np.abs(ref) > 1e-6)  # it did command something
    assert modes <= {"servoing", "converged"}, modes
    assert max_relative_difference(fast, ref) <= 1e-12
    a, b = rig.controllers
    assert a.status.rank == b.status.rank
    assert abs(a._error_x - b._error_x) <= 1e-12


@pytest.mark.parametrize("law", ["ibvs", "ptu"])
def test_compiled_step_with_its_start_up_blend_gives_the_numpy_command_through_restarts(law):
    """The compiled step applies the joined start-up blend itself: commands equal to the
    numpy path's (which blends in Python) through the first start, a disable/enable restart,
    a law change and a lost target, and the blend really is in the compiled command."""
    rig = Rig(law, kernels=("numpy", "compiled", "compiled"))
    rig.controllers[2].blend.factor = lambda t_s: None  # this one blends in Python
    try:
        commands = [[], [], []]
        fused = 0
        for k in range(900):
            if k == 250:
                for c in rig.controllers:
                    c.submit("disable")
            if k == 300:
                for c in rig.controllers:
                    c.submit("enable")
            if k == 500 and law != "ptu":
                for c in rig.controllers:
                    c.submit("law", "ibvs-mean")
            if 700 <= k < 720:
                rig.meas = None  # no measurement: target lost, then servoing again
                rig.pending.clear()
            rig.run(1, None, commands)
            fused += rig.controllers[1]._blend_factor is not None
        ref, fast, unfused = (np.array(c) for c in commands)
        assert max_relative_difference(fast, ref) <= 1e-12
        assert np.array_equal(fast, unfused)  # the same arithmetic in the kernel as in Python
        assert [np.signbit(x).tolist() for x in fast] == [np.signbit(x).tolist() for x in unfused]
        assert fused > 500  # the compiled step blended in most cycles
        # right after the restart the blend still matters (the command is not the law's)
        assert np.max(np.abs(ref[300:320])) > 0.0
    finally:
        rig.close()


def test_compiled_step_refuses_a_point_behind_the_camera_like_numpy():
    rig = Rig("ibvs")
    try:
        rig.run(100)
        m = rig.meas
        bad = type(m)(valid=True, seq=m.seq + 1, capture_s=m.capture_s, done_s=m.done_s,
                      points_px=m.points_px, Z=m.Z * np.array([1.0, -1.0, 1.0, 1.0]), c_T_o=m.c_T_o)
        state = rig.robot.read_state()
        for ctl in rig.controllers:
            ctl.step(rig.t, state, bad)
        assert [c.status.mode for c in rig.controllers] == ["target_lost", "target_lost"]
    finally:
        rig.close()


SWITCH_S = 0.005
CALLS = 20


def best_time(fn, repeats):
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(CALLS):
            fn()
        best = min(best, time.perf_counter() - t0)
    return best


@pytest.mark.timeout(120)
@pytest.mark.parametrize("law", ["ibvs", "ptu", "2.5d"])
def test_compiled_step_keeps_the_gil_next_to_a_busy_thread(law):
    rig = Rig(law, ("compiled",))
    try:
        rig.run(100)
        ctl = rig.controllers[0]
        state = rig.robot.read_state()
        meas = rig.meas
        t = [rig.t]

        def step():
            t[0] += 1e-5  # time moves, the measurement stays fresh
            ctl.step(t[0], state, meas)

        old = sys.getswitchinterval()
        stop = threading.Event()

        def spin():  # a pure-Python thread that always wants the GIL
            while not stop.is_set():
                pass

        th = threading.Thread(target=spin)
        sys.setswitchinterval(SWITCH_S)
        th.start()
        try:
            # positive control: a call that releases the GIL pays about a switch interval each
            # time -- unless the OS does not run the busy thread at all (a saturated machine):
            # then nothing here can be measured
            if best_time(lambda: time.sleep(0), 3) <= 0.5 * CALLS * SWITCH_S:
                pytest.skip("the busy thread did not get a CPU: GIL hand-offs cannot be observed now")
            step()
            # best of 30: a forced switch (every 5 ms) or an OS preemption on a loaded machine
            # falls inside some of the ~1 ms windows, not inside all of them
            assert best_time(step, 30) < 0.25 * CALLS * SWITCH_S
            assert ctl.status.mode in ("servoing", "converged")
        finally:
            stop.set()
            th.join()
            sys.setswitchinterval(old)
    finally:
        rig.close()


def test_no_kernel_is_compiled_to_release_the_gil():
    """By construction: numba code holds the GIL unless compiled with nogil=True, and the
    kernels call no library that could release it (no LAPACK/BLAS: plain loops).  The timing
    test above cannot see a release of a few microseconds (the other thread has no time to
    take the interpreter), so this checks the construction itself."""
    from numba.core.registry import CPUDispatcher

    from vsd.control.kernels import geometry, laws, linalg, step

    kernels = [obj for mod in (linalg, geometry, laws, step) for obj in vars(mod).values()
               if isinstance(obj, CPUDispatcher)]
    assert len(kernels) >= 20
    for k in kernels:
        assert not k.targetoptions.get("nogil", False), k.py_func.__name__


def test_auto_loads_only_a_stamped_cache_and_otherwise_builds_in_the_background(tmp_path, monkeypatch):
    from vsd.control.kernels import prepare

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    builds = []
    monkeypatch.setattr(prepare, "start_background_build", lambda: builds.append(1))
    assert not prepare.stamp_is_fresh()
    assert prepare.load_servo_command("auto") is None  # cold: numpy this run, never a compile here
    assert builds == [1]
    prepare._write_stamp()  # what a finished build leaves
    assert prepare.stamp_is_fresh()
    (prepare._stamp_dir() / prepare._STAMP).write_text("another build\n")
    assert not prepare.stamp_is_fresh()
    assert prepare.load_servo_command("numpy") is None
    with pytest.raises(ValueError):
        prepare.load_servo_command("fast")
