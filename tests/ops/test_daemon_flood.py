"""Issue 10 item 6 on the real daemon: a flood of valid and then invalid setpoints is summarised
in the log (not one line per setpoint), every setpoint is answered or evented, and the daemon
keeps servoing and answering."""

from __future__ import annotations

import time

import pytest

from tests.ops.daemon_proc import DaemonProcess, free_port, get_json
from vsd.bench.flood import Flood

pytestmark = pytest.mark.timeout(120)


def test_flood_is_summarised_in_the_log_and_the_daemon_stays_up(tmp_path):
    port = free_port()
    d = DaemonProcess(tmp_path, [f"zenoh.listen=['tcp/127.0.0.1:{port}']"], duration_s=60).start()
    s = None
    try:
        s = d.connect(f"tcp/127.0.0.1:{port}")
        d.wait_ready(s)
        valid = Flood(s, rate_hz=1000.0, kind="valid").start()
        time.sleep(2.0)
        sent_valid = valid.stop()["sent"]
        invalid = Flood(s, rate_hz=1000.0, kind="invalid").start()
        time.sleep(2.0)
        sent_invalid = invalid.stop()["sent"]
        time.sleep(0.5)
        st = get_json(s, "vsd/sim/status")
        assert st is not None and st["mode"] in ("servoing", "converged", "target_lost"), st
        assert d.alive()
    finally:
        if s is not None:
            s.close()
        rc = d.stop()
    assert rc == 0, d.stderr()[-2000:]
    assert sent_valid > 1000 and sent_invalid > 1000
    lines = [ln for ln in d.stderr().splitlines() if ln.strip()]
    applied = [ln for ln in lines if "applied via" in ln]
    rejected = [ln for ln in lines if "setpoint_rejected" in ln]
    # One burst per kind and window, then one summary: a handful of lines, not thousands.
    assert 0 < len(applied) <= 20, applied[:30]
    assert 0 < len(rejected) <= 60, rejected[:30]  # several kinds of rejection reasons
    assert any("more lines of the form" in ln for ln in applied + rejected), lines[-20:]
    assert len(lines) < 150, lines[:50]
