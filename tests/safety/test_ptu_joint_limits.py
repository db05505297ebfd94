"""The daemon on configs/ptu-emulated.toml (the real dynamixel-sdk into the emulated servo chain)
with a pan limit the moving target pulls the unit past: the pan never passes it, the commands
decelerate within the limiter's limits, the reason is counted."""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from vsd.config import load_config
from vsd.runtime.daemon import Daemon

from tests.net import free_tcp_port
from tests.safety.limits_check import assert_decelerates_within_limits

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "ptu-emulated.toml"
# the unit starts at pan 6 deg; centring the target takes it to 0 +- 2.9 deg.  The limit is a
# whole number of the servo's position units (360/4096 deg), so a reading can sit exactly on it
UNIT_DEG = 360.0 / 4096
PAN_MIN_DEG = 34 * UNIT_DEG  # 2.99 deg


def run_once() -> dict:
    tmp = tempfile.mkdtemp(prefix="vsd-ptu-")
    link = f"{tmp}/ttyDXL"
    cfg = load_config(CONFIG, {"robot": {"options": {"port": link}},
                               "zenoh": {"listen": [f"tcp/127.0.0.1:{free_tcp_port()}"]},
                               "safety": {"joints": {"limits_deg": [[PAN_MIN_DEG, 150.0], [-60.0, 60.0]]}}})
    d = Daemon(cfg, record_commands=1 << 13)
    pan, faults = [], []
    try:
        d.start()
        t_end = time.monotonic() + 6.0
        while time.monotonic() < t_end:
            if d.last_state is not None:
                pan.append(float(d.last_state.q[0]))
            if d.fault is not None:
                faults.append(d.fault)
            time.sleep(0.005)
        summary = d.summary()
    finally:
        d.shutdown()
        shutil.rmtree(tmp, ignore_errors=True)
    n = min(d.commands_logged, d.command_log.shape[0])
    return {"summary": summary, "safety": summary["safety"], "pan": pan, "faults": faults, "cfg": cfg,
            "log": d.command_log[:n].copy()}


@pytest.mark.timeout(240)
def test_pan_limit_is_not_passed():
    # A run in which the bus faulted (under a load of 16 on this 2-core machine the emulated
    # servos went silent for 96 ms: seen) proves nothing about the guard: run again, 3 times at most
    for _ in range(2):
        r = run_once()
        if not r["faults"]:
            break
    else:
        r = run_once()
    s, pan = r["safety"], r["pan"]
    assert s["cycles_by_reason"]["joint"] > 0, s
    assert s["min_distance"]["joint"] >= -1e-9, s
    assert min(np.degrees(pan)) >= PAN_MIN_DEG - 1e-9
    assert min(np.degrees(pan)) < PAN_MIN_DEG + 1.0  # it went to the limit
    assert_decelerates_within_limits(r, window=10)  # 50 ms at 200 Hz
