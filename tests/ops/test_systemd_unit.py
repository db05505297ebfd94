"""configs/vsd.service: ``systemd-analyze verify`` accepts it with no output at all (it only
warns on stderr, with exit 0, for unknown or misspelt settings, so any stderr fails), and it
asks for what the daemon relies on."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.ops.daemon_proc import free_port

UNIT = Path(__file__).resolve().parents[2] / "configs" / "vsd.service"
INSTALLED_EXEC = "/opt/vsd/bin/vsd"  # the README installs vsd in a venv at /opt/vsd

pytestmark = pytest.mark.skipif(shutil.which("systemd-analyze") is None,
                                reason="systemd-analyze not installed (apt-get install systemd)")


def verify(text: str, directory: Path) -> subprocess.CompletedProcess:
    """Run ``systemd-analyze verify`` on ``text`` saved as vsd.service in ``directory``.

    verify checks that ExecStart's program exists; when vsd is not installed at
    /opt/vsd/bin/vsd here, that one path is pointed at this environment's vsd entry point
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
    assert s["LimitNICE"] == ["-10"]  # the UR driver's rtde_thread_nice default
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


def _unit_here(directory: Path) -> Path:
    text = UNIT.read_text()
    if not os.access(INSTALLED_EXEC, os.X_OK):
        here = shutil.which("vsd")
        text = text.replace(INSTALLED_EXEC, os.path.realpath(here) if here else sys.executable)
    path = directory / "vsd.service"
    path.write_text(text)
    return path


@pytest.mark.timeout(60)
def test_security_exposure_is_ok(tmp_path):
    """systemd-analyze security scores the unit <= 3.5 ("OK"; it was 6.5, MEDIUM)."""
    r = subprocess.run(["systemd-analyze", "security", "--offline=true", str(_unit_here(tmp_path))],
                       capture_output=True, text=True, timeout=60, cwd=str(tmp_path))
    m = re.search(r"Overall exposure level for vsd\.service: ([0-9.]+)", r.stdout + r.stderr)
    if m is None and "offline" in r.stderr:
        pytest.skip(f"this systemd-analyze has no --offline: {r.stderr.strip()[:120]}")
    assert m, r.stdout[-500:] + r.stderr[-500:]
    assert float(m.group(1)) <= 3.5, r.stdout


def test_the_hardening_keeps_what_realtime_and_the_jit_need():
    s = settings(UNIT.read_text())
    assert s["CapabilityBoundingSet"] == [""] and s["SystemCallArchitectures"] == ["native"]
    assert s["SystemCallFilter"] == ["@system-service"] and s["SystemCallErrorNumber"] == ["EPERM"]
    assert s["ProtectKernelLogs"] == ["yes"] and s["ProtectProc"] == ["invisible"]
    # SCHED_FIFO and numba's writable+executable JIT memory must stay allowed
    assert not {"RestrictRealtime", "MemoryDenyWriteExecute", "ProcSubset", "PrivateUsers"} & set(s)


def _filter_syscalls(group: str, seen: set | None = None) -> set[str]:
    """The system calls ``group`` allows, nested groups expanded (systemd-analyze syscall-filter)."""
    seen = set() if seen is None else seen
    text = subprocess.run(["systemd-analyze", "syscall-filter", group], capture_output=True, text=True,
                          timeout=60).stdout
    out: set[str] = set()
    for line in text.splitlines()[1:]:
        word = line.strip()
        if not word or word.startswith("#"):
            continue
        if word.startswith("@"):
            if word not in seen:
                seen.add(word)
                out |= _filter_syscalls(word, seen)
        else:
            out.add(word)
    return out


@pytest.mark.slow
@pytest.mark.timeout(180)
@pytest.mark.skipif(shutil.which("strace") is None, reason="strace not installed (apt-get install strace)")
def test_every_system_call_of_a_daemon_run_passes_the_units_filter(tmp_path):
    """systemd is not PID 1 on the test machines, so the unit cannot run here (systemd-run needs
    it).  Instead the daemon runs under strace, children included (vision and bus processes), and
    every system call it makes must be in the unit's SystemCallFilter; the real-time ones
    (sched_setscheduler for SCHED_FIFO, mlockall) are among them when the run got SCHED_FIFO
    and locked memory."""
    allowed = _filter_syscalls(settings(UNIT.read_text())["SystemCallFilter"][0])
    assert {"sched_setscheduler", "mlockall", "mlock"} <= allowed
    counts, summary = tmp_path / "strace.txt", tmp_path / "summary.json"
    r = subprocess.run(["strace", "-f", "-qq", "-c", "-o", str(counts), sys.executable, "-m", "vsd", "run",
                        "--duration", "2", "--summary-json", str(summary),
                        "--set", f"zenoh.listen=['tcp/127.0.0.1:{free_port()}']"],
                       capture_output=True, text=True, timeout=170, cwd=str(tmp_path))
    assert r.returncode == 0, r.stderr[-2000:]
    used = set()
    for line in counts.read_text().splitlines()[2:]:
        fields = line.split()
        if fields and not fields[0].startswith("-") and fields[-1] != "total":
            used.add(fields[-1])
    assert len(used) > 20, counts.read_text()
    assert not used - allowed, f"system calls outside SystemCallFilter: {sorted(used - allowed)}"
    realtime = json.loads(summary.read_text())["realtime"]
    if realtime["fifo"]:
        assert "sched_setscheduler" in used
    if realtime["memory_locked"]:
        assert "mlockall" in used
