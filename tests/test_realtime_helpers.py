"""The daemon's helper threads at the lowest SCHED_FIFO (vsd.runtime.realtime): raised by name,
children of a raised thread start SCHED_OTHER (reset on fork), a computing thread (vision) is
never raised, and HelperPriority restores the caller's policy."""

from __future__ import annotations

import os
import subprocess
import sys
import threading

import pytest

from vsd.runtime.realtime import HELPER_FIFO_PRIORITY, HelperPriority, raise_helper_threads

RESET = getattr(os, "SCHED_RESET_ON_FORK", 0)


def _fifo_permitted() -> bool:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except (PermissionError, OSError):
        return False
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return True


pytestmark = pytest.mark.skipif(not _fifo_permitted(), reason="SCHED_FIFO not permitted here")


def _parked(name: str, body=None):
    go, done = threading.Event(), threading.Event()
    seen = {}

    def run():
        go.wait(5.0)
        if body is not None:
            body(seen)
        done.wait(5.0)

    t = threading.Thread(target=run, name=name, daemon=True)
    t.start()
    return t, go, done, seen


def test_helpers_are_raised_by_name_and_their_children_start_sched_other():
    def child_policies(seen):
        sub = threading.Thread(target=lambda: seen.__setitem__("thread", os.sched_getscheduler(0)))
        sub.start()
        sub.join()
        out = subprocess.run([sys.executable, "-c", "import os; print(os.sched_getscheduler(0))"],
                             capture_output=True, text=True, timeout=30)
        seen["process"] = int(out.stdout)

    relay, go_r, done_r, seen = _parked("vsd-relay", child_policies)
    vision, go_v, done_v, _ = _parked("vsd-vision")
    try:
        raised = raise_helper_threads([relay, vision, threading.current_thread()])
        assert raised == ["vsd-relay"]
        assert os.sched_getscheduler(relay.native_id) == os.SCHED_FIFO | RESET
        assert os.sched_getparam(relay.native_id).sched_priority == HELPER_FIFO_PRIORITY
        assert os.sched_getscheduler(vision.native_id) == os.SCHED_OTHER
        assert raise_helper_threads([relay]) == []  # already realtime: left as it is
        go_r.set()
        done_r.set()
        relay.join(10.0)
        assert seen == {"thread": os.SCHED_OTHER, "process": os.SCHED_OTHER}
    finally:
        go_r.set(), done_r.set(), go_v.set(), done_v.set()


def test_helper_priority_restores_the_callers_policy():
    before = os.sched_getscheduler(0)
    with HelperPriority(True):
        assert os.sched_getscheduler(0) == os.SCHED_FIFO | RESET
    assert os.sched_getscheduler(0) == before
    with HelperPriority(False):
        assert os.sched_getscheduler(0) == before
