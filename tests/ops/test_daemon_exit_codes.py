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


@pytest.mark.timeout(90)
def test_terminal_fault_exits_1_after_publishing_the_fault_logged_once(tmp_path):
    """Issue 10 item 1 (daemon side): a fault that ends the run is exit 1 (systemd's
    Restart=on-failure acts), its events reach zenoh before the bus stops, and each is logged
    once as one readable line."""
    import json

    from tests.ops.daemon_proc import DaemonProcess

    port = free_port()
    # The fault comes 8 s after the robot opened: time for a loaded machine to start the daemon
    # and for us to subscribe before it.
    d = DaemonProcess(tmp_path, [f"zenoh.listen=['tcp/127.0.0.1:{port}']", "robot.options.fault_after_s=8.0"],
                      duration_s=60).start()
    events = []
    s = sub = None
    try:
        s = d.connect(f"tcp/127.0.0.1:{port}")
        sub = s.declare_subscriber("vsd/sim/events", lambda smp: events.append(json.loads(smp.payload.to_bytes())))
        d.proc.wait(40)
    finally:
        if sub is not None:
            sub.undeclare()
        if s is not None:
            s.close()
        rc = d.stop()
    err, out = d.stderr(), d.stdout()
    assert rc == 1, err[-2000:]
    faults = [e for e in events if e.get("event") == "fault" and e.get("source") == "robot"]
    assert faults and "injected hardware fault" in faults[0]["reason"] and faults[0]["terminal"], events
    assert any(e.get("event") == "run_ended" for e in events), events
    assert "ended by a fault:" in out and "injected hardware fault" in out
    fault_lines = [ln for ln in err.splitlines() if "fault (robot)" in ln]
    assert len(fault_lines) == 1, err
    assert "event: {" not in err and "Traceback" not in err, err
    assert err.strip().splitlines()[-1].startswith("vsd: the run ended on a fault: "), err
