"""Exact replay of files that start mid-run (issue 12): a recording started by the ``record``
setpoint long after the first cycle, and the file it rotated to, each replayed alone from the
controller state the recorder logged at its start (/vsd/replay_state, vsd/record/snapshot.py):
every command reproduced to 1e-9, measurements re-made from the raw frames by the dots tracker."""

from __future__ import annotations

import time

import numpy as np
import pytest

from tests.ops.daemon_proc import free_port, get_json
from tests.record.test_record_run import RecordingDaemon, _wait_recording
from tests.replay.make_fixture import OVERRIDES
from vsd.record import snapshot
from vsd.replay.engine import replay
from vsd.replay.recording import open_recording

pytestmark = [pytest.mark.timeout(180), pytest.mark.slow]


@pytest.fixture(scope="module")
def late_files(tmp_path_factory):
    """(first file, rotated file) of a recording started at cycle > 300 by the setpoint."""
    tmp = tmp_path_factory.mktemp("midrun")
    port = free_port()
    dp = RecordingDaemon(tmp, [f"zenoh.listen=['tcp/127.0.0.1:{port}']", *OVERRIDES, "record.rotate_s=1.0",
                               f"record.dir='{tmp}'"], record=None).start()
    s = None
    try:
        s = dp.connect(f"tcp/127.0.0.1:{port}")
        dp.wait_ready(s)
        _wait_recording(s, lambda r: True)
        while (get_json(s, "vsd/sim/status", timeout_s=1.0) or {}).get("timing", {}).get("cycles", 0) < 300:
            time.sleep(0.1)  # the controller has a history (limiter, startup blend, pose history) by then
        started = get_json(s, "vsd/sim/setpoint/record", '"late.mcap"')
        assert started["applied"], started
        rotated = _wait_recording(s, lambda r: r["file"] is not None and r["file"].endswith("late.1.mcap")
                                  and r["snapshots"] >= 2, timeout_s=60.0)["record"]["cycles"]
        _wait_recording(s, lambda r: r["cycles"] > rotated + 250)  # some cycles into the second file
    finally:
        if s is not None:
            s.close()
        rc = dp.terminate()
    assert rc == 0, dp.stderr()[-3000:]
    return tmp / "late.mcap", tmp / "late.1.mcap"


@pytest.mark.parametrize("which", [0, 1], ids=["started-by-setpoint", "rotated"])
def test_a_file_started_mid_run_replays_exactly_from_its_recorded_state(late_files, which):
    path = late_files[which]
    rec = open_recording(str(path))  # alone: no --follow, no earlier file
    res = replay(rec)
    assert res.state_restored_after is not None and res.state_restored_after > 100, res.notes
    assert res.starts_at_cycle == res.state_restored_after + 1
    assert res.measurements == "frames" and res.tracker == "dots"
    _t, recorded, replayed = res.arrays()
    assert len(res.cycles) > 100
    assert np.abs(replayed - recorded).max() <= 1e-9, (res.first_divergence, res.notes)
    assert res.first_divergence is None and res.first_measurement_divergence is None, res.notes
    # measurements re-made by the tracker from the file's frames (under load the recorder drops
    # frames, counted: then the recorded measurement stands in, as the notes say)
    assert res.frames_processed >= 1, res.notes
    assert max(abs(v) for row in res.recorded for v in row) > 1e-3  # it was moving: the state mattered


def test_without_the_recorded_state_the_same_file_does_not_reproduce(late_files, monkeypatch):
    """What the state is for: the same rotated file with the state ignored starts afresh and
    its first commands differ (the limiter starts at rest, the arm was moving)."""
    monkeypatch.setattr(snapshot, "TOPIC", "/nothing")
    res = replay(open_recording(str(late_files[1])))
    assert res.state_restored_after is None
    assert res.first_divergence is not None
    assert any("holds no controller state" in n for n in res.notes)


def test_a_snapshot_naming_another_module_is_refused():
    import pickle

    evil = pickle.dumps({"after_cycle": 1, "missing": [], "state": pickle.dumps({"x": print})})
    with pytest.raises(ValueError, match="not allowed"):
        snapshot.read(evil)


def test_snapshot_chunks_reassemble_and_a_lost_chunk_drops_the_snapshot():
    blob = bytes(range(256)) * 40 + b"tail"
    recs = snapshot.chunk_records(blob, 7, 123, 2080)
    assert len(recs) > 2 and all(len(r) % 8 == 0 and len(r) <= 2080 for r in recs)
    a = snapshot.Assembler()
    out = [a.add(r) for r in recs]
    assert out[:-1] == [None] * (len(recs) - 1) and out[-1] == (123, blob)
    b = snapshot.Assembler()
    assert all(b.add(r) is None for i, r in enumerate(recs) if i != 1)
