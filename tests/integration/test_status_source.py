"""The bus process's status reply (vsd.runtime.bus_process.StatusSource) when the control
process's status record is late: the first query waits for it longer, and a reply without it
says so instead of silently lacking the law, gains and timing."""

import json
import threading
import time

from vsd.runtime import bus_process
from vsd.runtime.bus_process import StatusSource


class _Slot:
    """The status slot's reading side: a sequence number and the last JSON written."""

    def __init__(self):
        self.seq, self.data = 0, None

    def read(self):
        return self.seq, self.data

    def write(self, obj):
        self.data = json.dumps(obj).encode()
        self.seq += 1


class _Counter:
    def __init__(self):
        self.n = 0

    def bump(self):
        self.n += 1


class _Side:
    def __init__(self):
        self.status = _Slot()
        self.status_wanted = _Counter()
        self.events = type("E", (), {"dropped": 0})()

    def latest_state(self):
        return {"mode": "servoing", "fault": "", "feature_error_px": 1.0, "measurement_age_s": 0.01}


def test_a_late_first_record_is_waited_for():
    side = _Side()
    src = StatusSource(side, {"name": "sim"})
    # the control process answers 0.6 s after the request: later than a fresh query's wait
    timer = threading.Timer(0.6, side.status.write, args=({"law": "ibvs", "timing": {}},))
    timer.start()
    try:
        st = src()
    finally:
        timer.cancel()
    assert side.status_wanted.n == 1
    assert st["law"] == "ibvs" and st["name"] == "sim" and "control_status" not in st
    assert st["control_status_age_s"] >= 0.0


def test_no_record_at_all_is_said_in_the_reply(monkeypatch):
    monkeypatch.setattr(bus_process, "STATUS_FIRST_WAIT_S", 0.3)
    side = _Side()
    t0 = time.monotonic()
    st = StatusSource(side, {"name": "sim"})()
    assert time.monotonic() - t0 >= 0.3
    assert "law" not in st and "no status record from the control process" in st["control_status"]
    assert st["mode"] == "servoing" and st["name"] == "sim"
