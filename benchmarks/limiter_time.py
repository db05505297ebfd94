"""Cost of the limiter's real-time stepping, per update (us of this thread's CPU time, so other
load on the machine counts less than in wall-clock time).

    python benchmarks/limiter_time.py [--updates N] [--runs R]

Each variant: N updates with a new random target every update (ruckig recalculates every
time, the expensive case), the minimum over R runs.  ``fixed period`` is update(target) (no
time: one nominal period per update, the behaviour before issue 10 item 10); the others are
what the daemon runs for a robot that applies commands on receipt and on its own tick.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from vsd.control.limiter import VelocityLimiter

DT_S = 0.002
V_MAX = np.array([0.25] * 3 + [1.0] * 3)
A_MAX = np.array([1.0] * 3 + [3.0] * 3)
J_MAX = np.array([20.0] * 3 + [60.0] * 3)


def variants(targets: list, times_s: list) -> dict:
    def fixed(lim):
        for tgt in targets:
            lim.update(tgt)

    def receipt(lim):
        for tgt, t in zip(targets, times_s):
            lim.update(tgt, t)
            lim.took_effect(t + 20e-6)  # the write returned 20 us later

    def tick(lim):
        lim.ticks = True
        for tgt, t in zip(targets, times_s):
            t = round(t / DT_S) * DT_S
            lim.update(tgt, t)
            lim.took_effect(t)

    return {"fixed period (no time)": fixed, "receipt: update(t_s) + took_effect": receipt,
            "tick: update(t_s) + took_effect": tick}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--updates", type=int, default=20000)
    ap.add_argument("--runs", type=int, default=7)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    n = args.updates
    targets = [rng.uniform(-2, 2, 6) for _ in range(n)]
    times_s = DT_S * np.arange(1, n + 1) + rng.uniform(0, 40e-6, n)
    times_s[::17] += 800e-6  # a late cycle now and then
    best: dict[str, list[float]] = {}
    for _ in range(args.runs):
        for name, fn in variants(targets, times_s.tolist()).items():
            lim = VelocityLimiter(6, DT_S, V_MAX, A_MAX, J_MAX)
            t0 = time.thread_time_ns()
            fn(lim)
            best.setdefault(name, []).append((time.thread_time_ns() - t0) / n / 1e3)
            lim.release()
    for name, us in best.items():
        print(f"{name:38s} {min(us):6.2f} us/update (median over runs {np.median(us):.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
