"""`vsd sim --record FILE.mcap`: an offline run on the channels of a `vsd run` recording."""

import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from vsd.record import schema as sc
from tests.test_sim_cases import run_cli


def read(path):
    """(metadata, {topic: [json dict]}, {topic: [decoded protobuf]}) read with the mcap reader."""
    js, pb = {}, {}
    with open(path, "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        meta = {m.name: dict(m.metadata) for m in r.iter_metadata()}
        for schema, ch, msg in r.iter_messages():
            if ch.message_encoding == "json":
                js.setdefault(ch.topic, []).append(json.loads(msg.data))
        f.seek(0)
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        protobuf_topics = [c.topic for c in r.get_summary().channels.values() if c.message_encoding == "protobuf"]
        for _s, ch, _m, dec in r.iter_decoded_messages(topics=protobuf_topics):
            pb.setdefault(ch.topic, []).append(dec)
    return meta, js, pb


def test_ideal_run_recorded(tmp_path, capsys):
    out, j = tmp_path / "s.mcap", tmp_path / "s.json"
    assert run_cli(["--law", "ibvs", "--case", "general", "--max-iterations", "30", "--json", str(j),
                    "--record", str(out)]) == 0
    doc = json.loads(j.read_text())
    meta, js, pb = read(out)
    assert meta["vsd"]["recorder"] == "vsd sim" and meta["vsd"]["law"] == "ibvs"
    assert meta["vsd"]["schema_version"] == str(sc.SCHEMA_VERSION)
    case = json.loads(meta["config"]["raw_json"])
    assert case["name"] == "general" and case["dt_s"] == doc["dt_s"]
    n = doc["iterations"]
    # the commands, at t = k dt
    cmds = js[sc.TOPIC_COMMAND]
    assert [c["values"] for c in cmds] == doc["command"]
    assert [c["t_s"] for c in cmds] == pytest.approx([k * doc["dt_s"] for k in range(n)])
    assert len(js[sc.TOPIC_STATE]) == n + 1
    assert [s["feature_error_px"] for s in js[sc.TOPIC_STATE]] == pytest.approx(doc["feature_error_px"])
    # the frame tree: the camera where the run put it
    tfs = pb[sc.TOPIC_TF]
    assert len(tfs) == n + 1
    last = {t.child_frame_id: t for t in tfs[-1].transforms}
    p = last[sc.FRAME_TOOL].translation
    assert [p.x, p.y, p.z] == pytest.approx(doc["camera_positions"][-1])
    assert set(last) == {sc.FRAME_TOOL, sc.FRAME_CAMERA, sc.FRAME_TARGET, sc.FRAME_GOAL}
    # ideal camera: a JPEG canvas per iteration with the measured and goal points
    assert len(pb[sc.TOPIC_IMAGE]) == n and pb[sc.TOPIC_IMAGE][0].format == "jpeg"
    ann = pb[sc.TOPIC_ANNOTATIONS]
    assert len(ann) == n and "ideal camera" in ann[0].texts[0].text
    meas = js[sc.TOPIC_MEASUREMENT]
    pts = [[p.x, p.y] for p in ann[5].points[-1].points]  # the tracked points come last
    assert np.allclose(pts, meas[5]["points_px"])
    assert len(pb[sc.TOPIC_CALIBRATION]) >= 1 and list(pb[sc.TOPIC_CALIBRATION][0].K)[0] == case["K"][0][0]
    events = js[sc.TOPIC_EVENTS]
    assert events[-1]["reason"] == doc["stop_reason"] and len(pb[sc.TOPIC_LOG]) == len(events)


def test_rendered_run_records_the_raw_frames_the_tracker_saw(tmp_path, capsys):
    out = tmp_path / "r.mcap"
    assert run_cli(["--law", "ibvs", "--case", "general", "--render", "--max-iterations", "6",
                    "--record", str(out), "--record-images", "raw"]) == 0
    meta, js, pb = read(out)
    frames = pb[sc.TOPIC_IMAGE_RAW]
    assert len(frames) == 6 and sc.TOPIC_IMAGE not in pb
    f0 = frames[0]
    img = np.frombuffer(f0.data, np.uint8).reshape(f0.height, f0.width)
    assert (f0.width, f0.height, f0.encoding) == (640, 480, "mono8")
    assert img.min() < 60 and img.max() > 180  # black dots on a white target
    # the tracked points are on the dots of that frame
    uv = np.array(js[sc.TOPIC_MEASUREMENT][0]["points_px"])
    for u, v in uv:
        assert img[int(round(v)), int(round(u))] < 100


def test_record_refusals(tmp_path, capsys):
    out = tmp_path / "x.mcap"
    assert run_cli(["--compare", "--case", "general", "--plot", str(tmp_path / "c.png"), "--record", str(out)]) == 2
    out.write_bytes(b"keep")
    assert run_cli(["--law", "ibvs", "--case", "general", "--record", str(out)]) == 2
    assert out.read_bytes() == b"keep"
    assert "exists" in capsys.readouterr().err


def test_replay_refuses_a_sim_recording(tmp_path, capsys):
    from vsd.cli.main import main

    out = tmp_path / "s.mcap"
    assert run_cli(["--law", "pbvs", "--case", "general", "--max-iterations", "5", "--record", str(out)]) == 0
    capsys.readouterr()
    assert main(["replay", str(out)]) == 2
    err = capsys.readouterr().err
    assert "vsd sim" in err and len(err.strip().splitlines()) == 1
