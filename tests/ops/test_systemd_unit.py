"""configs/vsd.service: ``systemd-analyze verify`` accepts it with no output at all (it only
warns on stderr, with exit 0, for unknown or misspelt settings, so any stderr fails), and it
asks for what the daemon relies on."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

UNIT = Path(__file__).resolve().parents[2] / "configs" / "vsd.service"
INSTALLED_EXEC = "/usr/local/bin/vsd"

pytestmark = pytest.mark.skipif(shutil.which("systemd-analyze") is None,
                                reason="systemd-analyze not installed (apt-get install systemd)")


def verify(text: str, directory: Path) -> subprocess.CompletedProcess:
    """Run ``systemd-analyze verify`` on ``text`` saved as vsd.service in ``directory``.

    verify checks that ExecStart's program exists; when vsd is not installed at
    /usr/local/bin/vsd here, that one path is pointed at this environment's vsd entry point
    (nothing else in the unit is changed).
    """
    if not os.access(INSTALLED_EXEC, os.X_OK):
        here = shutil.which("vsd")
        exe = os.path.realpath(here) if here else sys.executable
        text = text.replace(INSTALLED_EXEC, exe)
    path = directory / "vsd.service"
    path.write_text(text)
    return subprocess.run(["systemd-analyze", "verify", str(path)], capture_output=True, text=True,
                          timeout=60, cwd=str(directory))


def settings(text: str) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith(("#", ";", "[")) and "=" in line:
            key, _, value = line.partition("=")
            out.setdefault(key.strip(), []).append(value.strip())
    return out


@pytest.mark.timeout(60)
def test_unit_verifies_without_any_warning(tmp_path):
    r = verify(UNIT.read_text(), tmp_path)
    assert r.returncode == 0 and r.stderr == "" and r.stdout == "", r.stderr + r.stdout


@pytest.mark.timeout(60)
def test_a_misspelt_setting_is_caught(tmp_path):
    # The check above can fail: systemd exits 0 on an unknown key but says so on stderr.
    r = verify(UNIT.read_text().replace("LimitRTPRIO=", "LimitRTPRIOO="), tmp_path)
    assert "LimitRTPRIOO" in r.stderr


def test_unit_asks_for_what_the_daemon_relies_on():
    s = settings(UNIT.read_text())
    assert s["Type"] == ["notify"] and s["NotifyAccess"] == ["main"]
    assert s["WatchdogSec"] and s["Restart"] == ["on-failure"] and s["TimeoutStopSec"]
    assert s["ExecStart"] == [f"{INSTALLED_EXEC} run --config /etc/vsd/vsd.toml"]
    assert s["User"] == ["vsd"] and "dialout" in s["SupplementaryGroups"][0].split()
    assert s["LimitRTPRIO"] and s["LimitMEMLOCK"] == ["infinity"]
    assert "2" in s["RestartPreventExitStatus"][0].split()  # config errors are not retried
    # realtime is per thread: never a process-wide policy from systemd
    assert not {"CPUSchedulingPolicy", "CPUSchedulingPriority"} & set(s)
    # serial adapters, cameras and /dev/cpu_dma_latency must stay reachable: no device
    # allow-list, explicit or implied (ProtectClock= implies DeviceAllow=char-rtc)
    assert not {"DeviceAllow", "DevicePolicy", "PrivateDevices", "ProtectClock"} & set(s)


def test_the_compiled_kernels_have_a_writable_cache_under_the_sandbox():
    """ProtectSystem=strict and ProtectHome=yes leave the install and home read-only: the numba
    cache must be a directory systemd creates for the service, else every start compiles."""
    s = settings(UNIT.read_text())
    assert s["CacheDirectory"] == ["vsd"]
    assert "NUMBA_CACHE_DIR=/var/cache/vsd" in s["Environment"]
