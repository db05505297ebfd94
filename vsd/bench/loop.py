"""``vsd bench loop``: the daemon's 500 Hz control loop on simulated hardware under each kind of
load, in one run, beside the bare SCHED_FIFO loop as the floor.

Variants (each ``--duration`` seconds after a 1 s warm-up, the target moving on a circle so the
arm never rests; the daemon runs in this process, its vision and bus processes as it spawns
them; load generators run in a separate process so they never share this one's GIL):
  * ``idle``: the daemon with the camera at 5 fps (target-lost timeout 0.5 s, so it servos);
  * ``vision30``, ``vision60``: the camera at 30 / 60 fps;
  * ``flood-valid``, ``flood-invalid``: 30 fps and 2,000 setpoints/s (``--flood-rate``) from a
    zenoh client (:class:`vsd.bench.flood.Flood`): applied ones, then rejected ones;
  * ``state500``: 30 fps, state published at 500 Hz, a zenoh client subscribed to it;
  * ``bare``: the floor: a SCHED_FIFO thread (the daemon's priority and spin) running the same
    scheduler with no work, nothing else started;
  * ``baseline`` (not in the default set): vision in a thread, plain sleep, no FIFO.
For each: lateness p50/p99/p99.9/max (us), % of cycles > 100 us late, % missed, compute time,
and the CPU of the control process (user+system of this process, children excluded) and of
the control thread alone (/proc/self/task/<tid>/stat), in % of one core.
Targets (issue 11, ratios in one run): a flood adds <= 0.05 percentage points of missed
deadlines to vision30; lateness p99 of every variant <= 3x the bare floor; control process CPU
<= 5 % of a core.  Numbers are reported as measured; exit 1 when a target is not met.
"""

from __future__ import annotations

import argparse
import json
import os
import select
import socket
import subprocess
import sys
import threading
import time

from vsd.bench import missed_pct, parse_variants
from vsd.cli.helptext import doc_summary
from vsd.config import load_config
from vsd.runtime.clock import MonotonicClock
from vsd.runtime.daemon import Daemon
from vsd.runtime.loop import FixedPeriodScheduler, TimingStats
from vsd.runtime.realtime import make_current_thread_realtime

_CIRCLE = {"target_motion": "circle", "motion_amplitude_m": 0.02, "motion_period_s": 6.0}
VARIANTS: dict[str, dict] = {
    "idle": {"camera": {"fps": 5.0}, "control": {"target_lost_timeout_s": 0.5}},
    "vision30": {"camera": {"fps": 30.0}},
    "vision60": {"camera": {"fps": 60.0}},
    "flood-valid": {"camera": {"fps": 30.0}},
    "flood-invalid": {"camera": {"fps": 30.0}},
    "state500": {"camera": {"fps": 30.0}, "telemetry": {"state_rate_hz": 500.0}},
    "bare": {},
    "baseline": {"camera": {"fps": 60.0}, "vision": {"process": False},
                 "runtime": {"fifo_priority": 0, "spin_us": 0.0, "gc": "default", "cpu_dma_latency": False,
                             "lock_memory": False}},
}
DEFAULT_VARIANTS = "idle,vision30,vision60,flood-valid,flood-invalid,state500,bare"
LOADS = {"flood-valid": "flood-valid", "flood-invalid": "flood-invalid", "state500": "subscribe-state"}
MAX_FLOOD_ADDED_PP = 0.05
MAX_P99_OVER_FLOOR = 3.0
MAX_CONTROL_CPU_PCT = 5.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class CpuMeter:
    """CPU seconds of this process (children excluded) and of one of its threads (native id)."""

    def __init__(self, tid: int | None):
        self.tid = tid
        self._tick = os.sysconf("SC_CLK_TCK")

    def thread_s(self) -> float:
        if self.tid is None:
            return float("nan")
        try:
            with open(f"/proc/self/task/{self.tid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            return float("nan")
        return (int(fields[11]) + int(fields[12])) / self._tick  # utime, stime (fields 14, 15)

    @staticmethod
    def process_s() -> float:
        t = os.times()
        return t.user + t.system

    def threads_s(self) -> dict[str, float]:
        """CPU seconds of every thread of this process, by name (Python's thread name, else
        the kernel's comm; duplicates numbered)."""
        names = {t.native_id: t.name for t in threading.enumerate()}
        out: dict[str, float] = {}
        try:
            tids = os.listdir("/proc/self/task")
        except OSError:
            return out
        for tid in tids:
            try:
                with open(f"/proc/self/task/{tid}/stat") as f:
                    head, rest = f.read().rsplit(")", 1)
            except OSError:
                continue  # ended meanwhile
            fields = rest.split()
            name = names.get(int(tid)) or head.split("(", 1)[1]
            key, i = name, 1
            while key in out:
                i += 1
                key = f"{name}#{i}"
            out[key] = (int(fields[11]) + int(fields[12])) / self._tick
        return out

    def sample(self) -> tuple[float, float, float, dict]:
        return time.monotonic(), self.process_s(), self.thread_s(), self.threads_s()


def cpu_pct(a: tuple, b: tuple) -> dict:
    """CPU in % of one core between two :meth:`CpuMeter.sample`: the process, the control
    thread, and every thread of the process (threads that ended or began between: partial)."""
    wall = b[0] - a[0]
    per = {k: round(100.0 * (v - a[3].get(k, 0.0)) / wall, 2) for k, v in b[3].items()}
    return {"process_pct": round(100.0 * (b[1] - a[1]) / wall, 2),
            "control_thread_pct": round(100.0 * (b[2] - a[2]) / wall, 2),
            "threads_pct": dict(sorted(per.items(), key=lambda kv: -kv[1]))}


class DriverTimer:
    """Wall time spent inside the robot driver's ``read_state`` and ``write_command`` (the
    control thread's calls; for the simulated arm that is its model, not the controller).
    Installed on the driver instance after the daemon started (perf_counter_ns: ~0.1 us a
    call added)."""

    def __init__(self, robot):
        self.ns = 0
        self.calls = 0
        for name in ("read_state", "write_command"):
            setattr(robot, name, self._timed(getattr(robot, name)))

    def _timed(self, fn):
        clock = time.perf_counter_ns

        def timed(*args, **kwargs):
            t0 = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                self.ns += clock() - t0
                self.calls += 1
        return timed

    def reset(self) -> None:
        self.ns = 0
        self.calls = 0


def _control_tid() -> int | None:
    for t in threading.enumerate():
        if t.name == "vsd-control":
            return t.native_id
    return None


def start_load(kind: str, endpoint: str, name: str, rate_hz: float, timeout_s: float = 40.0) -> subprocess.Popen:
    """The load generator in its own process (see :func:`_load_main`), returned once it says
    it is loading (its first stdout line); it reports one JSON line when its stdin closes."""
    code = "import sys; from vsd.bench.loop import _load_main; sys.exit(_load_main(sys.argv[1:]))"
    proc = subprocess.Popen([sys.executable, "-P", "-c", code, kind, endpoint, name, str(rate_hz)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
    line = proc.stdout.readline() if ready else ""
    if line.strip() != "loading":
        proc.kill()
        _out, err = proc.communicate(timeout=10)
        raise RuntimeError(f"load generator {kind} did not start: {(line + err)[-800:]}")
    return proc


def stop_load(proc: subprocess.Popen) -> dict:
    try:
        out, _err = proc.communicate(input="", timeout=20)
        return json.loads(out.strip().splitlines()[-1]) if out.strip() else {"error": "no report"}
    except (subprocess.TimeoutExpired, ValueError) as exc:
        proc.kill()
        proc.wait(5)
        return {"error": str(exc)}


def _load_main(argv: list[str]) -> int:
    """Child process: ``kind endpoint name rate_hz``; runs until stdin closes, then reports."""
    kind, endpoint, name, rate_hz = argv[0], argv[1], argv[2], float(argv[3])
    from vsd.bench.flood import Flood, client_session

    session = None
    deadline = time.monotonic() + 30.0
    while session is None:
        try:
            session = client_session(endpoint)
        except Exception:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.3)
    try:
        if kind.startswith("flood-"):
            flood = Flood(session, name=name, rate_hz=rate_hz, kind=kind.split("-", 1)[1]).start()
            print("loading", flush=True)
            sys.stdin.read()
            report = flood.stop()
        else:
            count = [0]
            t0 = time.monotonic()
            sub = session.declare_subscriber(f"vsd/{name}/state", lambda s: count.__setitem__(0, count[0] + 1))
            print("loading", flush=True)
            sys.stdin.read()
            dt = time.monotonic() - t0
            sub.undeclare()
            report = {"kind": kind, "received": count[0], "rate_hz": round(count[0] / dt, 1)}
    finally:
        session.close()
    print(json.dumps(report), flush=True)
    return 0


def run_bare(duration_s: float, cfg) -> dict:
    """The floor: the daemon's scheduler on a FIFO thread with nothing to do."""
    stats = TimingStats()
    result: dict = {}
    ready = threading.Event()

    def body() -> None:
        rt = make_current_thread_realtime(cfg.runtime.fifo_priority, cfg.runtime.lock_memory,
                                          cfg.runtime.cpu_dma_latency)
        meter = CpuMeter(threading.get_native_id())
        sched = FixedPeriodScheduler(MonotonicClock(), int(round(1e9 / cfg.robot.rate_hz)),
                                     int(cfg.runtime.spin_us * 1000), stats)
        sched.start()
        warm_until = time.monotonic() + 1.0
        while time.monotonic() < warm_until:
            sched.wait()
            sched.done()
        result["warm_cycles"] = stats.cycles
        result["warm_missed"] = stats.missed
        a = meter.sample()
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            sched.wait()
            sched.done()
        result["cpu"] = cpu_pct(a, meter.sample())
        result["fifo"] = rt.fifo
        rt.close()
        ready.set()

    t = threading.Thread(target=body, name="vsd-bare-loop", daemon=True)
    t.start()
    t.join(duration_s + 30.0)
    s = stats.summary(skip=result.get("warm_cycles", 0))
    s["cycles"] -= result.get("warm_cycles", 0)
    s["missed_deadlines"] -= result.get("warm_missed", 0)
    s["cpu"] = result.get("cpu")
    s["realtime"] = {"fifo": result.get("fifo")}
    s["missed_pct"] = missed_pct(s["missed_deadlines"], s["cycles"])
    return s


def run_variant(name: str, duration_s: float, config: str | None, flood_rate_hz: float = 2000.0) -> dict:
    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    over = {"zenoh": {"listen": [endpoint]}, "sim": dict(_CIRCLE)}
    for k, v in VARIANTS[name].items():
        over[k] = {**over.get(k, {}), **v}
    cfg = load_config(config, over)
    if name == "bare":
        return run_bare(duration_s, cfg)
    d = Daemon(cfg)
    load = None
    load_report = None
    d.start()
    driver = DriverTimer(d.robot)
    try:
        if name in LOADS:
            load = start_load(LOADS[name], endpoint, cfg.name, flood_rate_hz)
        time.sleep(1.0)  # warm-up (and the load generator's connection), not counted
        meter = CpuMeter(_control_tid())
        warm = d.stats.cycles, d.stats.missed, d.stats.overruns
        driver.reset()
        a = meter.sample()
        d.wait(duration_s=duration_s)
        b = meter.sample()
        driver_ns = driver.ns
        cpu = cpu_pct(a, b)
        cpu["robot_driver_calls_pct"] = round(100.0 * driver_ns * 1e-9 / (b[0] - a[0]), 2)
        cpu["process_without_driver_calls_pct"] = round(cpu["process_pct"] - cpu["robot_driver_calls_pct"], 2)
    finally:
        if load is not None:
            load_report = stop_load(load)
        d.shutdown()
    s = d.stats.summary(skip=warm[0])
    s["cycles"] -= warm[0]
    s["missed_deadlines"] -= warm[1]
    s["overruns"] -= warm[2]
    s["missed_pct"] = missed_pct(s["missed_deadlines"], s["cycles"])
    s["cpu"] = cpu
    s["frames"] = d.frames
    s["frames_dropped"] = d.frames_dropped
    s["kernels"] = d.controller.kernels
    s["load"] = load_report
    s["realtime"] = {"fifo": d.realtime.fifo, "memory_locked": d.realtime.memory_locked,
                     "cpu_dma_latency": d.realtime.dma_latency_held}
    return s


def ratio(a: float, b: float) -> float | None:
    return None if b == 0 else round(a / b, 2)


def checks(results: dict) -> dict:
    """The issue's targets over what was measured in this run (absent variants: not checked)."""
    out: dict = {}
    base = results.get("vision30")
    for f in ("flood-valid", "flood-invalid"):
        if f in results and base is not None:
            added = results[f]["missed_pct"] - base["missed_pct"]
            out[f"{f}_adds_le_{MAX_FLOOD_ADDED_PP}pp_missed"] = {"added_pp": round(added, 4),
                                                              "met": added <= MAX_FLOOD_ADDED_PP}
    floor = results.get("bare")
    if floor is not None:
        f99 = floor["lateness_us"]["p99"]
        for name, r in results.items():
            if name != "bare":
                x = ratio(r["lateness_us"]["p99"], f99)
                out[f"{name}_p99_le_{MAX_P99_OVER_FLOOR:g}x_floor"] = {
                    "ratio": x, "met": x is not None and x <= MAX_P99_OVER_FLOOR}
    for name, r in results.items():
        if name not in ("bare", "baseline") and r.get("cpu"):
            pct = r["cpu"]["process_pct"]
            out[f"{name}_control_cpu_le_{MAX_CONTROL_CPU_PCT:g}pct"] = {"pct": pct, "met": pct <= MAX_CONTROL_CPU_PCT}
    return out


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="vsd bench loop", description=doc_summary(__doc__))
    p.add_argument("--duration", type=float, default=20.0, help="seconds measured per variant (default 20)")
    p.add_argument("--variants", default=DEFAULT_VARIANTS,
                   help=f"comma-separated, of {', '.join(VARIANTS)} (default {DEFAULT_VARIANTS})")
    p.add_argument("--flood-rate", type=float, default=2000.0, help="setpoints per second in a flood")
    p.add_argument("--config", help="daemon config (default: the embedded simulated default)")
    p.add_argument("--json", metavar="FILE")
    a = p.parse_args(argv)
    names = parse_variants("loop", a.variants, VARIANTS, a.duration)
    if names is None:
        return 2
    results = {}
    for i, name in enumerate(names, 1):
        print(f"vsd bench loop: {name} ({i}/{len(names)}), {a.duration:g} s after a warm-up ...", file=sys.stderr,
              flush=True)
        r = results[name] = run_variant(name, a.duration, a.config, a.flood_rate)
        lat, cpu = r["lateness_us"], r.get("cpu") or {}
        print(f"{name:13s} cycles {r['cycles']:6d}  lateness p50 {lat['p50']:7.1f} p99 {lat['p99']:7.1f} "
              f"p99.9 {lat['p999']:7.1f} max {lat['max']:8.1f} us  >100us {r['late_over_100us_pct']:.3f} %  "
              f"missed {r['missed_deadlines']} ({r['missed_pct']:.4f} %)  compute p50 {r['compute_us']['p50']:.1f} "
              f"p99 {r['compute_us']['p99']:.1f} us  cpu process {cpu.get('process_pct', float('nan')):.1f} % "
              f"thread {cpu.get('control_thread_pct', float('nan')):.1f} %  "
              f"spin window mean {r['spin_window_us']['mean']:.0f} us"
              + (f"  load {r['load']}" if r.get("load") else "")
              + (f"  kernels {r['kernels']}" if "kernels" in r else ""), flush=True)
        if "robot_driver_calls_pct" in cpu:
            print(f"{'':13s} of the process: robot driver calls (read_state + write_command, wall) "
                  f"{cpu['robot_driver_calls_pct']:.1f} %, the rest {cpu['process_without_driver_calls_pct']:.1f} % "
                  f"(compute includes the driver calls; spin window mean {r['spin_window_us']['mean']:.0f} us)",
                  flush=True)
        threads = {k: v for k, v in (cpu.get("threads_pct") or {}).items() if v >= 0.1}
        if threads:
            print(f"{'':13s} cpu by thread (% of a core): "
                  + ", ".join(f"{k} {v:.1f}" for k, v in threads.items()), flush=True)
    out = {"benchmark": "loop", "duration_s": a.duration, "variants": results, "checks": checks(results)}
    for k, v in out["checks"].items():
        detail = {kk: vv for kk, vv in v.items() if kk != "met"}
        print(f"target {k}: {'met' if v['met'] else 'NOT met'} {detail}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=2)
            f.write("\n")
    return 0 if all(v["met"] for v in out["checks"].values()) else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
