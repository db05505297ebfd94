"""``vsd bench wake``: how late a sleep wakes up on this machine, and what spinning costs.

On a thread at the daemon's SCHED_FIFO priority (``--priority``; SCHED_OTHER when not
permitted, said in the output) with /dev/cpu_dma_latency held as the daemon does, the
500 Hz scheduler of :mod:`vsd.runtime.loop` runs ``--duration`` seconds per window:
``0`` (a plain sleep to the deadline -- ``time.sleep``, which CPython >= 3.11 does with
``clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`` -- so its lateness is the wake-up error
itself), each fixed window
of ``--windows`` (us), and the adaptive window (at most ``--max-window``).  For each:
lateness p50/p99/p99.9/max (us), % of cycles > 100 us late, missed ticks, the thread's CPU
in % of one core (time.thread_time), and the mean window.  Nothing here has a target: it
says which spin window the wake-up lateness allows (the control process CPU target of issue
11 is checked by ``vsd bench loop``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time

import numpy as np

from vsd.cli.helptext import doc_summary
from vsd.runtime.clock import MonotonicClock
from vsd.runtime.loop import FixedPeriodScheduler, TimingStats
from vsd.runtime.realtime import make_current_thread_realtime


def measure(window_us: float, adaptive: bool, duration_s: float, period_ns: int) -> dict:
    """One scheduler run on the calling thread: lateness stats, CPU %, mean window (us)."""
    stats = TimingStats(capacity=1 << 18)
    sched = FixedPeriodScheduler(MonotonicClock(), period_ns, int(window_us * 1000), stats, adaptive=adaptive)
    sched.start()
    cpu0, end = time.thread_time(), time.monotonic() + duration_s
    while time.monotonic() < end:
        sched.wait()
        sched.done()
    cpu = time.thread_time() - cpu0
    lat = stats.lateness_ns[:min(stats.cycles, stats.capacity)] / 1000.0
    p50, p99, p999 = np.percentile(lat, [50, 99, 99.9])
    return {"window_us": window_us, "adaptive": adaptive, "cycles": stats.cycles,
            "lateness_us": {"p50": round(float(p50), 1), "p99": round(float(p99), 1),
                            "p999": round(float(p999), 1), "max": round(float(lat.max()), 1)},
            "late_over_100us_pct": round(100.0 * float(np.mean(lat > 100.0)), 3),
            "missed": stats.missed, "cpu_pct": round(100.0 * cpu / duration_s, 2),
            "mean_window_us": round(sched.mean_window_ns() / 1000.0, 1)}


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="vsd bench wake", description=doc_summary(__doc__))
    p.add_argument("--duration", type=float, default=5.0, help="seconds per window (default 5)")
    p.add_argument("--windows", default="0,30,60,100,200", help="fixed spin windows, us (default 0,30,60,100,200)")
    p.add_argument("--max-window", type=float, default=200.0, help="the adaptive window's bound, us (default 200)")
    p.add_argument("--rate", type=float, default=500.0, help="loop rate, Hz (default 500)")
    p.add_argument("--priority", type=int, default=80, help="SCHED_FIFO priority (default 80; 0: SCHED_OTHER)")
    p.add_argument("--json", metavar="FILE")
    a = p.parse_args(argv)
    try:
        windows = [float(w) for w in a.windows.split(",") if w.strip()]
    except ValueError:
        print(f"vsd bench wake: --windows must be comma-separated numbers, got {a.windows!r}", file=sys.stderr)
        return 2
    if not a.duration > 0 or not a.rate > 0 or any(w < 0 for w in windows) or a.max_window < 0:
        print("vsd bench wake: --duration and --rate must be > 0, windows >= 0", file=sys.stderr)
        return 2
    period_ns = int(round(1e9 / a.rate))
    out: dict = {"benchmark": "wake", "rate_hz": a.rate, "duration_s": a.duration, "loadavg": os.getloadavg()}

    def body() -> None:
        rt = make_current_thread_realtime(a.priority, False, True)
        out["fifo"], out["dma_latency_held"], out["warnings"] = rt.fifo, rt.dma_latency_held, rt.warnings
        try:
            runs = [measure(w, False, a.duration, period_ns) for w in windows]
            runs.append(measure(a.max_window, True, a.duration, period_ns))
            out["runs"] = runs
        finally:
            rt.close()

    t = threading.Thread(target=body, name="vsd-bench-wake")
    t.start()
    t.join()
    print(f"wake-up at {a.rate:g} Hz, {'SCHED_FIFO ' + str(a.priority) if out['fifo'] else 'SCHED_OTHER'}, "
          f"cpu_dma_latency {'held' if out['dma_latency_held'] else 'not held'}, load average "
          + " ".join(f"{x:.2f}" for x in out["loadavg"]))
    for w in out.get("warnings", []):
        print(f"  ({w})")
    for r in out["runs"]:
        lat = r["lateness_us"]
        label = f"adaptive <= {r['window_us']:g}" if r["adaptive"] else f"fixed {r['window_us']:g}"
        print(f"spin {label:16s} lateness p50 {lat['p50']:7.1f} p99 {lat['p99']:7.1f} p99.9 {lat['p999']:7.1f} "
              f"max {lat['max']:8.1f} us  >100us {r['late_over_100us_pct']:.3f} %  missed {r['missed']}  "
              f"cpu {r['cpu_pct']:.2f} %  mean window {r['mean_window_us']:.0f} us", flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)
            f.write("\n")
    return 0
