"""`vsd bench laws`: the cost of one control-law evaluation, per law, beside numpy's pinv.

Protocol: the features are those of the course's general case at its start pose (4 points
by default; ``--points N`` puts N points on the same square), exact depths and pose.  Every
law is called ``--calls`` times; each call is timed alone with ``time.perf_counter_ns`` and
the median and 99th percentile are reported in microseconds.  The baseline, measured in the
same run and interleaved with the laws (blocks of 100 calls, round robin, so machine noise
falls on all alike), is a plain ``numpy.linalg.pinv`` of the same (2N,6) interaction matrix
(just the pseudo-inverse, no interaction matrix and no product).  The garbage collector is
collected and disabled while measuring, as the daemon freezes it after start-up.
Target (issue 3): ``ibvs`` with four points <= 30 us median.
"""

from __future__ import annotations

import argparse
import gc
import json
import platform
import sys
import time

import numpy as np

from vsd.cli.helptext import doc_summary
from vsd.control.interaction import point_interaction_matrix
from vsd.control.laws import LAWS, Features, get_law
from vsd.sim.cases import Case, builtin_case
from vsd.sim.closed_loop import IdealCamera, goal_for

TARGET_IBVS_US = 30.0
BLOCK = 100


def _case_with_points(n: int) -> Case:
    case = builtin_case("general")
    if n == 4:
        return case
    side = int(np.ceil(np.sqrt(n)))
    g = np.linspace(-0.25, 0.25, side)
    pts = np.array([[x, 0.0, z] for z in g[::-1] for x in g])[:n]
    # keep polygon-order corners first so the partitioned law's segment and area are defined
    corners = np.array([[-0.25, 0.0, 0.25], [0.25, 0.0, 0.25], [0.25, 0.0, -0.25], [-0.25, 0.0, -0.25]])
    rest = [p for p in pts if not any(np.allclose(p, c) for c in corners)]
    pts = np.vstack([corners, rest])[:n]
    from vsd.geometry.camera import project, transform_points
    from vsd.geometry.se3 import inv

    uv = project(case.K, transform_points(inv(case.w_T_cd), pts))
    return Case(name=f"general-{n}pt", width=case.width, height=case.height, K=case.K,
                points_w=pts, w_T_c0=case.w_T_c0, w_T_cd=case.w_T_cd, desired_uv=uv)


def _ptu_jacobian() -> np.ndarray:
    J = np.zeros((6, 2))
    J[4, 0] = 1.0
    J[3, 1] = 1.0
    return J


def measure(points: int = 4, calls: int = 5000, laws: list[str] | None = None) -> dict:
    case = _case_with_points(points)
    m = IdealCamera(case).measure(case.w_T_c0, 0)
    goal = goal_for(case)
    features = Features(xy=m.xy, Z=m.Z, c_T_o=m.c_T_o)
    ptu_features = Features(xy=m.xy, Z=m.Z, c_T_o=m.c_T_o, c_J_q=_ptu_jacobian())
    L = point_interaction_matrix(m.xy, m.Z)
    names = list(laws or LAWS)
    fns = {}
    for name in names:
        law = get_law(name)
        f = ptu_features if name == "ptu" else features
        law(f, goal, 1.0)  # warm up; also fills the goal's caches (L*, its pinv)
        fns[name] = (lambda law=law, f=f: law(f, goal, 1.0))
    fns["numpy.linalg.pinv"] = lambda: np.linalg.pinv(L)
    samples: dict[str, list[int]] = {k: [] for k in fns}
    clock = time.perf_counter_ns
    gc.collect()
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        done = 0
        while done < calls:
            n = min(BLOCK, calls - done)
            for key, fn in fns.items():
                s = samples[key]
                for _ in range(n):
                    t0 = clock()
                    fn()
                    s.append(clock() - t0)
            done += n
    finally:
        if was_enabled:
            gc.enable()
    results = {}
    for key, s in samples.items():
        a = np.array(s, dtype=float) / 1000.0
        results[key] = {"median_us": float(np.median(a)), "p99_us": float(np.percentile(a, 99)),
                        "min_us": float(a.min())}
    base = results["numpy.linalg.pinv"]["median_us"]
    for key in names:
        results[key]["ratio_to_numpy_pinv"] = results[key]["median_us"] / base
    out = {
        "benchmark": "laws", "points": points, "calls_per_law": calls,
        "matrix_shape": list(L.shape), "results": results,
        "target_ibvs_us": TARGET_IBVS_US,
        "python": platform.python_version(), "numpy": np.__version__,
        "machine": platform.machine(), "processor": platform.processor() or None,
    }
    if "ibvs" in results and points == 4:
        out["ibvs_meets_target"] = results["ibvs"]["median_us"] <= TARGET_IBVS_US
    return out


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="vsd bench laws", description=doc_summary(__doc__))
    p.add_argument("--points", type=int, default=4, help="number of target points (>= 4)")
    p.add_argument("--calls", type=int, default=5000, help="timed calls per law")
    p.add_argument("--laws", default=None, help="comma-separated subset (default: all)")
    p.add_argument("--json", metavar="FILE", help="write the results as JSON")
    args = p.parse_args(argv)
    if args.points < 4:
        print("vsd bench laws: --points must be >= 4", file=sys.stderr)
        return 2
    if args.calls < 10:
        print("vsd bench laws: --calls must be >= 10", file=sys.stderr)
        return 2
    laws = None
    if args.laws:
        laws = [n.strip() for n in args.laws.split(",") if n.strip()]
        for n in laws:
            if n not in LAWS:
                print(f"vsd bench laws: unknown law {n!r} (known: {', '.join(sorted(LAWS))})",
                      file=sys.stderr)
                return 2
    out = measure(args.points, args.calls, laws)
    res = out["results"]
    print(f"law evaluation cost, {args.points} points ({out['matrix_shape'][0]}x6), "
          f"{args.calls} calls each, python {out['python']}, numpy {out['numpy']}")
    print(f"{'law':20s} {'median us':>10s} {'p99 us':>10s} {'x pinv':>8s}")
    for key, r in res.items():
        ratio = r.get("ratio_to_numpy_pinv")
        print(f"{key:20s} {r['median_us']:10.1f} {r['p99_us']:10.1f} "
              f"{'' if ratio is None else f'{ratio:8.2f}'}")
    if "ibvs_meets_target" in out:
        print(f"target: ibvs <= {TARGET_IBVS_US:g} us median: "
              f"{'met' if out['ibvs_meets_target'] else 'NOT met'}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
            f.write("\n")
    return 0 if out.get("ibvs_meets_target", True) else 1  # exit 1: a target not met (vsd.bench)
