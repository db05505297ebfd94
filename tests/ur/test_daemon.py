"""The whole daemon (``vsd run``) on configs/ur-emulated.toml against the emulator, as separate
processes: it converges on the simulated target through ur-rtde, and on SIGTERM the arm is at
rest before the daemon exits."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from .conftest import EmulatedUR

CONFIG = str(Path(__file__).resolve().parents[2] / "configs" / "ur-emulated.toml")


def free_port() -> int:
    """A free TCP port on 127.0.0.1 for the daemon's zenoh listener."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def vsd_run(address: str, port: int, *args: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "vsd.cli.main", "run", "--config", CONFIG,
           "--set", f'robot.options.host="{address}"', "--set", "robot.options.start_emulator=false",
           "--set", f'zenoh.listen=["tcp/127.0.0.1:{port}"]', *args]
    # its own process group: the daemon's spawned vision process is in it too, so cleanup can
    # end both (a SIGKILLed daemon leaves its vision child behind otherwise)
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            start_new_session=True)


def kill_group(proc: subprocess.Popen) -> None:
    """SIGKILL the daemon's process group (the daemon and its vision child), by its id."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    if proc.poll() is None:
        proc.wait(timeout=5)


def finish(proc: subprocess.Popen, timeout_s: float) -> str:
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        kill_group(proc)
        out, _ = proc.communicate()
        raise AssertionError(f"vsd run did not finish in {timeout_s} s:\n{out.decode()[-3000:]}")
    return out.decode()


@pytest.mark.timeout(60)
def test_daemon_converges_through_the_emulated_ur(tmp_path):
    emu = EmulatedUR(None, ["--config", CONFIG, "--rt-priority", "70"])
    summary = tmp_path / "summary.json"
    proc = vsd_run(emu.address, free_port(), "--until-converged", "--duration", "30", "--summary-json", str(summary))
    try:
        out = finish(proc, 45)
        assert proc.returncode == 0, out[-3000:]
        s = json.loads(summary.read_text())
        assert s["converged"], out[-3000:]
        assert s["final_feature_error_px"] < 1.0
        st = emu.status()
        assert np.abs(st["tcp_speed"]).max() < 1e-9  # at rest after the exit
        assert any("stopScript" in e["event"] for e in st["events"])
    finally:
        kill_group(proc)
        emu.close()


@pytest.mark.timeout(60)
def test_sigterm_leaves_the_arm_at_rest_before_the_daemon_exits():
    emu = EmulatedUR(None, ["--config", CONFIG, "--rt-priority", "70"])
    # the target circles, so the arm is moving when the signal arrives
    proc = vsd_run(emu.address, free_port(), "--duration", "30", "--set", 'sim.target_motion="circle"',
                   "--set", "sim.motion_amplitude_m=0.05", "--set", "sim.motion_period_s=4.0")
    try:
        t_end = time.monotonic() + 20
        while time.monotonic() < t_end and np.abs(emu.status()["tcp_speed"]).max() < 0.005:
            time.sleep(0.1)
        assert np.abs(emu.status()["tcp_speed"]).max() >= 0.005, "the arm never moved"
        os.kill(proc.pid, signal.SIGTERM)
        resting_while_alive = False
        while proc.poll() is None:
            st = emu.status()
            if np.abs(st["tcp_speed"]).max() < 1e-9 and proc.poll() is None:
                resting_while_alive = True
            time.sleep(0.01)
        out = finish(proc, 15)
        assert proc.returncode == 0, out[-3000:]
        assert resting_while_alive, "the arm was still moving when the daemon exited"
        st = emu.status()
        assert np.abs(st["tcp_speed"]).max() < 1e-9
        assert st["runtime_state"] == "STOPPED" and st["stats"]["watchdog_trips"] == 0
    finally:
        kill_group(proc)
        emu.close()


@pytest.mark.timeout(60)
def test_a_killed_daemon_is_stopped_by_the_controller_watchdog():
    emu = EmulatedUR(None, ["--config", CONFIG, "--rt-priority", "70"])
    proc = vsd_run(emu.address, free_port(), "--duration", "30", "--set", 'sim.target_motion="circle"',
                   "--set", "sim.motion_amplitude_m=0.05", "--set", "sim.motion_period_s=4.0")
    try:
        t_end = time.monotonic() + 20
        while time.monotonic() < t_end and np.abs(emu.status()["tcp_speed"]).max() < 0.005:
            time.sleep(0.05)
        assert np.abs(emu.status()["tcp_speed"]).max() >= 0.005, "the arm never moved"
        os.kill(proc.pid, signal.SIGKILL)  # no halt, no speedStop: speedL is latched
        t_kill = time.monotonic()
        proc.wait(timeout=10)
        while emu.status()["runtime_state"] == "PLAYING":
            assert time.monotonic() - t_kill < 1.0, "the program kept playing"
            time.sleep(0.01)
        st = emu.status()
        assert st["stats"]["watchdog_trips"] == 1
        time.sleep(0.3)  # the controller's stop ramp
        assert np.abs(emu.status()["tcp_speed"]).max() < 1e-9
    finally:
        kill_group(proc)
        emu.close()


@pytest.mark.timeout(60)
def test_protective_stop_halts_the_daemon_until_vsd_enable():
    emu = EmulatedUR(None, ["--config", CONFIG, "--rt-priority", "70", "--unlock-delay", "0.4"])
    port = free_port()
    proc = vsd_run(emu.address, port, "--duration", "40", "--set", 'sim.target_motion="circle"',
                   "--set", "sim.motion_amplitude_m=0.05", "--set", "sim.motion_period_s=4.0")

    def moving() -> bool:
        return float(np.abs(emu.status()["tcp_speed"]).max()) >= 0.005

    def wait(pred, timeout_s: float) -> bool:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            if pred():
                return True
            time.sleep(0.05)
        return False

    try:
        assert wait(moving, 20), "the arm never moved"
        emu.faults.call("protective_stop", reason="test bump")
        assert wait(lambda: not moving(), 2)
        time.sleep(1.0)  # past the unlock delay: nothing but an explicit enable may move it
        st = emu.status()
        assert st["safety_mode"] == "PROTECTIVE_STOP" and not moving()
        enable = subprocess.run([sys.executable, "-m", "vsd.cli.main", "enable", "-e", f"tcp/127.0.0.1:{port}",
                                 "-n", "ur-emulated", "--timeout", "10"],
                                capture_output=True, text=True, timeout=30)
        assert enable.returncode == 0, enable.stdout + enable.stderr
        assert wait(moving, 10), "the arm did not move again after vsd enable"
        assert emu.status()["safety_mode"] == "NORMAL"
        os.kill(proc.pid, signal.SIGTERM)
        out = finish(proc, 15)
        assert proc.returncode == 0, out[-3000:]
    finally:
        kill_group(proc)
        emu.close()
