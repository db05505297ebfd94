"""Issue 10 item 6: repeated log lines are summarised, events are one readable line."""

from __future__ import annotations

import io
import re
import logging

from vsd.ops.journal import RepeatFilter, format_event, setup_logging


class FakeTime:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_a_flood_of_the_same_line_becomes_one_line_and_a_summary():
    buf = io.StringIO()
    handle = setup_logging("info", stream=buf, env={}, queued=False)
    clock = FakeTime()
    handle.repeats.clock = clock
    log = logging.getLogger("vsd.test.repeats")
    try:
        for i in range(730):
            log.warning("no RTDE data for %.2f s", 0.1 + i * 1e-4)
            clock.t += 48.0 / 730
        log.info("something else")
    finally:
        handle.close()
    lines = buf.getvalue().splitlines()
    rtde = [ln for ln in lines if "no RTDE data" in ln]
    summaries = [ln for ln in rtde if "more lines of the form" in ln]
    # 48 s with a 10 s window: a burst of 5 lines per window plus one summary per window.
    assert 10 <= len(rtde) <= 40, lines
    assert summaries and all("WARNING" in ln for ln in summaries)
    counted = sum(int(re.search(r"(\d+) more lines of the form", ln).group(1)) for ln in summaries)
    assert counted + (len(rtde) - len(summaries)) == 730
    assert any("something else" in ln for ln in lines)


def test_different_templates_are_not_merged():
    f = RepeatFilter(10.0, clock=FakeTime(), burst=1)
    out = []
    f.emit = out.append
    mk = lambda msg, *a: logging.makeLogRecord({"name": "vsd", "levelno": 30, "msg": msg, "args": a})  # noqa: E731
    assert f.filter(mk("a %d", 1)) and f.filter(mk("b %d", 1))
    assert not f.filter(mk("a %d", 2))
    f.flush()
    assert len(out) == 1 and out[0].getMessage().startswith("1 more lines of the form") and "a 2" in out[0].getMessage()


def test_a_few_alternating_state_lines_all_pass():
    f = RepeatFilter(10.0, clock=FakeTime())
    mk = lambda msg: logging.makeLogRecord({"name": "vsd", "levelno": 30, "msg": msg, "args": ()})  # noqa: E731
    assert all(f.filter(mk(m)) for m in ["stalled", "healthy again"] * 5)


def test_event_line_is_readable():
    line = format_event({"event": "fault", "source": "robot", "reason": "robot mode protective_stop",
                         "faults": ["protective_stop"], "t_s": 1.5})
    assert line == "fault (robot): robot mode protective_stop [faults=['protective_stop']]"
    assert "{" not in format_event({"event": "mode", "mode": "servoing", "previous": None})


def test_a_summary_never_claims_different_messages_were_the_same():
    """A flood of different setpoints shares one template: the summary names the template and
    the last message, and does not call them 'the same message' (the soak found 'same message
    repeated 3997 times: setpoint enable applied' for target_lost_timeout_s puts)."""
    buf = io.StringIO()
    handle = setup_logging("info", stream=buf, env={}, queued=False)
    clock = FakeTime()
    handle.repeats.clock = clock
    log = logging.getLogger("vsd.test.repeats2")
    try:
        log.info("setpoint %s applied via %s", "enable", "query")
        for i in range(50):
            log.info("setpoint %s applied via %s", "target_lost_timeout_s", "put")
            clock.t += 0.01
        clock.t += 20.0
        log.info("after the window")
    finally:
        handle.close()
    lines = buf.getvalue().splitlines()
    summaries = [ln for ln in lines if "more lines of the form" in ln]
    assert summaries, lines
    assert not any("same message" in ln for ln in lines)
    assert all("'setpoint %s applied via %s'" in ln for ln in summaries), summaries
    assert "the last: setpoint target_lost_timeout_s applied via put" in summaries[-1], summaries
