"""``vsd bench loop``: the daemon's 500 Hz control loop on simulated hardware, with the vision
stage busy, against a naive baseline measured in the same run.

Runs (each ``--duration`` seconds, the target moving on a circle so the arm never rests):
  * ``vsd``: the daemon as configured by default -- vision in its own process, the control
    thread SCHED_FIFO with sleep-then-spin, gc frozen, /dev/cpu_dma_latency held;
  * ``baseline``: the same daemon with what a straightforward Python design would do --
    vision in a thread of the control process, plain ``time.sleep`` scheduling, no FIFO.
Reports lateness p50/p99/p99.9/max (us), missed deadlines, cycles and compute time, and the
baseline/vsd ratios.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from vsd.config import load_config
from vsd.runtime.daemon import Daemon

VARIANTS = {
    "vsd": {},
    "baseline": {"vision": {"process": False},
                 "runtime": {"fifo_priority": 0, "spin_us": 0.0, "gc": "default", "cpu_dma_latency": False,
                             "lock_memory": False}},
}


def run_variant(name: str, duration_s: float, fps: float, port: int, config: str | None) -> dict:
    over = {"camera": {"fps": fps}, "zenoh": {"listen": [f"tcp/127.0.0.1:{port}"]},
            "sim": {"target_motion": "circle", "motion_amplitude_m": 0.02, "motion_period_s": 6.0}}
    over.update({k: {**over.get(k, {}), **v} for k, v in VARIANTS[name].items()})
    cfg = load_config(config, over)
    d = Daemon(cfg)
    d.start()
    try:
        time.sleep(1.0)  # warm-up, not counted
        warm_cycles, warm_missed, warm_overruns = d.stats.cycles, d.stats.missed, d.stats.overruns
        d.wait(duration_s=duration_s)
    finally:
        d.shutdown()
    s = d.stats.summary(skip=warm_cycles)
    s["cycles"] = s["cycles"] - warm_cycles
    s["missed_deadlines"] -= warm_missed
    s["overruns"] -= warm_overruns
    s["frames"] = d.frames
    s["frames_dropped"] = d.frames_dropped
    s["realtime"] = {"fifo": d.realtime.fifo, "memory_locked": d.realtime.memory_locked,
                     "cpu_dma_latency": d.realtime.dma_latency_held}
    s["missed_pct"] = round(100.0 * s["missed_deadlines"] / max(1, s["cycles"]), 4)
    return s


def ratio(a: float, b: float) -> float | None:
    return None if b == 0 else round(a / b, 2)


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="vsd bench loop", description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=20.0, help="seconds measured per variant (default 20)")
    p.add_argument("--fps", type=float, default=60.0, help="camera frame rate: vision load (default 60)")
    p.add_argument("--variants", default="vsd,baseline", help="comma-separated: vsd, baseline")
    p.add_argument("--config", help="daemon config (default: the embedded simulated default)")
    p.add_argument("--json", metavar="FILE")
    a = p.parse_args(argv)
    results = {}
    for i, name in enumerate(a.variants.split(",")):
        results[name] = run_variant(name, a.duration, a.fps, 17700 + i, a.config)
        r = results[name]
        print(f"{name:9s} cycles {r['cycles']:6d}  lateness p50 {r['lateness_us']['p50']:8.1f}  "
              f"p99 {r['lateness_us']['p99']:8.1f}  p99.9 {r['lateness_us']['p999']:8.1f}  "
              f"max {r['lateness_us']['max']:8.1f} us  missed {r['missed_deadlines']} ({r['missed_pct']} %)  "
              f"compute p50 {r['compute_us']['p50']:.1f} p99 {r['compute_us']['p99']:.1f} us  "
              f"frames {r['frames']} dropped {r['frames_dropped']}", flush=True)
    out = dict(results.get("vsd", next(iter(results.values()))))
    out["variants"] = results
    if "vsd" in results and "baseline" in results:
        v, b = results["vsd"], results["baseline"]
        out["ratios_baseline_over_vsd"] = {
            "lateness_p99": ratio(b["lateness_us"]["p99"], v["lateness_us"]["p99"]),
            "lateness_p999": ratio(b["lateness_us"]["p999"], v["lateness_us"]["p999"]),
            "missed_deadlines": ratio(b["missed_deadlines"], max(1, v["missed_deadlines"])),
        }
        print("baseline/vsd:", out["ratios_baseline_over_vsd"])
    v = results.get("vsd")
    if v is not None:
        ok = v["lateness_us"]["p99"] <= 200.0 and v["missed_pct"] <= 0.1
        print(f"target p99 <= 200 us and <= 0.1 % missed: {'met' if ok else 'NOT met'}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
