"""The daemon on simulated hardware with a fixed camera (configs/sim-eye-to-hand.toml): the
simulated arm carries the target, the simulated camera renders it from the base, the dots
tracker measures it and the controller's eye-to-hand mapping brings it to the goal (a start
closer than the config's: 8 deg and 3 cm off, so the run is short; 125 Hz, a CB3's rate, and
15 frames/s, so a loaded machine still runs most periods).  Two runs starved by the machine
(most periods missed) are a skip that says so, not a pass."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

E2H = Path(__file__).resolve().parents[2] / "configs" / "sim-eye-to-hand.toml"
STARVED = 0.5  # a run that missed more than this share of its periods says nothing about the mount


def _run(tmp_path: Path, i: int) -> tuple[dict, str]:
    summary = tmp_path / f"summary{i}.json"
    argv = [sys.executable, "-m", "vsd", "run", "--config", str(E2H), "--until-converged", "--duration", "30",
            "--summary-json", str(summary), "--set", "sim.b_T_e0={xyz=[0.47,-0.02,0.38],rpy_deg=[3.0,-3.0,-8.0]}",
            "--set", "robot.rate_hz=125.0", "--set", "camera.fps=15.0", "--set", "telemetry.enabled=false",
            "--set", "runtime.fifo_priority=0", "--set", 'runtime.progress="never"']
    p = subprocess.run(argv, capture_output=True, text=True, timeout=80, cwd=tmp_path, stdin=subprocess.DEVNULL)
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(summary.read_text()), p.stdout[-1500:]


@pytest.mark.timeout(180)
def test_daemon_converges_with_the_fixed_camera(tmp_path):
    for i in range(2):  # once more only if the machine starved the first run (said in the message)
        s, out = _run(tmp_path, i)
        starved = s["missed_deadlines"] > STARVED * (s["missed_deadlines"] + s["cycles"])
        if s["converged"] or not starved:
            break
    if not s["converged"] and starved:
        pytest.skip(f"the machine starved both runs ({s['missed_deadlines']} periods missed, "
                    f"{s['cycles']} run): nothing measured about the fixed camera")
    assert s["converged"], (s, out)
    assert s["final_feature_error_px"] < 1.0
