"""``vsd sim --limits``: a case run through the daemon's limiter and envelope offline."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from vsd.config import load_config
from vsd.sim.cases import load_case_file
from vsd.sim.closed_loop import simulate
from vsd.sim.limits import DaemonLimits

ROOT = Path(__file__).resolve().parents[2]
BOOK = ROOT / "configs" / "cases" / "rvc3-partitioned.toml"


def test_book_case_partitioned_stays_bounded_with_the_daemon_limits():
    case = load_case_file(BOOK)
    free = simulate(case, "partitioned", gain=0.1, dt=1.0)  # lambda dt = 0.1
    cfg = load_config(None, {"robot": {"rate_hz": 100.0}, "telemetry": {"state_rate_hz": 50.0}})  # fewer updates: test time
    lim = DaemonLimits(cfg)
    limited = simulate(case, "partitioned", gain=0.1, dt=1.0, limits=lim)
    lim.release()
    start = limited.camera_positions[0]
    start_distance = float(np.linalg.norm(np.subtract(start, case.points_w.mean(0))))
    assert free.max_camera_distance_m > 2.0 * start_distance  # the law alone swings far out
    assert limited.converged
    assert limited.max_camera_distance_m <= start_distance + 1e-6
    steps = np.linalg.norm(np.diff(np.array(limited.camera_positions), axis=0), axis=1)
    assert steps.max() <= np.linalg.norm(cfg.robot.limits.velocity[:3]) * 1.0 + 1e-9  # |v| <= v_max per axis, 1 s
    assert limited.limits["max_linear_speed_m_s"] <= np.linalg.norm(cfg.robot.limits.velocity[:3]) + 1e-9


def test_envelope_applies_offline(tmp_path):
    case = load_case_file(BOOK)
    cfg = load_config(None, {"robot": {"rate_hz": 100.0}, "telemetry": {"state_rate_hz": 50.0},
                             "safety": {"envelope": {"workspace_min": [-3.0, -3.0, -3.5],
                                                     "workspace_max": [3.0, 3.0, 0.5]}}})
    lim = DaemonLimits(cfg)
    r = simulate(case, "partitioned", gain=0.1, dt=1.0, limits=lim)  # the goal is at z = 1: beyond the face
    lim.release()
    z = np.array(r.camera_positions)[:, 2]
    assert z.max() <= 0.5 + 1e-9
    assert r.limits["safety"]["cycles_by_reason"]["workspace"] > 0


def test_cli_limits_json_and_a_bad_limits_config(tmp_path):
    out = tmp_path / "run.json"
    p = subprocess.run([sys.executable, "-m", "vsd.cli.main", "sim", "--law", "partitioned", "--case-file", str(BOOK),
                        "--gain", "0.1", "--dt", "1", "--limits", "--json", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    doc = json.loads(out.read_text())
    assert doc["converged"] and doc["limits"]["limiter_updates"] > 0
    bad = tmp_path / "bad.toml"
    bad.write_text((ROOT / "configs" / "ur-emulated.toml").read_text() + "\n[safety.envelope]\nmax_tilt_deg = -1\n")
    p = subprocess.run([sys.executable, "-m", "vsd.cli.main", "sim", "--law", "ibvs", "--case", "general",
                        "--limits", str(bad)], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    assert p.stderr.strip().count("\n") == 0 and "safety.envelope.max_tilt_deg" in p.stderr
