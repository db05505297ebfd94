"""``vsd bench step``: the control step (``ServoController.step``) per law, compiled kernels
beside the numpy reference in the same run, with a command-equivalence check.

Protocol (issue 11): the simulated arm (the simulated pan-tilt unit for ``ptu``) at 500 Hz
on a fake clock, the target moving on a circle, 4 points; an exact camera delivers a new
measurement every 16th cycle, 30 ms after its capture.  A numpy controller drives the robot;
a compiled controller is stepped in the same cycle with the very same inputs (time, state,
measurement), so the two are timed alternately, cycle by cycle (machine noise falls on both
alike), and their commands are compared every cycle: equal to 1e-12 (relative to the
command's size, floor 1) or the check fails.  Each step is timed alone with perf_counter_ns,
gc collected and disabled as in the daemon.
Also measured, in separate passes: the p50 of the servo command (prediction, law, mapping)
and of the limiter update inside each controller's step, and the servo-command ratio.
And the start-up cost the compiled step adds to ``vsd run`` (a fresh interpreter
importing the controller with and without loading the kernels from the cache; ``--cold``
also compiles into an empty cache).
Variants: ``ibvs+safety`` (with ``[safety]``'s envelope) and ``ibvs+kalman`` (with
``target_motion = "kalman"``), the same protocol.
Targets: ibvs compiled step <= 1/10 of the numpy step; every law's compiled step <= 30 us p50;
start-up added <= 2 s of CPU (warm cache; the wall time is printed beside it).  Exits 1 when a target or the equivalence check fails.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np

from vsd.cli.helptext import doc_summary
from vsd.config import load_config
from vsd.control.laws import LAWS
from vsd.geometry.camera import project, transform_points
from vsd.geometry.se3 import inv
from vsd.interfaces import RobotCommand
from vsd.registry import DriverContext, robot_driver_class
from vsd.runtime.clock import FakeClock
from vsd.runtime.controller import ServoController
from vsd.sim_drivers.world import SimWorld
from vsd.vision.measurement import Measurement

RATE_HZ = 500.0
MEASURE_EVERY = 16
LATENCY_CYCLES = 15  # 30 ms at 500 Hz
EQUAL_TOL = 1e-12
TARGET_RATIO = 10.0
TARGET_STEP_US = 30.0
TARGET_STARTUP_S = 2.0

#: the simulated pan-tilt unit of configs/ptu-emulated.toml, for the joint-space law
PTU_OVERRIDES = {
    "robot": {"driver": "sim-ptu", "axes": 2, "rate_hz": RATE_HZ,
              "e_T_c": {"xyz": [0.03, 0.0, 0.02], "rpy_deg": [-90.0, 0.0, -90.0]},
              "limits": {"velocity": [1.0, 1.0], "acceleration": [8.0, 8.0], "jerk": [200.0, 200.0]}},
    "target": {"points": [[-0.06, -0.06, 0.0], [0.06, -0.06, 0.0], [0.06, 0.06, 0.0], [-0.06, 0.06, 0.0]]},
    "goal": {"cd_T_o": {"xyz": [0.0, 0.0, 0.97], "rpy_deg": [0.0, 0.0, 0.0]}},
    "sim": {"w_T_b": {"xyz": [0.0, 0.0, 0.0]}, "w_T_o": {"xyz": [1.0, 0.0, 0.07], "rpy_deg": [-90.0, 0.0, -90.0]},
            "b_T_e0": {"xyz": [0.0, 0.0, 0.05]}, "target_motion": "circle", "motion_amplitude_m": 0.05,
            "motion_period_s": 10.0},
}
PTU_OPTIONS = {"tilt_offset_m": [0.0, 0.0, 0.05], "initial_deg": [6.0, -4.0]}
ARM_OVERRIDES = {"robot": {"rate_hz": RATE_HZ},
                 "sim": {"target_motion": "circle", "motion_amplitude_m": 0.02, "motion_period_s": 6.0}}
#: the step with more in it (issue 11): "law+what" runs the law with these config sections added
#: ([safety]: all four envelope kinds around the simulated arm's start, none of them active there,
#: so the guard builds and checks every row each cycle; kalman: the target observer's prediction)
VARIANTS = {
    "ibvs+safety": ("ibvs", {"safety": {"envelope": {
        "workspace_min": [0.2, -0.4, 0.1], "workspace_max": [0.8, 0.4, 0.8],
        "keepout": [{"min": [0.6, 0.2, 0.0], "max": [0.7, 0.3, 0.2]}],
        "max_tilt_deg": 45.0, "max_distance_m": 0.5}}}),
    "ibvs+kalman": ("ibvs", {"control": {"target_motion": "kalman"}}),
}


class Rig:
    """A robot, its world and an exact delayed camera on a fake clock, driven by ``drive``
    (a ServoController); ``shadow`` controllers are stepped with the same inputs."""

    def __init__(self, law: str, kernels: tuple[str, ...] = ("numpy", "compiled")):
        law, extra = VARIANTS.get(law, (law, {}))
        over = PTU_OVERRIDES if law == "ptu" else ARM_OVERRIDES
        self.cfg = load_config(None, {**over, **extra, "control": {**extra.get("control", {}), "law": law}})
        self.clock = FakeClock(start_ns=0)
        ctx = DriverContext("robot.options", self.clock.now_ns, self.cfg)
        options = PTU_OPTIONS if law == "ptu" else self.cfg.robot.options  # not merged with the arm's
        self.robot = robot_driver_class(self.cfg.robot.driver).from_config(options, ctx)
        self.robot.open()
        jac = getattr(self.robot, "jacobian", None)
        self.controllers = [ServoController(self.cfg, self.robot.info, jac, kernels=k) for k in kernels]
        self.world = SimWorld.from_config(self.cfg)
        self.space = self.robot.info.command_space
        self.t = 0.0
        self.cycle = 0
        self.pending: list[tuple[int, Measurement]] = []
        self.meas: Measurement | None = None

    def _measure(self, b_T_e: np.ndarray) -> Measurement:
        cfg = self.cfg
        c_T_o = inv(cfg.sim.w_T_b @ b_T_e @ cfg.robot.e_T_c) @ self.world.w_T_o(self.t)
        p = transform_points(c_T_o, cfg.target.points)
        return Measurement(valid=True, seq=self.cycle, capture_s=self.t, done_s=self.t + LATENCY_CYCLES / RATE_HZ,
                           points_px=project(cfg.camera.K, p), Z=p[:, 2].copy(), c_T_o=c_T_o)

    def run(self, cycles: int, times: list[list[int]] | None = None, commands=None) -> None:
        """``cycles`` control cycles; per controller, step times (ns) appended to ``times[i]``
        and commands to ``commands[i]`` when given."""
        clock = time.perf_counter_ns
        dt = 1.0 / RATE_HZ
        for _ in range(cycles):
            state = self.robot.read_state()
            if self.cycle % MEASURE_EVERY == 0:
                self.pending.append((self.cycle + LATENCY_CYCLES, self._measure(state.b_T_e)))
            while self.pending and self.pending[0][0] <= self.cycle:
                self.meas = self.pending.pop(0)[1]
            drive = None
            for i, ctl in enumerate(self.controllers):
                t0 = clock()
                cmd = ctl.step(self.t, state, self.meas)
                t1 = clock()
                if times is not None:
                    times[i].append(t1 - t0)
                if commands is not None:
                    commands[i].append(cmd.copy())
                if drive is None:
                    drive = cmd.copy()
            self.robot.write_command(RobotCommand(self.space, drive))
            self.clock.advance(dt)
            self.t += dt
            self.cycle += 1

    def close(self) -> None:
        self.robot.close()
        for ctl in self.controllers:
            ctl.limiter.release()


def max_relative_difference(a: np.ndarray, b: np.ndarray) -> float:
    """max |a - b| / max(1, max |b|) over a run's commands (cycles, n)."""
    return float(np.max(np.abs(a - b), initial=0.0) / max(1.0, float(np.max(np.abs(b), initial=0.0))))


def _stats_us(ns: list[int]) -> dict:
    a = np.asarray(ns, float) / 1000.0
    return {"p50": float(np.median(a)), "p99": float(np.percentile(a, 99)), "min": float(a.min())}


def measure_law(law: str, cycles: int, warmup: int) -> dict:
    rig = Rig(law)
    try:
        rig.run(warmup)
        times: list[list[int]] = [[], []]
        commands: list[list[np.ndarray]] = [[], []]
        modes: dict[str, int] = {}
        gc.collect()
        enabled = gc.isenabled()
        gc.disable()
        try:
            block = 100
            for done in range(0, cycles, block):
                rig.run(min(block, cycles - done), times, commands)
                m = rig.controllers[0].status.mode
                modes[m] = modes.get(m, 0) + 1
        finally:
            if enabled:
                gc.enable()
        breakdown = _breakdown(rig, min(cycles, 1000))
        numpy_breakdown = _breakdown(rig, min(cycles, 1000), which=0)
        ref, fast = (np.array(c) for c in commands)
        diff = max_relative_difference(fast, ref)
        numpy_s, compiled_s = _stats_us(times[0]), _stats_us(times[1])
        return {"numpy_us": numpy_s, "compiled_us": compiled_s,
                "ratio_p50": numpy_s["p50"] / compiled_s["p50"],
                "ratio_p99": numpy_s["p99"] / compiled_s["p99"],
                "max_command_difference": diff, "equivalent": diff <= EQUAL_TOL,
                "compiled_breakdown_p50_us": breakdown, "numpy_breakdown_p50_us": numpy_breakdown,
                "servo_command_ratio_p50": numpy_breakdown["servo_command"] / breakdown["servo_command"],
                "kernels": [c.kernels for c in rig.controllers],
                "modes_sampled": modes, "robot": rig.robot.info.name}
    finally:
        rig.close()


def _breakdown(rig: Rig, cycles: int, which: int = 1) -> dict:
    """p50 (us) of one controller's servo command (prediction + law + mapping; compiled: the
    kernel and its Python wrapper) and of its limiter update, in a separate pass (the timing
    wrappers would add to the step's own numbers)."""
    ctl = rig.controllers[which]
    samples: dict[str, list[int]] = {"servo_command": [], "limiter_update": []}
    clock = time.perf_counter_ns

    def timed(fn, key):
        def wrapper(*args):
            t0 = clock()
            r = fn(*args)
            samples[key].append(clock() - t0)
            return r
        return wrapper

    ctl._servo_command = timed(ctl._servo_command, "servo_command")
    ctl.limiter.update = timed(ctl.limiter.update, "limiter_update")
    try:
        rig.run(cycles)
    finally:
        del ctl._servo_command, ctl.limiter.update
    return {k: (float(np.median(v)) / 1000.0 if v else None) for k, v in samples.items()}


_IMPORT_ONLY = ("import time; t = time.perf_counter(); import vsd.runtime.controller; "
                "print(time.perf_counter() - t)")
_IMPORT_AND_LOAD = ("import time; t = time.perf_counter(); import vsd.runtime.controller; "
                    "from vsd.control.kernels.prepare import load_servo_command; "
                    "assert load_servo_command('compiled') is not None; print(time.perf_counter() - t)")


def _timed_python(code: str, env: dict | None = None, timeout_s: float = 900.0) -> tuple[float, float]:
    """(wall s the code measured itself, CPU s of the whole child: user + system)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    out = subprocess.run([sys.executable, "-P", "-c", code], capture_output=True, text=True, env=env,
                         timeout=timeout_s, check=True)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return float(out.stdout.strip().splitlines()[-1]), cpu


def measure_startup(repeats: int = 3, cold: bool = False) -> dict:
    """A fresh interpreter importing the controller (numpy path), and importing it and loading
    the compiled step from a warm cache: wall seconds (best of ``repeats``) and CPU seconds of
    the whole interpreter (best of ``repeats``; on a shared VM the wall time is mostly other
    processes' load, the CPU time is the cost); ``cold``: also into an empty NUMBA_CACHE_DIR (a
    first start without the background build: compiles).  In the daemon the load also overlaps
    the vision and bus processes' start-up (ServoController(load_in_background=True))."""
    _timed_python(_IMPORT_AND_LOAD)  # make sure the cache is warm
    base = [_timed_python(_IMPORT_ONLY) for _ in range(repeats)]
    warm = [_timed_python(_IMPORT_AND_LOAD) for _ in range(repeats)]
    bw, bc = min(b[0] for b in base), min(b[1] for b in base)
    ww, wc = min(w[0] for w in warm), min(w[1] for w in warm)
    out = {"import_numpy_path_s": bw, "import_and_load_warm_s": ww, "added_warm_s": ww - bw,
           "import_numpy_path_cpu_s": bc, "import_and_load_warm_cpu_s": wc, "added_warm_cpu_s": wc - bc}
    if cold:
        with tempfile.TemporaryDirectory() as d:
            env = {**os.environ, "NUMBA_CACHE_DIR": d}
            out["import_and_compile_cold_s"], out["import_and_compile_cold_cpu_s"] = _timed_python(_IMPORT_AND_LOAD, env)
    return out


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="vsd bench step", description=doc_summary(__doc__))
    p.add_argument("--cycles", type=int, default=5000, help="timed cycles per law (default 5000)")
    p.add_argument("--warmup", type=int, default=500, help="untimed cycles first (default 500)")
    p.add_argument("--laws", default=None, help="comma-separated subset of the laws and the variants "
                   f"{', '.join(VARIANTS)} (default: all)")
    p.add_argument("--cold", action="store_true", help="also time a compile into an empty cache")
    p.add_argument("--no-startup", action="store_true", help="skip the start-up measurement")
    p.add_argument("--json", metavar="FILE", help="write the results as JSON")
    a = p.parse_args(argv)
    laws = list(LAWS) + list(VARIANTS)
    if a.laws:
        laws = [n.strip() for n in a.laws.split(",") if n.strip()]
        bad = [n for n in laws if n not in LAWS and n not in VARIANTS]
        if bad:
            print(f"vsd bench step: unknown law {bad[0]!r} (known: {', '.join(sorted(LAWS) + list(VARIANTS))})",
                  file=sys.stderr)
            return 2
    if a.cycles < 100 or a.warmup < 0:
        print("vsd bench step: --cycles must be >= 100 and --warmup >= 0", file=sys.stderr)
        return 2
    results = {}
    print(f"control step, 4 points, a measurement every {MEASURE_EVERY}th cycle, {a.cycles} cycles per law, "
          f"python {platform.python_version()}, numpy {np.__version__}")
    print(f"{'law':13s} {'numpy p50':>10s} {'p99':>8s} {'compiled p50':>13s} {'p99':>8s} "
          f"{'ratio p50':>10s} {'max diff':>9s}  {'of which: servo cmd':>19s} {'limiter':>8s} "
          f"{'servo cmd ratio':>15s}  modes")
    for law in laws:
        r = results[law] = measure_law(law, a.cycles, a.warmup)
        b = r["compiled_breakdown_p50_us"]
        print(f"{law:13s} {r['numpy_us']['p50']:10.1f} {r['numpy_us']['p99']:8.1f} "
              f"{r['compiled_us']['p50']:13.1f} {r['compiled_us']['p99']:8.1f} {r['ratio_p50']:10.1f} "
              f"{r['max_command_difference']:9.1e}  {b['servo_command']:19.1f} {b['limiter_update']:8.1f} "
              f"{r['servo_command_ratio_p50']:15.1f}  {r['modes_sampled']}", flush=True)
    checks = {"equivalent_1e-12": all(r["equivalent"] for r in results.values()),
              f"every_law_p50_le_{TARGET_STEP_US:g}us": all(r["compiled_us"]["p50"] <= TARGET_STEP_US
                                                          for r in results.values())}
    if "ibvs" in results:
        checks[f"ibvs_ratio_ge_{TARGET_RATIO:g}"] = results["ibvs"]["ratio_p50"] >= TARGET_RATIO
    out = {"benchmark": "step", "rate_hz": RATE_HZ, "cycles_per_law": a.cycles, "results": results,
           "python": platform.python_version(), "numpy": np.__version__, "machine": platform.machine()}
    if not a.no_startup:
        s = out["startup"] = measure_startup(cold=a.cold)
        checks[f"startup_added_cpu_le_{TARGET_STARTUP_S:g}s"] = s["added_warm_cpu_s"] <= TARGET_STARTUP_S
        print(f"start-up: import (numpy path) {s['import_numpy_path_s']:.2f} s wall / "
              f"{s['import_numpy_path_cpu_s']:.2f} s CPU; with the compiled step from the cache "
              f"{s['import_and_load_warm_s']:.2f} s / {s['import_and_load_warm_cpu_s']:.2f} s "
              f"(+{s['added_warm_s']:.2f} s wall, +{s['added_warm_cpu_s']:.2f} s CPU)"
              + (f"; compiling into an empty cache {s['import_and_compile_cold_s']:.1f} s wall / "
                 f"{s['import_and_compile_cold_cpu_s']:.1f} s CPU" if "import_and_compile_cold_s" in s else ""))
    out["checks"] = checks
    for k, v in checks.items():
        print(f"target {k}: {'met' if v else 'NOT met'}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)
            f.write("\n")
    return 0 if all(checks.values()) else 1
