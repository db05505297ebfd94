"""The fault-injection soak in CI: ``vsd soak`` for 20 s of faults per robot (about 60 s in
all), the daemon with its configured scheduling (SCHED_FIFO control thread: on a loaded shared
machine, ``--light`` starves the daemon into Bus Watchdog and RTDE watchdog trips nobody
injected), and every check of the soak must pass.  The 10-minute soaks are run by hand:
``vsd soak --robot ur --duration 600``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SOAK_S = 20.0


@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.parametrize("robot", ["sim", "ur", "dynamixel"])
def test_soak_checks_pass(robot, tmp_path):
    out = tmp_path / "soak.json"
    proc = subprocess.run(
        [sys.executable, "-m", "vsd.cli.main", "soak", "--robot", robot, "--duration", str(SOAK_S),
         "--seed", "1", "--json", str(out), "--workdir", str(tmp_path / "work")],
        cwd=str(ROOT), capture_output=True, text=True, timeout=280)
    table = proc.stdout + proc.stderr[-3000:]
    assert out.exists(), f"soak wrote no report (exit {proc.returncode}):\n{table}"
    rep = json.loads(out.read_text())
    # the soak itself ran: faults were injected, it stopped by itself and left nothing behind
    assert rep["faults"], table
    assert rep["checks"]["no_leftover_processes"]["ok"], table
    assert rep["elapsed_s"] < SOAK_S + 120, table
    assert rep["ok"] and proc.returncode == 0, table
