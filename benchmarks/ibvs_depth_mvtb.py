"""IBVS with true, estimated and constant depth: vsd's closed loop beside Peter Corke's MVTB
(machinevision-toolbox-python, ``IBVS(..., depthest=True)``) on the same case, steps side by
side.  A measurement, not a test; MVTB is never a dependency of vsd: give the Python of an
environment that has it (e.g. ``python -m venv /tmp/mvtb && /tmp/mvtb/bin/pip install
machinevision-toolbox-python``).

    python benchmarks/ibvs_depth_mvtb.py --mvtb-python /tmp/mvtb/bin/python [--json FILE]

The case is MVTB's own IBVS example (RVC3 section 15.2): the default central camera (f = 800 px,
1000 x 1000, principal point (500, 500)), a 0.5 m square of four points at Z = 3 m, the camera
at ``SE3.Trans(1, 1, -3) * SE3.Rz(0.6)``, goal points a 400 px square about the principal point
(so Z* = 1 m).  MVTB's gain 0.08 is a per-step displacement; vsd runs it as gain 0.08 /s with
dt = 1 s.  Converged: the first step at which every point is within 1 px of its goal (MVTB's
history is scored the same way; its own stop is on the norm of the whole error vector).

MVTB's estimator starts its filter at 0 m with smoothing 0.8 and uses the true depth on the
first step; vsd's starts at Z* and is unfiltered by default (its row ``smoothing 0.8`` uses
MVTB's weight).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

import numpy as np

MVTB_SCRIPT = r"""
import json, sys
import numpy as np
from spatialmath import SE3
from machinevisiontoolbox import CentralCamera, IBVS, mkgrid
out = {}
niter = int(sys.argv[1])
for mode, kw in (("true", {}), ("estimate", {"depthest": True}), ("constant", {"depth": 1.0})):
    camera = CentralCamera.Default(pose=SE3.Trans(1, 1, -3) * SE3.Rz(0.6))
    P = mkgrid(2, side=0.5, pose=SE3.Tz(3))
    pd = 200 * np.array([[-1, -1, 1, 1], [-1, 1, 1, -1]]) + np.c_[camera.pp]
    ibvs = IBVS(camera, P=P, p_d=pd, graphics=False, eterm=0.0, **kw)
    pose0 = camera.pose.A.tolist()
    ibvs.run(niter)
    errs = [float(np.max(np.linalg.norm(h.p - pd, axis=0))) for h in ibvs.history]
    out[mode] = {"max_point_error_px": errs}
out["geometry"] = {"K": camera.K.tolist(), "P": P.tolist(), "w_T_c0": pose0, "p_d": pd.tolist(),
                   "width": int(camera.width), "height": int(camera.height)}
print(json.dumps(out))
"""


def first_within(errors: list[float], tol_px: float = 1.0) -> int | None:
    for k, e in enumerate(errors):
        if e <= tol_px:
            return k
    return None


def vsd_runs(geometry: dict, niter: int) -> dict:
    from vsd.sim.cases import parse_case
    from vsd.sim.closed_loop import simulate

    K = np.array(geometry["K"])
    table = {
        "camera": {"width": geometry["width"], "height": geometry["height"], "fx": K[0, 0], "fy": K[1, 1],
                   "cx": K[0, 2], "cy": K[1, 2]},
        "target": {"points": np.array(geometry["P"]).T.tolist()},
        "initial": {"w_T_c": geometry["w_T_c0"]},
        "desired": {"image_points": np.array(geometry["p_d"]).T.tolist()},
        "servo": {"gain": 0.08, "dt": 1.0, "max_iterations": niter},
    }
    case = parse_case(table, "mvtb-ibvs-example")
    out = {}
    for label, depth, smoothing in (("true", "true", 0.0), ("estimate", "estimate", 0.0),
                                    ("estimate, smoothing 0.8", "estimate", 0.8), ("constant", "constant", 0.0)):
        r = simulate(case, "ibvs", depth=depth, depth_smoothing=smoothing)
        out[label] = {"steps": r.iterations if r.converged else None, "stop": r.stop_reason,
                      "final_error_px": r.final_feature_error_px}
    return out


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mvtb-python", default=os.environ.get("MVTB_PYTHON"),
                   help="a Python with machinevision-toolbox-python installed (or $MVTB_PYTHON)")
    p.add_argument("--niter", type=int, default=400)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    if not args.mvtb_python:
        print("ibvs_depth_mvtb: give --mvtb-python (an environment with machinevision-toolbox-python)",
              file=sys.stderr)
        return 2
    r = subprocess.run([args.mvtb_python, "-c", MVTB_SCRIPT, str(args.niter)], capture_output=True, text=True,
                       timeout=600)
    if r.returncode != 0:
        print(f"ibvs_depth_mvtb: MVTB run failed: {r.stderr.strip().splitlines()[-1:]}", file=sys.stderr)
        return 1
    mvtb = json.loads(r.stdout.strip().splitlines()[-1])
    ours = vsd_runs(mvtb["geometry"], args.niter)
    rows = []
    for mode in ("true", "estimate", "constant"):
        rows.append({"depth": mode, "mvtb_steps": first_within(mvtb[mode]["max_point_error_px"]),
                     "vsd_steps": ours[mode]["steps"], "vsd_stop": ours[mode]["stop"]})
    rows.append({"depth": "estimate, smoothing 0.8", "mvtb_steps": None,
                 "vsd_steps": ours["estimate, smoothing 0.8"]["steps"], "vsd_stop": ours["estimate, smoothing 0.8"]["stop"]})
    print(f"IBVS on MVTB's example, steps until every point is within 1 px ({args.niter} at most):")
    print(f"  {'depth':26s} {'MVTB':>6s} {'vsd':>6s}  vsd stop")
    for row in rows:
        m = "-" if row["mvtb_steps"] is None else str(row["mvtb_steps"])
        v = "-" if row["vsd_steps"] is None else str(row["vsd_steps"])
        print(f"  {row['depth']:26s} {m:>6s} {v:>6s}  {row['vsd_stop']}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"rows": rows, "vsd": ours, "geometry": mvtb["geometry"]}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
