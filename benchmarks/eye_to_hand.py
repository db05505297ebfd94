"""Eye-to-hand against eye-in-hand on the same relative geometry (issue 13's Done-when table):
every camera law, camera on the hand and camera fixed with the target on the tool, the same
camera-to-target start.  A measurement, not a test.

* offline (``vsd sim``, ideal camera): the course's ``general`` and ``symmetric`` cases, with
  the default fixed camera of vsd/sim/eye_to_hand.py; steps and final error per run;
* ``--daemon``: ``vsd run --until-converged`` on the simulated arm and camera, the embedded
  default (hand) against configs/sim-eye-to-hand.toml (fixed; the same start), one run per law
  and mount (``control.target_motion = "none"`` on both, the fixed camera's only choice; 15
  frames/s and ``--rate-hz``, so a loaded machine still runs most control periods).

"met" (exit 0): every law that converges on the hand converges on the fixed camera too.

    python benchmarks/eye_to_hand.py [--daemon [--duration S] [--rate-hz HZ]] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
E2H_CONFIG = ROOT / "configs" / "sim-eye-to-hand.toml"


def offline_rows() -> list[dict]:
    from vsd.control.laws import CAMERA_LAWS
    from vsd.sim.cases import BUILTIN_CASES, builtin_case
    from vsd.sim.closed_loop import simulate
    from vsd.sim.eye_to_hand import fixed_camera_for

    rows = []
    for name in BUILTIN_CASES:
        case = builtin_case(name)
        for law in CAMERA_LAWS:
            for mount in ("hand", "fixed"):
                r = simulate(case, law, mount=fixed_camera_for(case) if mount == "fixed" else None)
                rows.append({"where": "sim", "case": name, "law": law, "mount": mount, "converged": r.converged,
                             "stop": r.stop_reason, "steps": r.iterations,
                             "final_error_px": r.final_feature_error_px if r.final_feature_error_px < 1e300 else None})
    return rows


def daemon_run(config: str | None, law: str, duration_s: float, rate_hz: float) -> dict:
    """One ``vsd run --until-converged`` (subprocess, loopback only, no telemetry)."""
    with tempfile.TemporaryDirectory() as tmp:
        summary = Path(tmp) / "summary.json"
        argv = [sys.executable, "-m", "vsd", "run", "--until-converged", "--duration", str(duration_s),
                "--summary-json", str(summary), "--set", f'control.law="{law}"',
                "--set", 'control.target_motion="none"', "--set", "telemetry.enabled=false",
                "--set", "runtime.fifo_priority=0", "--set", 'runtime.progress="never"',
                "--set", f"robot.rate_hz={rate_hz}", "--set", "camera.fps=15.0"]
        if config:
            argv += ["--config", config]
        try:  # a cold compiled-kernel cache (hand runs) can take minutes to build on a loaded machine
            p = subprocess.run(argv, capture_output=True, text=True, timeout=duration_s + 300, cwd=tmp,
                               stdin=subprocess.DEVNULL)
        except subprocess.TimeoutExpired:
            return {"converged": False, "error": f"vsd run did not end within {duration_s + 300:g} s"}
        if not summary.exists():
            return {"converged": False, "error": (p.stderr.strip().splitlines() or ["no summary"])[-1]}
        s = json.loads(summary.read_text())
    return {"converged": bool(s["converged"]), "time_to_converge_s": s["time_to_converge_s"],
            "final_error_px": s["final_feature_error_px"], "cycles": s["cycles"],
            "missed_deadlines": s["missed_deadlines"]}


def daemon_rows(duration_s: float, rate_hz: float) -> list[dict]:
    from vsd.control.laws import CAMERA_LAWS

    rows = []
    for law in CAMERA_LAWS:
        for mount, config in (("hand", None), ("fixed", str(E2H_CONFIG))):
            r = daemon_run(config, law, duration_s, rate_hz)
            rows.append({"where": "daemon", "case": "default start", "law": law, "mount": mount, **r})
            print(f"daemon {law:12s} {mount:5s} converged {r['converged']!s:5s} "
                  f"t {r.get('time_to_converge_s')} s  final {r.get('final_error_px')} px {r.get('error', '')}",
                  flush=True)
    return rows


def met(rows: list[dict]) -> tuple[bool, list[str]]:
    """Every (where, case, law) converged on the hand also converged on the fixed camera."""
    by = {(r["where"], r["case"], r["law"], r["mount"]): r for r in rows}
    misses = [f"{w} {c} {law}" for (w, c, law, m), r in by.items()
              if m == "hand" and r["converged"] and not by[(w, c, law, "fixed")]["converged"]]
    return not misses, misses


def table(rows: list[dict]) -> str:
    lines = [f"{'where':6s} {'case':13s} {'law':12s} {'hand':>24s} {'fixed':>24s}"]
    keyed = {}
    for r in rows:
        keyed.setdefault((r["where"], r["case"], r["law"]), {})[r["mount"]] = r

    def cell(r):
        if r["where"] == "sim":
            e = r["final_error_px"]
            return f"{'yes' if r['converged'] else r['stop']:>10s} {r['steps']:4d} {e if e is not None else float('inf'):7.3g}px"
        t = r.get("time_to_converge_s")
        return f"{'yes' if r['converged'] else 'no':>10s} {t if t is not None else '-':>5} s {r['final_error_px'] or float('nan'):5.2g}px"

    for (w, c, law), pair in keyed.items():
        lines.append(f"{w:6s} {c:13s} {law:12s} {cell(pair['hand']):>24s} {cell(pair['fixed']):>24s}")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--daemon", action="store_true", help="also run the daemon on simulated hardware")
    p.add_argument("--duration", type=float, default=30.0, help="--daemon: at most this long per run [s]")
    p.add_argument("--rate-hz", type=float, default=125.0,
                   help="--daemon: robot.rate_hz for both mounts (125, a CB3's rate: a loaded machine "
                        "misses most 2 ms periods, and that, not the mount, then decides the run)")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    if args.json:
        from vsd.cli.paths import output_path_problem

        problem = output_path_problem("--json", args.json)
        if problem:
            print(f"eye_to_hand: {problem}", file=sys.stderr)
            return 2
    rows = offline_rows()
    if args.daemon:
        rows += daemon_rows(args.duration, args.rate_hz)
    print(table(rows))
    ok, misses = met(rows)
    print("met: every law converging on the hand converges with the fixed camera" if ok
          else f"NOT met: {', '.join(misses)}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"met": ok, "misses": misses, "rows": rows}, f, indent=1)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
