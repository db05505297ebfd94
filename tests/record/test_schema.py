"""The recording's building blocks without a daemon: the per-cycle record through its ring,
frames through theirs, the record setpoint's parsing, --view parsing, size rotation."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vsd.config import RecordConfig, load_config
from vsd.errors import ConfigError
from vsd.interfaces import RobotState
from vsd.record import schema as sc
from vsd.record.cycle_writer import CycleWriter
from vsd.record.frames import FrameOffer, decode_frame, frame_record_bytes
from vsd.record.switch import ShmSwitch
from vsd.runtime.channels import ShmRing
from vsd.runtime.records import CMD_GAIN, CMD_GOAL, encode_command
from vsd.telemetry.record_setpoint import parse_record
from vsd.telemetry.setpoints import Rejected, decode_payload
from vsd.vision.measurement import Measurement, encode, record_size


@pytest.fixture
def shm():
    made = []

    def make(obj):
        made.append(obj)
        return obj

    yield make
    for o in made:
        o.close()


def _layout():
    return sc.CycleLayout(n_axes=6, n_joints=6, n_points=4, meas_n=record_size(4), setpoint_n=9)


def test_a_cycle_goes_through_the_ring_with_every_input_exact(shm):
    lay = _layout()
    ring = shm(ShmRing(8, lay.nbytes))
    on = shm(ShmSwitch())
    on.set(True)
    t0_ns = 123_456_789_000
    w = CycleWriter(lay, ring, on, t0_ns)
    rng = np.random.default_rng(1)
    b_T_e = np.eye(4)
    b_T_e[:3, 3] = rng.normal(size=3)
    state = RobotState(stamp_ns=t0_ns + 1_234_567_891, q=rng.normal(size=6), dq=rng.normal(size=6),
                       b_T_e=b_T_e, v_b=rng.normal(size=6), mode="running")
    m = Measurement(valid=True, seq=17, capture_s=1.0 / 3.0, done_s=0.4, points_px=rng.normal(size=(4, 2)) * 100,
                    Z=rng.uniform(0.3, 0.6, 4), c_T_o=b_T_e.copy(), quality=0.9, processing_s=0.01, frames=20,
                    frames_dropped=2, frames_processed=18, iterations=3)
    mrec = encode(m, 4)
    time_source = w.wrap_time_source(lambda: 1.2345678901234567)
    gain = encode_command(CMD_GAIN, 0.7)
    goal = encode_command(CMD_GOAL, rng.normal(size=(4, 2)))
    cmd = rng.normal(size=6)
    goal_px = rng.normal(size=(4, 2))

    w.begin(1.2222222222222223, resting=False)
    w.request("stop")
    w.request("enable")
    w.state(state)
    w.setpoint(gain)
    w.setpoint(goal)
    w.measurement(mrec, new=True)
    assert time_source() == 1.2345678901234567
    w.stepped(cmd)
    w.took_effect(1.25)
    w.end(42, "servoing", 12_345, 67_890, 3, np.zeros(6), goal_px)

    d = lay.decode(np.frombuffer(ring.pop(), dtype=np.float64))
    d = json.loads(json.dumps(d))  # the recorder's JSON keeps every float exactly
    assert d["cycle"] == 42 and d["now_s"] == 1.2222222222222223 and d["mode"] == "servoing"
    assert d["command_time_s"] == 1.2345678901234567 and d["took_effect_s"] == 1.25
    assert d["stepped"] and d["wrote"] and d["new_measurement"] and not d["backoff"] and not d["hw_error"]
    assert d["requests"] == ["stop", "enable"]
    assert [np.asarray(s).tobytes() for s in d["setpoints"]] == [gain, goal]  # exact records, exact length
    assert d["command"] == cmd.tolist() and d["goal_px"] == goal_px.tolist()
    assert d["lateness_us"] == 12.345 and d["missed"] == 3
    back = sc.state_from_dict(d["state"], t0_ns)
    assert back.stamp_ns == state.stamp_ns and back.mode == "running"
    for k in ("q", "dq", "b_T_e", "v_b"):
        np.testing.assert_array_equal(getattr(back, k), getattr(state, k))
    mb = sc.measurement_from_dict(d["measurement"])
    assert np.array_equal(encode(mb, 4), mrec)  # the exact measurement the step read


def test_nothing_is_written_while_no_consumer_wants_it_and_a_full_ring_drops_and_counts(shm):
    lay = _layout()
    ring = shm(ShmRing(2, lay.nbytes))
    on = shm(ShmSwitch())
    w = CycleWriter(lay, ring, on, 0)
    for k in range(3):
        w.begin(k, False)
        w.end(k, "disabled", 0, 0, 0, np.zeros(6), np.zeros((4, 2)))
    assert len(ring) == 0 and ring.dropped == 0
    on.set(True)
    for k in range(5):
        w.begin(k, False)
        w.end(k, "disabled", 0, 0, 0, np.zeros(6), np.zeros((4, 2)))
    assert len(ring) == 2 and ring.dropped == 3 and w.written == 2
    d = lay.decode(np.frombuffer(ring.pop(), dtype=np.float64))
    assert d["state"] is None and d["measurement"] is None and not d["stepped"]


class _Ctl:
    """A controller-like object: its attributes are what a snapshot carries."""

    def __init__(self):
        self.gain = 1.5
        self.history = np.arange(3000.0)  # > one ring record: several chunks


def test_a_snapshot_request_puts_the_state_after_the_cycle_and_waits_for_room(shm, monkeypatch):
    from vsd.record import snapshot

    lay = _layout()
    ring = shm(ShmRing(64, lay.nbytes))
    on = shm(ShmSwitch())
    on.set(True)
    w = CycleWriter(lay, ring, on, 0)
    w.controller = _Ctl()
    captures = []
    real = snapshot.capture
    monkeypatch.setattr(snapshot, "capture", lambda c, k: captures.append(k) or real(c, k))
    w.begin(0, False)
    w.end(0, "disabled", 0, 0, 0, np.zeros(6), np.zeros((4, 2)))
    assert len(ring) == 1 and not captures  # nothing asked
    on.request_snapshot()
    w._snapshot_records = 70  # more than the ring has room for: nothing is even pickled
    for k in (1, 2):
        w.begin(k, False)
        w.end(k, "disabled", 0, 0, 0, np.zeros(6), np.zeros((4, 2)))
    assert not captures and len(ring) == 3
    w._snapshot_records = 4
    w.begin(3, False)
    w.end(3, "disabled", 0, 0, 0, np.zeros(6), np.zeros((4, 2)))
    assert captures == [3] and w.snapshots == 1
    recs = [np.frombuffer(ring.pop(), dtype=np.float64) for _ in range(len(ring))]
    assert [r[0] for r in recs[:4]] == [0, 1, 2, 3]  # the cycle records, then the chunks
    a = snapshot.Assembler()
    done = [a.add(r.tobytes()) for r in recs[4:]]
    after, blob = done[-1]
    snap = snapshot.read(blob)
    assert after == 3 and snap["after_cycle"] == 3 and snap["state"]["gain"] == 1.5
    assert np.array_equal(snap["state"]["history"], np.arange(3000.0))
    w.begin(4, False)  # answered: no second snapshot
    w.end(4, "disabled", 0, 0, 0, np.zeros(6), np.zeros((4, 2)))
    assert captures == [3] and len(ring) == 1


def test_frames_through_their_ring(shm):
    n = record_size(4)
    ring = shm(ShmRing(2, frame_record_bytes(64, 48, n)))
    on = shm(ShmSwitch())
    offer = FrameOffer(ring, on)
    img = (np.arange(64 * 48 * 3) % 251).astype(np.uint8).reshape(48, 64, 3)
    meas = np.arange(n, dtype=float)
    assert not offer.offer(img, 5, 0.5, meas)  # not wanted: not sent, not counted as dropped
    on.set(True)
    assert offer.offer(img, 5, 0.5, meas) and offer.offer(img[:, :, 0], 6, 0.6, meas)
    assert not offer.offer(img, 7, 0.7, meas) and ring.dropped == 1  # full: dropped, counted
    f = decode_frame(ring.pop())
    assert (f.seq, f.capture_s) == (5, 0.5) and np.array_equal(f.image, img) and np.array_equal(f.meas, meas)
    g = decode_frame(ring.pop())
    assert g.image.shape == (48, 64) and np.array_equal(g.image, img[:, :, 0])


def test_a_view_alone_gets_only_the_frames_it_shows(shm):
    n = record_size(4)
    ring = shm(ShmRing(64, frame_record_bytes(8, 8, n)))
    on = shm(ShmSwitch())
    on.set(True, frame_interval_s=0.1)
    offer = FrameOffer(ring, on)
    img = np.zeros((8, 8), np.uint8)
    sent = [offer.offer(img, k, k / 30.0, np.zeros(n)) for k in range(30)]  # 1 s at 30 fps
    assert sum(sent) == 10 and ring.dropped == 0  # 10 Hz: skipped, not dropped
    on.set(True)  # a recorder: every frame
    assert all(offer.offer(img, k, 1.0 + k / 30.0, np.zeros(n)) for k in range(30))


@pytest.mark.parametrize("payload,expected", [
    (b"start", ("start", None)), (b"stop", ("stop", None)), (b"run-1.mcap", ("start", "run-1.mcap")),
    (b'"night_run.mcap"', ("start", "night_run.mcap")),
])
def test_record_setpoint_payloads(payload, expected):
    assert parse_record(decode_payload(payload)) == expected


@pytest.mark.parametrize("payload,words", [
    (b"", "needs start"), (b"true", "takes start"), (b'"../etc.mcap"', "bare file name"),
    (b'"/tmp/x.mcap"', "bare file name"), (b"1.5", "takes start"), (b'"x.txt"', "takes start"),
])
def test_record_setpoint_rejections_say_why(payload, words):
    with pytest.raises(Rejected, match=words):
        parse_record(decode_payload(payload))


def test_view_defaults_to_loopback_and_other_addresses_only_when_given():
    from vsd.cli.run import parse_view

    cfg = load_config(None, {"view": parse_view("")})
    assert cfg.view.enabled and (cfg.view.host, cfg.view.port) == ("127.0.0.1", 8765)
    assert parse_view(":9000") == {"enabled": True, "port": 9000}
    assert parse_view("0.0.0.0:9001") == {"enabled": True, "host": "0.0.0.0", "port": 9001}
    assert parse_view("[::1]:9002") == {"enabled": True, "host": "::1", "port": 9002}
    for bad in ("host:0", "127.0.0.1:x", "[::1"):
        with pytest.raises(ConfigError):
            parse_view(bad)


def test_size_rotation_gives_files_each_readable_alone(tmp_path):
    from tests.record.mcap_read import read_all
    from vsd.record.recorder import Recorder

    rcfg = RecordConfig(enabled=True, path=str(tmp_path / "s.mcap"), rotate_mb=0.1, flush_s=0.05, chunk_kb=16)
    rec = Recorder(rcfg, {"vsd": {"schema_version": "1"}, "config": {"raw_json": "{}"}})
    rec.start(rcfg.path)
    payload = {"x": list(range(200))}
    for k in range(400):
        rec.channels.log_json(sc.TOPIC_COMMAND, json.dumps(dict(payload, k=k)).encode(), 10**18 + k)
        rec.flushed_at = 0.0  # every tick ends a chunk, so the size is seen at once
        rec.tick()
    files = rec.stop()
    rec.close()
    assert len(files) >= 3 and files[1].endswith("s.1.mcap")
    ks = []
    for i, f in enumerate(files):
        msgs, md, summary = read_all(f)
        assert summary is not None and md["vsd"]["file_index"] == str(i)
        ks += [d["k"] for _, d in msgs.get("/vsd/command", [])]
    assert ks == list(range(400))  # nothing lost or repeated across the rotations


def test_the_shipped_foxglove_layout_is_the_generated_one_and_names_recorded_topics():
    from pathlib import Path

    from vsd.record.layout import layout_json

    shipped = (Path(__file__).resolve().parents[2] / "configs" / "foxglove-layout.json").read_text()
    assert shipped == layout_json(), "regenerate: python -m vsd.record.layout > configs/foxglove-layout.json"
    text = json.dumps(json.loads(shipped))
    for topic in (sc.TOPIC_IMAGE, sc.TOPIC_ANNOTATIONS, sc.TOPIC_CALIBRATION, sc.TOPIC_COMMAND, sc.TOPIC_STATE,
                  sc.TOPIC_TIMING):
        assert topic in text
    panels = {p for p in ("Image", "ThreeDee", "Plot") if f'"panelType": "{p}"' in text}
    assert panels == {"Image", "ThreeDee", "Plot"}
