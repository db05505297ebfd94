"""Teach by showing without a model (issue 14): convergence of the model-free laws from random
starts within 30 deg / 20 cm of the goal, on the planar scene (homography) and on the non-planar
box (essential matrix), at several pixel-noise levels, with the plane's or scene's distance
guessed 1.5x too far.  A measurement, not a test.

    python benchmarks/teach_by_showing.py [--starts 20] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import sys


def main(argv: list[str]) -> int:
    from vsd.sim.cases import builtin_case
    from vsd.sim.teach import MODEL_FREE_LAWS, essential_study, study

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--starts", type=int, default=20)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    case = builtin_case("general")
    rows = []
    for scene in ("plane", "box"):
        for noise in (0.0, 0.3, 0.5):
            for law in MODEL_FREE_LAWS:
                r = (study(case, law, args.starts, texture_points=40, noise_px=noise) if scene == "plane"
                     else essential_study(case, law, args.starts, noise_px=noise))
                rows.append({"scene": scene, "noise_px": noise, "law": law, "converged": r.converged, "runs": r.runs,
                             "steps_median": r.steps_median, "steps_max": r.steps_max,
                             "final_error_px_max": r.final_error_px_max, "failures": r.failures})
                print(f"{scene:5s} noise {noise:.1f} px {law:8s} {r.converged:3d}/{r.runs:<3d} "
                      f"steps median {r.steps_median} max {r.steps_max}  "
                      + ("; ".join(f"#{f['start']} {f['stop']} at {f['final_error_px']:.2f} px" for f in r.failures)),
                      flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
