"""``vsd run --record`` on the simulated default, read back with the independent ``mcap`` reader
(issue 12): every channel, counts consistent with the run, per-cycle commands equal to the
state's, setpoints (applied and rejected) and the record start/stop setpoint, SIGTERM -> a
clean file, SIGKILL -> readable up to the last flush, rotation -> files readable alone."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from tests.ops.daemon_proc import TEST_OVERRIDES, DaemonProcess, free_port, get_json
from tests.record.mcap_read import read_all, read_truncated

pytestmark = [pytest.mark.timeout(180), pytest.mark.slow]

FOXGLOVE_TOPICS = {"/camera/image", "/camera/calibration", "/camera/annotations", "/tf", "/vsd/log"}
VSD_TOPICS = {"/vsd/state", "/vsd/command", "/vsd/timing", "/vsd/measurement", "/vsd/setpoints",
              "/vsd/events", "/vsd/cycle", "/vsd/recorder"}


class RecordingDaemon(DaemonProcess):
    def __init__(self, workdir, overrides, record: str | None, duration_s: float = 90.0, view: str | None = None):
        super().__init__(workdir, overrides, duration_s=duration_s)
        self.record, self.view = record, view

    def argv(self) -> list[str]:
        argv = super().argv()
        if self.record:
            argv += ["--record", self.record]
        if self.view is not None:
            argv += ["--view", self.view]
        argv += ["--summary-json", str(self.workdir / "summary.json")]
        return argv

    def summary(self) -> dict:
        return json.loads((self.workdir / "summary.json").read_text())


def _wait_recording(session, pred, timeout_s=40.0) -> dict:
    deadline = time.monotonic() + timeout_s
    st = None
    while time.monotonic() < deadline:
        st = get_json(session, "vsd/sim/status", timeout_s=0.5)
        if st is not None and "record" in st and pred(st["record"]):
            return st
        time.sleep(0.1)
    raise AssertionError(f"recorder state not reached: {st and st.get('record')}")


def test_record_sigterm_setpoints_and_read_back(tmp_path):
    port = free_port()
    first = tmp_path / "run.mcap"
    dp = RecordingDaemon(tmp_path, [f"zenoh.listen=['tcp/127.0.0.1:{port}']"], str(first)).start()
    s = None
    try:
        s = dp.connect(f"tcp/127.0.0.1:{port}")
        dp.wait_ready(s)
        _wait_recording(s, lambda r: r["cycles"] > 500 and r["frames"] > 5)
        ok = get_json(s, "vsd/sim/setpoint/gain", "1.2")
        bad = get_json(s, "vsd/sim/setpoint/gain", "-3")
        assert ok["applied"] and not bad["applied"]
        again = get_json(s, "vsd/sim/setpoint/record", "start")
        assert not again["applied"] and "already recording" in again["reason"], again
        path_like = get_json(s, "vsd/sim/setpoint/record", '"../x.mcap"')
        assert not path_like["applied"] and "bare file name" in path_like["reason"], path_like
        stop = get_json(s, "vsd/sim/setpoint/record", "stop")
        assert stop["applied"], stop
        not_rec = get_json(s, "vsd/sim/setpoint/record", "stop")
        assert not not_rec["applied"] and "not recording" in not_rec["reason"]
        second = get_json(s, "vsd/sim/setpoint/record", "second.mcap")
        assert second["applied"] and second["value"].endswith("second.mcap"), second
        _wait_recording(s, lambda r: r["recording"] and r["file"].endswith("second.mcap"))
        time.sleep(1.5)
    finally:
        if s is not None:
            s.close()
        rc = dp.terminate()  # SIGTERM: the file is closed cleanly
    assert rc == 0, dp.stderr()[-3000:]

    msgs, md, summary = read_all(first)
    assert summary is not None and summary.statistics is not None  # footer + summary: a clean close
    assert (FOXGLOVE_TOPICS | VSD_TOPICS) <= set(msgs), sorted(msgs)
    vsd_md = md["vsd"]
    assert vsd_md["command_space"] == "twist" and int(vsd_md["n_axes"]) == 6 and vsd_md["file_index"] == "0"
    assert json.loads(md["config"]["raw_json"])["name"] == "sim"

    cycles = [d for _, d in msgs["/vsd/cycle"]]
    numbers = [c["cycle"] for c in cycles]
    assert numbers == sorted(numbers) and len(set(numbers)) == len(numbers)
    # every cycle is there (none dropped) or the gaps are what the producer counted as dropped
    counted = max(d["cycles_dropped"] for _, d in msgs["/vsd/recorder"])
    assert (numbers[-1] - numbers[0] + 1) - len(numbers) <= counted + 0
    by_cycle = {c["cycle"]: c for c in cycles}
    states = [d for _, d in msgs["/vsd/state"] if d["cycle"] in by_cycle]
    assert len(states) > 20
    for st in states:  # the state's command is the cycle's command, exactly
        assert st["command"] == by_cycle[st["cycle"]]["command"], st["cycle"]
    assert len(msgs["/vsd/command"]) == len(cycles)
    assert [d["values"] for _, d in msgs["/vsd/command"]] == [c["command"] for c in cycles]
    stepped = [c for c in cycles if c["stepped"]]
    assert stepped and all(c["state"] is not None for c in stepped)
    with_meas = [c for c in stepped if c["measurement"] is not None]
    assert with_meas and all(c["measurement"]["capture_s"] <= c["measurement"]["done_s"] for c in with_meas)
    meas_seqs = [d["seq"] for _, d in msgs["/vsd/measurement"]]
    assert meas_seqs == sorted(set(meas_seqs))
    assert set(meas_seqs) == {c["measurement"]["seq"] for c in cycles if c["new_measurement"]}

    sp = [d for _, d in msgs["/vsd/setpoints"]]
    gains = [d for d in sp if d["key"] == "gain"]
    assert [g["applied"] for g in gains] == [True, False] and gains[1]["reply"]["reason"]
    # the two refused record setpoints; the stop's reply comes after its file is closed
    assert [d["applied"] for d in sp if d["key"] == "record"] == [False, False]

    n_img = len(msgs["/camera/image"])
    assert n_img > 5 and len(msgs["/camera/annotations"]) == n_img
    img = msgs["/camera/image"][0][1]
    assert img.format == "jpeg" and img.data[:2] == b"\xff\xd8" and img.frame_id == "camera"
    cal = msgs["/camera/calibration"][0][1]
    assert (cal.width, cal.height) == (640, 480) and abs(cal.K[0] - 600.0) < 1e-9
    tf = msgs["/tf"][-1][1]
    pairs = {(t.parent_frame_id, t.child_frame_id) for t in tf.transforms}
    assert {("base", "tool"), ("tool", "camera")} <= pairs
    assert any(("camera", "target") in {(t.parent_frame_id, t.child_frame_id) for t in m.transforms}
               for _, m in msgs["/tf"])
    assert any(ev.get("event") == "mode" for _, ev in msgs["/vsd/events"])
    assert len(msgs["/vsd/log"]) == len(msgs["/vsd/events"])

    msgs2, md2, summary2 = read_all(tmp_path / "second.mcap")  # started by the setpoint, closed by SIGTERM
    assert summary2 is not None and md2["vsd"]["file_index"] == "0"
    assert len(msgs2["/vsd/cycle"]) > 100 and "/camera/calibration" in msgs2
    assert msgs2["/vsd/cycle"][0][1]["cycle"] > numbers[-1]
    started = [d for _, d in msgs2["/vsd/setpoints"] if d["key"] == "record"]
    assert started and started[0]["applied"] and started[0]["reply"]["value"].endswith("second.mcap")


def test_sigkilled_recorder_file_is_readable_up_to_the_last_seconds(tmp_path):
    port = free_port()
    path = tmp_path / "killed.mcap"
    dp = RecordingDaemon(tmp_path, [f"zenoh.listen=['tcp/127.0.0.1:{port}']"],  # default flush_s (0.5 s)
                         str(path)).start()
    s = None
    try:
        s = dp.connect(f"tcp/127.0.0.1:{port}")
        dp.wait_ready(s)
        st = _wait_recording(s, lambda r: r["cycles"] > 1500)
        bus_pid = st["bus"]["pid"]
        kill_ns = time.time_ns()
        os.kill(bus_pid, signal.SIGKILL)  # the recorder dies with no chance to close the file
        os.kill(dp.proc.pid, signal.SIGKILL)
        dp.proc.wait(10)
    finally:
        if s is not None:
            s.close()
        dp.terminate()
    got = read_truncated(path)
    topics = {t for t, _ in got}
    assert {"/vsd/cycle", "/camera/image"} <= topics
    last_cycle_ns = max(t for topic, t in got if topic == "/vsd/cycle")
    lost_s = (kill_ns - last_cycle_ns) * 1e-9
    assert lost_s <= 2.0, f"the last {lost_s:.2f} s before the kill are lost"


def test_rotation_by_time_gives_files_each_readable_alone(tmp_path):
    port = free_port()
    path = tmp_path / "rot.mcap"
    dp = RecordingDaemon(tmp_path, [f"zenoh.listen=['tcp/127.0.0.1:{port}']", "record.rotate_s=1.0",
                                    "record.images='raw'"], str(path)).start()
    s = None
    try:
        s = dp.connect(f"tcp/127.0.0.1:{port}")
        dp.wait_ready(s)
        # cycle records in at least two files (a starved control loop may take a while)
        first = _wait_recording(s, lambda r: r["cycles"] > 200)["record"]["file"]
        _wait_recording(s, lambda r: r["cycles"] > 400 and r["file"] != first, timeout_s=60.0)
    finally:
        if s is not None:
            s.close()
        rc = dp.terminate()
    assert rc == 0, dp.stderr()[-3000:]
    files = sorted(tmp_path.glob("rot*.mcap"), key=lambda p: (len(p.name), p.name))
    # two at least: the one the first 200 cycles went to and a later one (on a loaded machine the
    # start-up can fill a first file with frames only, then there are three)
    assert len(files) >= 2, files
    assert files[0] == path and files[1].name == "rot.1.mcap"
    total = with_cycles = 0
    last = -1
    for k, f in enumerate(files):
        msgs, md, summary = read_all(f)
        assert summary is not None, f
        assert md["vsd"]["file_index"] == str(k) and "raw_json" in md["config"]
        cyc = [d["cycle"] for _, d in msgs.get("/vsd/cycle", [])]  # none before the control loop starts
        if cyc:
            assert cyc[0] > last  # the files follow each other
            last = cyc[-1]
            with_cycles += 1
        total += len(cyc)
        if "/camera/image_raw" in msgs:  # raw frames: lossless, the calibration in every file with frames
            raw = msgs["/camera/image_raw"][0][1]
            assert raw.encoding in ("mono8", "bgr8") and len(raw.data) == raw.step * raw.height
            assert "/camera/calibration" in msgs
    assert with_cycles >= 2
    assert "/camera/image" not in read_all(files[-1])[0]  # images = raw: no JPEG channel
    rec = dp.summary()["recording"]
    # every cycle the control thread sent reached a file (the recorder drains the ring at close)
    assert total == rec["cycles_sent"], (total, rec)
    assert rec["cycles_sent"] + rec["cycles_dropped"] == dp.summary()["cycles"]


@pytest.mark.parametrize("args,words", [
    (["--record", "out.txt"], "--record"),
    (["--view", "127.0.0.1:99999"], "--view"),
    (["--view", "a:b:c"], "view.host"),
    (["--set", "record.images='png'"], "record.images"),
    (["--set", "record.rotate_mb=0.01"], "record.rotate_mb"),
    (["--set", "view.image_scale=2.0"], "view.image_scale"),
    (["--set", "record.compression='bz2'"], "record.compression"),
    (["--set", "record.enabled=true"], "record.path"),
    (["--record", "/nonexistent-dir/x.mcap"], "record.path"),
    (["--record", "x.mcap", "--set", "telemetry.enabled=false"], "telemetry.enabled"),
])
def test_bad_record_and_view_values_exit_2_with_one_line(tmp_path, args, words):
    r = subprocess.run([sys.executable, "-m", "vsd.cli.main", "run", "--duration", "1",
                        *sum((["--set", o] for o in TEST_OVERRIDES), []), *args],
                       capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and words in lines[0], r.stderr


def test_an_existing_record_file_is_never_overwritten(tmp_path):
    (tmp_path / "x.mcap").write_bytes(b"keep")
    r = subprocess.run([sys.executable, "-m", "vsd.cli.main", "run", "--duration", "1", "--record", "x.mcap"],
                       capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert r.returncode == 2 and "exists" in r.stderr
    assert (tmp_path / "x.mcap").read_bytes() == b"keep"


def test_sigterm_to_the_whole_service_still_closes_the_file(tmp_path):
    """systemd's stop sends SIGTERM to every process of the service at once: the bus process
    keeps recording until the daemon stops it in order, so the file still ends cleanly."""
    port = free_port()
    path = tmp_path / "group.mcap"
    dp = RecordingDaemon(tmp_path, [f"zenoh.listen=['tcp/127.0.0.1:{port}']"], str(path))
    out, err = open(dp.stdout_path, "wb"), open(dp.stderr_path, "wb")
    dp.proc = subprocess.Popen(dp.argv(), stdout=out, stderr=err, stdin=subprocess.DEVNULL, cwd=tmp_path,
                               start_new_session=True)
    dp._out, dp._err = out, err
    s = None
    try:
        s = dp.connect(f"tcp/127.0.0.1:{port}")
        dp.wait_ready(s)
        _wait_recording(s, lambda r: r["cycles"] > 500)
        os.killpg(dp.proc.pid, signal.SIGTERM)
        dp.proc.wait(60)
    finally:
        if s is not None:
            s.close()
        dp.terminate()
    msgs, md, summary = read_all(path)
    assert summary is not None and summary.statistics.message_count > 0
    assert len(msgs["/vsd/cycle"]) > 500
