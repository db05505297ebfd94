"""A plant for tests: ``vsd router`` with the shipped per-cell ACL (configs/plant/) and real
daemons (``vsd run`` on simulated hardware) connected to it as clients.  Everything runs on
127.0.0.1 with free ports; every process is stopped by PID."""

from __future__ import annotations

import time
from pathlib import Path

from tests.ops.daemon_proc import DaemonProcess, client_session

REPO = Path(__file__).resolve().parents[2]
PLANT_CONFIGS = REPO / "configs" / "plant"
# lighter than production on the shared 2-core machine: 125 Hz control, 15 fps camera
LIGHT = ["robot.rate_hz=125.0", "camera.fps=15.0", "telemetry.state_rate_hz=25.0"]


def install(root: Path) -> Path:
    """configs/plant/* with /etc/vsd/ pointing into ``root``, and the example users file."""
    etc = root / "etc" / "vsd"
    (etc / "plant").mkdir(parents=True)
    for f in PLANT_CONFIGS.glob("*.json5"):
        (etc / "plant" / f.name).write_text(f.read_text().replace("/etc/vsd/", f"{etc}/"))
    (etc / "plant-users.txt").write_text((PLANT_CONFIGS / "plant-users.example.txt").read_text())
    return etc / "plant"


def plant_daemon(workdir: Path, name: str, endpoint: str, config_file: Path | None, extra=()) -> DaemonProcess:
    """A daemon named ``name`` connecting as a zenoh client to ``endpoint`` (not started)."""
    d = Path(workdir) / name
    d.mkdir(exist_ok=True)
    overrides = LIGHT + [f"name='{name}'", "zenoh.mode='client'", f"zenoh.connect=['{endpoint}']",
                         "zenoh.listen=[]"] + list(extra)
    if config_file:
        overrides.append(f"zenoh.config_file='{config_file}'")
    return DaemonProcess(d, overrides, duration_s=170.0)


# a raw zenoh client session to the router (ZError if it cannot connect): the ops helper's
session = client_session


def statuses(sess, pattern: str = "*", timeout_s: float = 3.0) -> dict:
    from vsd.plant.listing import statuses as _statuses

    return {n: s for n, s in _statuses(sess, pattern, timeout_s).items() if isinstance(s, dict)}


def wait_for(predicate, timeout_s: float, what: str, interval_s: float = 0.2):
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(interval_s)
