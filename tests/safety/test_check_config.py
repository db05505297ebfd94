"""``vsd check-config`` and ``vsd run --dry-run``: the shipped emulated configs pass against
their emulators with the emulators' motion and torque state and write counters unchanged; a
broken config fails with one line (exit 2)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
UR_CONFIG = str(ROOT / "configs" / "ur-emulated.toml")
PTU_CONFIG = str(ROOT / "configs" / "ptu-emulated.toml")
WRITE_INSTRUCTIONS = ("3", "4", "5", "6", "8", "131", "147")  # WRITE, REG WRITE, ACTION, RESET, REBOOT, SYNC/BULK WRITE


def vsd(*args, timeout=90):
    return subprocess.run([sys.executable, "-m", "vsd.cli.main", *args], capture_output=True, text=True,
                          timeout=timeout, stdin=subprocess.DEVNULL)


@pytest.mark.timeout(120)
def test_ur_emulated_passes_read_only(tmp_path):
    pytest.importorskip("rtde_receive")
    from tests.ur.conftest import EmulatedUR

    emu = EmulatedUR(None, ["--config", UR_CONFIG, "--unlock-delay", "0.4"])
    try:
        before = emu.status()
        report = tmp_path / "report.json"
        p = vsd("check-config", UR_CONFIG, "--set", f'robot.options.host="{emu.address}"',
                "--set", "robot.options.start_emulator=false", "--json", str(report))
        after = emu.status()
    finally:
        emu.close()
    assert p.returncode == 0, p.stdout + p.stderr
    doc = json.loads(report.read_text())
    assert doc["robot"]["robot_mode"] == "RUNNING" and len(doc["robot"]["q"]) == 6
    assert doc["camera"]["frames"] >= 2 and doc["camera"]["stamps_increasing"]
    assert "target:               seen" in p.stdout
    for key in ("q", "tcp_pose", "motion", "program", "speed_target_changes", "robot_mode", "safety_mode"):
        assert before[key] == after[key], key  # no motion, no program, no speed target
    assert after["stats"]["input_packages"] == before["stats"]["input_packages"] == 0  # nothing written over RTDE


@pytest.mark.timeout(120)
def test_ptu_emulated_passes_read_only():
    pytest.importorskip("dynamixel_sdk")
    from vsd.sim_drivers.dynamixel_emulator.control import EmulatorControl
    from vsd.sim_drivers.dynamixel_emulator.launcher import EmulatorProcess

    tmp = tempfile.mkdtemp(prefix="vsd-dxl-")  # short: AF_UNIX names are limited to 108 bytes
    link = f"{tmp}/ttyDXL"
    emu = EmulatorProcess(link, (1, 2), ["--initial-deg", "1:6", "--initial-deg", "2:-4"])
    try:
        with EmulatorControl(link + ".ctl") as ctl:
            before = ctl.status()
            p = vsd("check-config", PTU_CONFIG, "--set", f'robot.options.port="{link}"')
            after = ctl.status()
    finally:
        emu.stop()
        shutil.rmtree(tmp, ignore_errors=True)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "target:               seen" in p.stdout
    writes = {k: after["counters"]["by_instruction"].get(k, 0) - before["counters"]["by_instruction"].get(k, 0)
              for k in WRITE_INSTRUCTIONS}
    assert not any(writes.values()), writes
    assert after["counters"]["by_instruction"].get("2", 0) > before["counters"]["by_instruction"].get("2", 0)  # it read
    for a, b in zip(before["servos"], after["servos"]):
        for key in ("torque", "operating_mode", "goal_velocity", "position_units", "baud", "bus_watchdog"):
            assert a[key] == b[key], (a["id"], key)


def test_broken_config_fails_with_one_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(Path(UR_CONFIG).read_text().replace("rate_hz = 500.0", "rate_hz = -5"))
    p = vsd("check-config", str(bad))
    assert p.returncode == 2
    assert p.stdout == "" and p.stderr.count("\n") == 1 and "robot.rate_hz" in p.stderr


def test_run_dry_run_on_the_simulated_default():
    p = vsd("run", "--dry-run")
    assert p.returncode == 0, p.stderr
    assert "target:               seen" in p.stdout and "goal:" in p.stdout


def test_goal_outside_the_envelope_is_a_problem_exit_1():
    # the simulated default's goal puts the tool at z = 0.50 m: a workspace floor at 0.55 excludes it
    p = vsd("check-config", str(ROOT / "vsd" / "data" / "default.toml"),
            "--set", "safety.envelope.workspace_min=[0, -1, 0.55]", "--set", "safety.envelope.workspace_max=[1, 1, 1]")
    assert p.returncode == 1, p.stdout + p.stderr
    assert "problem: the goal is outside the workspace box" in p.stdout
