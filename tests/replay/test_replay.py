"""`vsd replay` on a committed recording (tests/replay/data, made by make_fixture.py: ~3 s of
`vsd run` on the simulated default with raw frames, a gain setpoint, a disable/enable, SIGTERM)."""

import json
import shutil

import numpy as np
import pytest
from mcap.reader import make_reader

from vsd.cli.main import main as vsd_main
from vsd.record import schema as sc
from vsd.replay.engine import ReplayOptions, replay
from vsd.replay.recording import open_recording
from tests.replay import FIXTURE


def recorded_cycles(path):
    """The /vsd/cycle records, read independently of vsd.replay."""
    with open(path, "rb") as f:
        return [json.loads(m.data) for _s, _c, m in make_reader(f).iter_messages(topics=[sc.TOPIC_CYCLE])]


@pytest.fixture(scope="module")
def cycles():
    return recorded_cycles(FIXTURE)


@pytest.fixture(scope="module")
def replayed():
    return replay(open_recording(str(FIXTURE)))


def run(argv, capsys):
    code = vsd_main(["replay", *argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_the_fixture_exercises_setpoints_requests_and_rest(cycles):
    """What makes the reproduction test meaningful: a mid-run gain setpoint, a disable and an
    enable, measurements coming and going, the rest after SIGTERM."""
    assert any(c["setpoints"] for c in cycles)
    reqs = [r for c in cycles for r in c["requests"]]
    assert "disable" in reqs and "enable" in reqs
    assert any(c["resting"] for c in cycles)
    assert sum(c["new_measurement"] for c in cycles) > 30
    assert {"servoing", "disabled"} <= {c["mode"] for c in cycles}
    assert max(abs(v) for c in cycles for v in c["command"]) > 0.01  # it moved


def test_replay_reproduces_every_recorded_command(replayed, cycles):
    res = replayed
    assert res.measurements == "frames" and res.tracker == "dots"
    assert res.frames_processed > 30 and res.frames_missing == 0
    assert res.cycles == [c["cycle"] for c in cycles]
    _t, rec, rep = res.arrays()
    assert np.array_equal(rec, np.array([c["command"] for c in cycles]))
    assert np.abs(rep - rec).max() <= 1e-9
    assert res.first_divergence is None and res.first_measurement_divergence is None
    assert res.reproduced
    assert res.replayed_mode == [c["mode"] for c in cycles]


def test_replay_on_the_recorded_measurements_reproduces_too():
    res = replay(open_recording(str(FIXTURE)), ReplayOptions(use_frames="never"))
    assert res.measurements == "recorded" and res.frames_processed == 0
    assert res.reproduced


def test_cli_reproduces_and_writes_json_plot_and_record(tmp_path, capsys, cycles):
    j, png, out = tmp_path / "r.json", tmp_path / "r.png", tmp_path / "r.mcap"
    code, stdout, err = run([str(FIXTURE), "--json", str(j), "--plot", str(png), "--record", str(out)], capsys)
    assert code == 0, err
    assert "reproduced every recorded command" in stdout
    doc = json.loads(j.read_text())
    assert doc["reproduced"] is True and doc["max_abs_command_difference"] <= 1e-9
    assert doc["first_divergence"] is None and doc["cycles"] == len(cycles)
    assert len(doc["replayed_command"]) == len(cycles) and len(doc["replayed_command"][0]) == 6
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with open(out, "rb") as f:
        r = make_reader(f)
        cmds = [json.loads(m.data) for _s, _c, m in r.iter_messages(topics=[sc.TOPIC_COMMAND])]
        remade = [json.loads(m.data) for _s, _c, m in r.iter_messages(topics=["/vsd/replay/measurement"])]
        n_ann = sum(1 for _ in r.iter_messages(topics=["/vsd/replay/annotations"]))
        meta = {m.name: m.metadata for m in r.iter_metadata()}
    assert [c["cycle"] for c in cmds] == doc["cycle"]
    assert np.allclose([c["values"] for c in cmds], doc["replayed_command"], atol=0, rtol=0)
    assert meta["vsd"]["replay_of"].endswith(FIXTURE.name)
    # the re-made measurements: one per frame the tracker ran on, equal to the recorded ones
    assert len(remade) == n_ann == doc["frames_processed"]
    recorded = {c["measurement"]["seq"]: c["measurement"] for c in cycles if c["new_measurement"]}
    for m in remade:
        if m["valid"]:
            assert np.abs(np.array(m["points_px"]) - recorded[m["seq"]]["points_px"]).max() <= 1e-9


def test_a_changed_gain_changes_the_commands(tmp_path, capsys, replayed):
    j = tmp_path / "g.json"
    code, stdout, err = run([str(FIXTURE), "--gain", "3.0", "--json", str(j)], capsys)
    assert code == 0, err  # an override: what would have been commanded, not a failure
    doc = json.loads(j.read_text())
    assert doc["gain"] == 3.0 and doc["overrides"] == {"control": {"gain": 3.0}}
    assert doc["reproduced"] is False and doc["first_divergence"] is not None
    rec = np.array(doc["recorded_command"])
    rep = np.array(doc["replayed_command"])
    assert doc["max_abs_command_difference"] > 1e-3
    # the first cycles are the limiter's ramp from rest, the same whatever the gain; then a
    # doubled gain commands more, in the direction of the recorded command
    k = doc["cycle"].index(doc["first_divergence"]["cycle"])
    assert k > 0 and np.abs(rep[:k] - rec[:k]).max() <= 1e-9
    assert "with control.gain=3.0" in stdout
    _t, rec0, rep0 = replayed.arrays()
    assert np.abs(rep - rep0).max() > 1e-3


def test_another_law_changes_the_commands(capsys, tmp_path):
    j = tmp_path / "l.json"
    code, _out, err = run([str(FIXTURE), "--law", "pbvs", "--measurements", "recorded", "--json", str(j)], capsys)
    assert code == 0, err
    doc = json.loads(j.read_text())
    assert doc["law"] == "pbvs" and doc["max_abs_command_difference"] > 1e-3


class _Edited:
    """A Recording whose cycle records pass through ``edit(index, record)``."""

    def __init__(self, rec, edit):
        self._rec, self._edit = rec, edit

    def __getattr__(self, name):
        return getattr(self._rec, name)

    def cycles(self):
        for k, c in enumerate(self._rec.cycles()):
            yield self._edit(k, c)


def test_a_command_that_does_not_reproduce_is_the_first_divergence(cycles):
    k0 = next(k for k, c in enumerate(cycles) if c["mode"] == "servoing" and abs(c["command"][2]) > 1e-3) + 40

    def edit(k, c):
        if k >= k0:
            c["command"][2] += 1e-6
        return c

    res = replay(_Edited(open_recording(str(FIXTURE)), edit), ReplayOptions(use_frames="never", max_cycles=k0 + 20))
    d = res.first_divergence
    assert d is not None and d.cycle == cycles[k0]["cycle"] and d.field == "command[2]"
    assert d.recorded == cycles[k0]["command"][2] + 1e-6
    assert abs(d.replayed - cycles[k0]["command"][2]) <= 1e-9
    assert not res.reproduced


def test_a_remade_measurement_that_differs_is_reported(cycles):
    k0 = next(k for k, c in enumerate(cycles) if c["new_measurement"] and k > 200)

    def edit(k, c):
        if k == k0:
            c["measurement"]["points_px"][1][0] += 0.01
        return c

    res = replay(_Edited(open_recording(str(FIXTURE)), edit), ReplayOptions(max_cycles=k0 + 200))
    d = res.first_measurement_divergence
    assert d is not None and d.cycle == cycles[k0]["cycle"] and d.field == "measurement.points_px[1][0]"
    # the tracker's own measurement drove the step: the commands still reproduce
    assert res.first_divergence is None and not res.reproduced


@pytest.mark.parametrize("cut", [0.6])
def test_a_truncated_file_is_exit_2_with_one_line(tmp_path, capsys, cut):
    data = FIXTURE.read_bytes()
    p = tmp_path / "cut.mcap"
    p.write_bytes(data[:int(len(data) * cut)])
    code, _out, err = run([str(p)], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "truncated" in err
    # the readable part still replays on request, and reproduces
    code, out, err = run([str(p), "--allow-truncated"], capsys)
    assert code == 0, err
    assert "reproduced every recorded command" in out


def test_a_corrupted_file_is_exit_2_with_one_line(tmp_path, capsys):
    data = bytearray(FIXTURE.read_bytes())
    mid = len(data) // 3
    data[mid:mid + 4000] = bytes(b ^ 0x5A for b in data[mid:mid + 4000])
    p = tmp_path / "bad.mcap"
    p.write_bytes(bytes(data))
    code, _out, err = run([str(p)], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and str(p) in err


@pytest.mark.parametrize("content, words", [(b"not an mcap file\n", "not an MCAP file"), (b"", "not an MCAP file")])
def test_not_an_mcap_file_is_exit_2(tmp_path, capsys, content, words):
    p = tmp_path / "x.mcap"
    p.write_bytes(content)
    code, _out, err = run([str(p)], capsys)
    assert code == 2 and words in err and len(err.strip().splitlines()) == 1


def test_missing_file_and_unknown_key_are_exit_2(tmp_path, capsys):
    code, _out, err = run([str(tmp_path / "none.mcap")], capsys)
    assert code == 2 and "no such file" in err
    code, _out, err = run([str(FIXTURE), "--set", "control.nope=1"], capsys)
    assert code == 2 and "control.nope" in err and len(err.strip().splitlines()) == 1
    code, _out, err = run([str(FIXTURE), "--set", "control.law=\"nope\""], capsys)
    assert code == 2 and "control.law" in err


def test_replay_refuses_to_overwrite_the_recording(tmp_path, capsys):
    p = tmp_path / "copy.mcap"
    shutil.copy(FIXTURE, p)
    code, _out, err = run([str(p), "--record", str(p)], capsys)
    assert code == 2 and "overwrite" in err
    assert p.read_bytes() == FIXTURE.read_bytes()


def test_a_joint_velocity_recording_replays_with_the_drivers_jacobian(capsys, tmp_path):
    """The emulated Dynamixel pan-tilt unit (make_fixture.py --ptu): the step needs the robot's
    Jacobian each cycle; the replay builds the driver from the recorded config, never opens it."""
    import os

    from tests.replay import PTU_FIXTURE

    rec = open_recording(str(PTU_FIXTURE))
    port = rec.config_raw["robot"]["options"]["port"]
    res = replay(rec)
    assert res.command_space == "joint_velocity" and res.law == "ptu"
    _t, recd, rep = res.arrays()
    assert recd.shape[1] == 2 and np.abs(recd).max() > 1e-3
    assert res.reproduced and np.abs(rep - recd).max() <= 1e-9
    assert not os.path.exists(port)  # no emulator, no port opened
    code, _out, err = run([str(PTU_FIXTURE), "--gain", "2.0", "--json", str(tmp_path / "p.json")], capsys)
    assert code == 0, err
    assert json.loads((tmp_path / "p.json").read_text())["max_abs_command_difference"] > 1e-3


def test_resting_set_by_the_shutdown_after_the_record_read_it_is_inferred(cycles):
    """Daemon.shutdown() sets the controller's resting flag from another thread: the record of
    the first resting cycle can say resting=False while its step saw True (mode 'stopped')."""
    k0 = next(k for k, c in enumerate(cycles) if c["resting"])
    assert cycles[k0]["mode"] == "stopped" and "stop" not in cycles[k0]["requests"]

    def edit(k, c):
        if k == k0:
            c["resting"] = False
        return c

    res = replay(_Edited(open_recording(str(FIXTURE)), edit), ReplayOptions(use_frames="never"))
    assert res.reproduced and res.resting_inferred_at == cycles[k0]["cycle"]
    assert any("resting" in n for n in res.notes)


def _split(src, first, second, at_fraction=0.5):
    """Write ``src`` as two files the way the recorder rotates (each with the metadata, the
    schemas and channels it uses), split at the log time of the cycle ``at_fraction`` through."""
    from mcap.writer import Writer

    with open(src, "rb") as f:
        r = make_reader(f)
        meta = [(m.name, dict(m.metadata)) for m in r.iter_metadata()]
        msgs = list(r.iter_messages())
    cyc_times = [m.log_time for _s, c, m in msgs if c.topic == sc.TOPIC_CYCLE]
    t_split = cyc_times[int(len(cyc_times) * at_fraction)]
    for path, part in ((first, [x for x in msgs if x[2].log_time < t_split]),
                       (second, [x for x in msgs if x[2].log_time >= t_split])):
        with open(path, "wb") as f:
            w = Writer(f)
            w.start()
            for name, md in meta:
                w.add_metadata(name, md)
            schemas, channels = {}, {}
            for schema, ch, msg in part:
                if ch.id not in channels:
                    sid = 0
                    if schema is not None:
                        if schema.id not in schemas:
                            schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
                        sid = schemas[schema.id]
                    channels[ch.id] = w.register_channel(ch.topic, ch.message_encoding, sid, ch.metadata)
                w.add_message(channels[ch.id], msg.log_time, msg.data, msg.publish_time)
            w.finish()


def test_follow_replays_a_rotated_recording_across_its_files(tmp_path, capsys, cycles):
    first, second = tmp_path / "run.mcap", tmp_path / "run.1.mcap"
    _split(FIXTURE, first, second)
    res = replay(open_recording(str(first), follow=True))
    assert res.files == [str(first), str(second)]
    assert res.cycles == [c["cycle"] for c in cycles] and res.reproduced
    # the second file alone starts mid-run: said, and its first commands do not reproduce
    code, out, _err = run([str(second)], capsys)
    assert code == 1 and "starts at cycle" in out and "first command divergence" in out
    # without --follow the first file alone replays its own cycles exactly
    alone = replay(open_recording(str(first)))
    assert alone.reproduced and len(alone.cycles) < len(cycles)


def test_the_replay_plot_draws_recorded_and_replayed_per_axis(replayed):
    from vsd.replay.plot import replay_figure
    from vsd.sim.plot import _pyplot

    fig = replay_figure(replayed)
    try:
        axes = fig.axes
        assert len(axes) == 7  # six twist axes + the difference
        t, rec, rep = replayed.arrays()
        for i, ax in enumerate(axes[:6]):
            assert ax.get_ylabel() == ("vx [m/s]", "vy [m/s]", "vz [m/s]", "wx [rad/s]", "wy [rad/s]", "wz [rad/s]")[i]
            assert ax.get_xlabel() == "time since the first cycle [s]"
            recorded, replayed_line = ax.lines[0], ax.lines[1]
            assert np.array_equal(recorded.get_ydata(), rec[:, i]) and np.array_equal(replayed_line.get_ydata(), rep[:, i])
            assert recorded.get_xdata()[-1] == pytest.approx(t[-1] - t[0])
        assert axes[6].get_yscale() == "log" and "reproduced" in fig.texts[0].get_text()
    finally:
        _pyplot().close(fig)


def test_frames_asked_for_without_raw_frames_is_exit_2(capsys):
    from tests.replay import PTU_FIXTURE  # recorded with images = "none"

    code, _out, err = run([str(PTU_FIXTURE), "--measurements", "frames"], capsys)
    assert code == 2 and "no raw frames" in err and len(err.strip().splitlines()) == 1


def test_a_zenoh_config_file_of_the_recording_machine_is_not_needed(cycles):
    """A daemon run with zenoh.config_file (TLS...) records that path; replaying elsewhere must
    not need the file."""
    rec = open_recording(str(FIXTURE))
    rec.config_raw = dict(rec.config_raw, zenoh=dict(rec.config_raw["zenoh"], config_file="/nonexistent/zenoh.json5"))
    res = replay(rec, ReplayOptions(use_frames="never", max_cycles=50))
    assert res.reproduced and len(res.cycles) == 50
