"""``vsd run`` fails fast with one clear line: exit 2 for a config problem (before any hardware
is touched), exit 1 when the hardware cannot be reached."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.ops.daemon_proc import free_port

REPO = Path(__file__).resolve().parents[2]


def run_vsd(*args: str, timeout_s: float = 30.0) -> tuple[int, list[str], float]:
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "vsd.cli.main", "run", *args], capture_output=True, text=True,
                       timeout=timeout_s, stdin=subprocess.DEVNULL)
    return r.returncode, [line for line in r.stderr.splitlines() if line.strip()], time.monotonic() - t0


@pytest.mark.timeout(60)
@pytest.mark.parametrize("args,needle", [
    (["--set", "control.gain=-1"], "control.gain"),
    (["--set", "control.gian=1.0"], "control.gian"),
    (["--config", "/nonexistent/vsd.toml"], "cannot read"),
], ids=["range", "unknown-key", "missing-file"])
def test_invalid_config_exits_2_with_one_line(args, needle):
    rc, lines, elapsed = run_vsd(*args, "--set", f"zenoh.listen=['tcp/127.0.0.1:{free_port()}']")
    assert rc == 2, lines
    assert len(lines) == 1 and lines[0].startswith("vsd: ") and needle in lines[0], lines
    assert elapsed < 15


@pytest.mark.timeout(60)
def test_broken_toml_exits_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'sim'\n[robot\ndriver = 'sim-arm'\n")
    rc, lines, _ = run_vsd("--config", str(bad))
    assert rc == 2 and len(lines) == 1 and "not valid TOML" in lines[0], lines


@pytest.mark.timeout(60)
def test_unreachable_hardware_exits_1_with_one_line(tmp_path):
    missing = tmp_path / "ttyUSB-not-there"
    rc, lines, elapsed = run_vsd("--config", str(REPO / "configs" / "ptu-dynamixel.toml"),
                                 "--set", f"robot.options.port='{missing}'",
                                 "--set", f"zenoh.listen=['tcp/127.0.0.1:{free_port()}']")
    assert rc == 1, lines
    assert len(lines) == 1 and lines[0].startswith("vsd: ") and str(missing) in lines[0], lines
    assert elapsed < 15
