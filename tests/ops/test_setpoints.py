"""SetpointHandler: every field applied with its documented payloads, and rejected (changing
nothing) for wrong types, ranges, modes and payload encodings."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from tests.ops.fake_controls import FakeControls
from vsd.telemetry.setpoints import FIELD_NAMES, FIELDS, MAX_PAYLOAD_BYTES, SetpointHandler, field_help


def make(mode: str = "disabled", **kw):
    fake = FakeControls(mode=mode, **kw)
    return fake, SetpointHandler(fake)


def send(handler, field, payload, via="query"):
    if isinstance(payload, str):
        payload = payload.encode()
    reply = handler.handle(field, payload, via)
    assert set(reply) == {"applied", "reason", "field", "value"}
    assert isinstance(reply["reason"], str) and reply["reason"] and "\n" not in reply["reason"]
    json.dumps(reply, allow_nan=False)  # JSON-friendly
    return reply


def assert_rejected(fake, handler, field, payload, mode=None, contains=None):
    before = fake.snapshot()
    reply = send(handler, field, payload)
    assert reply["applied"] is False, reply
    assert reply["value"] is None
    if contains:
        assert contains in reply["reason"], reply["reason"]
    assert fake.snapshot() == before
    assert fake.violations == []
    return reply


# -- applied ----------------------------------------------------------------------------------

@pytest.mark.parametrize("payload", ["", "true", " true\n", "\n"])
def test_enable_disable_stop_accept_empty_or_true(payload):
    fake, h = make("disabled")
    assert send(h, "enable", payload)["applied"]
    assert fake.mode() == "servoing"
    assert send(h, "disable", payload)["applied"]
    assert fake.mode() == "disabled"
    assert send(h, "stop", payload)["applied"]
    assert fake.mode() == "stopped"
    assert send(h, "enable", payload)["applied"]
    assert fake.mode() == "servoing"


def test_enable_when_engaged_and_disable_when_disabled_are_noops():
    fake, h = make("converged")
    r = send(h, "enable", "")
    assert r["applied"] and "already" in r["reason"]
    assert fake.calls == []
    fake, h = make("disabled")
    r = send(h, "disable", "true")
    assert r["applied"] and "already" in r["reason"] and fake.calls == []


@pytest.mark.parametrize("mode", ["servoing", "disabled", "stopped", "target_lost", "converged", "fault"])
def test_stop_and_disable_allowed_in_every_mode(mode):
    fake, h = make(mode)
    assert send(h, "stop", "")["applied"] and fake.mode() == "stopped"
    fake, h = make(mode)
    assert send(h, "disable", "")["applied"] and fake.mode() == "disabled"


def test_stop_still_halts_when_mode_is_unavailable():
    fake, h = make("servoing")
    fake.mode = lambda: (_ for _ in ()).throw(RuntimeError("boom"))
    assert send(h, "stop", "")["applied"] and fake.calls == ["stop"]
    assert not send(h, "gain", "1.0")["applied"]


@pytest.mark.parametrize("payload", ["pbvs", '"pbvs"', " pbvs "])
def test_law_plain_or_json_string(payload):
    fake, h = make("stopped")
    r = send(h, "law", payload)
    assert r["applied"] and r["value"] == "pbvs" and fake.law == "pbvs"


@pytest.mark.parametrize("mode", ["servoing", "target_lost", "converged"])
def test_law_rejected_while_engaged(mode):
    fake, h = make(mode)
    assert_rejected(fake, h, "law", "pbvs", contains="not allowed in mode")


def test_fixed_and_adaptive_gain():
    fake, h = make("servoing")
    r = send(h, "gain", "0.8")
    assert r["applied"] and r["value"] == 0.8 and fake.gain == 0.8 and fake.adaptive is None
    r = send(h, "gain", "100")
    assert r["applied"] and fake.gain == 100.0
    r = send(h, "gain", '{"lambda_0": 4.0, "lambda_inf": 0.4, "slope_0": 30}')
    assert r["applied"] and fake.gain is None and fake.adaptive == (4.0, 0.4, 30.0)
    assert r["value"] == {"lambda_0": 4.0, "lambda_inf": 0.4, "slope_0": 30.0}


def test_desired_features_list_and_object():
    fake, h = make("servoing")
    pts = [[100.5, 100], [500, 120], [480, 400], [90, 380.25]]
    r = send(h, "desired_features", json.dumps(pts))
    assert r["applied"] and r["value"] == pts
    np.testing.assert_array_equal(fake.desired, pts)
    pts2 = [[p[0] + 1, p[1]] for p in pts]
    assert send(h, "desired_features", json.dumps({"points_px": pts2}))["applied"]
    np.testing.assert_array_equal(fake.desired, pts2)


def test_teach_uses_current_measurement_and_rejects_without_one():
    fake, h = make("disabled")
    assert send(h, "teach", "")["applied"]
    np.testing.assert_array_equal(fake.desired, fake.measurement)
    fake, h = make("disabled")
    fake.measurement_valid = False
    assert_rejected(fake, h, "teach", "true", contains="no valid current measurement")
    fake, h = make("fault")
    assert_rejected(fake, h, "teach", "", contains="not allowed in mode fault")
    assert fake.calls == []


def test_limits_tighten_partial_keep_others_and_reset():
    fake, h = make("servoing")
    v = [0.1, 0.1, 0.1, 0.5, 0.5, 0.5]
    r = send(h, "limits", json.dumps({"velocity": v}))
    assert r["applied"]
    np.testing.assert_array_equal(fake.limits[0], v)
    np.testing.assert_array_equal(fake.limits[1], fake.hard[1])
    j = [10.0] * 3 + [30.0] * 3
    assert send(h, "limits", json.dumps({"jerk": j}))["applied"]
    np.testing.assert_array_equal(fake.limits[0], v)  # kept from the previous setpoint
    np.testing.assert_array_equal(fake.limits[2], j)
    assert send(h, "limits", json.dumps({"velocity": None}))["applied"]
    np.testing.assert_array_equal(fake.limits[0], fake.hard[0])
    np.testing.assert_array_equal(fake.limits[2], j)
    # equal to the hard limit is allowed
    assert send(h, "limits", json.dumps({"acceleration": fake.hard[1].tolist()}))["applied"]
    assert send(h, "limits", "reset")["applied"]
    for got, hard in zip(fake.limits, fake.hard):
        np.testing.assert_array_equal(got, hard)
    assert fake.violations == []


def test_limits_never_loosen():
    fake, h = make("servoing")
    assert send(h, "limits", json.dumps({"velocity": [0.1] * 6}))["applied"]
    loose = [0.1, 0.1, 0.26, 0.5, 0.5, 0.5]
    r = assert_rejected(fake, h, "limits", json.dumps({"velocity": loose, "jerk": [1.0] * 6}),
                        contains="exceeds the hard limit")
    assert "limits.velocity[2]" in r["reason"]
    np.testing.assert_array_equal(fake.limits[2], fake.hard[2])  # jerk untouched: all or nothing


def test_target_lost_timeout():
    fake, h = make("servoing")
    r = send(h, "target_lost_timeout_s", "0.5")
    assert r["applied"] and fake.target_lost_timeout_s == 0.5
    assert send(h, "target_lost_timeout_s", "60")["applied"]
    assert send(h, "target_lost_timeout_s", "1e-3")["applied"]


# -- rejected ---------------------------------------------------------------------------------

BAD = [
    ("enable", "false"), ("enable", "1"), ("enable", '"yes"'), ("stop", "{}"), ("teach", "[]"),
    ("law", "unknown_law"), ("law", "1.5"), ("law", "true"), ("law", "null"), ("law", '["ibvs"]'),
    ("gain", "0"), ("gain", "-1"), ("gain", "100.0001"), ("gain", "NaN"), ("gain", "nan"),
    ("gain", "Infinity"), ("gain", "-inf"), ("gain", "1e400"), ("gain", "true"), ("gain", '"0.5"'),
    ("gain", "[0.5]"), ("gain", "null"), ("gain", ""), ("gain", "0x10"), ("gain", "1_0"),
    ("gain", '{"lambda_0": 4, "lambda_inf": 0.4}'),
    ("gain", '{"lambda_0": 0.1, "lambda_inf": 0.4, "slope_0": 30}'),
    ("gain", '{"lambda_0": 4, "lambda_inf": 0.4, "slope_0": 30, "x": 1}'),
    ("gain", '{"lambda_0": 4, "lambda_inf": 0, "slope_0": 30}'),
    ("gain", "9" * 5000),
    ("desired_features", "[[1,2],[3,4],[5,6]]"),
    ("desired_features", "[[100,100],[500,100],[500,400],[640,400]]"),
    ("desired_features", "[[100,100],[500,100],[500,400],[100,-1]]"),
    ("desired_features", "[[100,100],[500,100],[500,480],[100,400]]"),
    ("desired_features", "[[100,100],[100,100.5],[500,400],[100,400]]"),
    ("desired_features", "[[100,100],[200,200],[300,300],[400,400]]"),
    ("desired_features", "[[100,100],[500,100],[500,400],[100,NaN]]"),
    ("desired_features", "[[100,100],[500,100],[500,400],[100]]"),
    ("desired_features", "[[100,100],[500,100],[500,400],[100,true]]"),
    ("desired_features", '{"points": [[1,2]]}'),
    ("desired_features", "42"),
    ("limits", "{}"), ("limits", "0.1"), ("limits", '{"velocity": 0.1}'),
    ("limits", '{"velocity": [0.1, 0.1]}'), ("limits", '{"speed": [0.1,0.1,0.1,0.1,0.1,0.1]}'),
    ("limits", '{"velocity": [0.1,0.1,0.1,0.1,0.1,0]}'),
    ("limits", '{"velocity": [0.1,0.1,0.1,0.1,0.1,-0.1]}'),
    ("limits", '{"velocity": [0.1,0.1,0.1,0.1,0.1,1e999]}'),
    ("limits", '{"velocity": [0.1,0.1,0.1,0.1,0.1,"0.1"]}'),
    ("target_lost_timeout_s", "0"), ("target_lost_timeout_s", "61"), ("target_lost_timeout_s", "-0.5"),
    ("target_lost_timeout_s", "inf"),
    ("nope", "1"), ("", "1"), ("gain/extra", "1"), ("GAIN", "1"), ("enable\x00", ""),
    ("law", "ibvs\x00"), ("gain", "{"), ("gain", '{"lambda_0": '), ("law", "ib vs"),
]


@pytest.mark.parametrize("field,payload", BAD)
def test_rejected_changes_nothing(field, payload):
    fake, h = make("disabled" if field == "law" else "servoing")
    assert_rejected(fake, h, field, payload)


def test_binary_garbage_oversize_and_deep_nesting_rejected():
    fake, h = make("servoing")
    assert_rejected(fake, h, "gain", b"\xff\xfe\x00\x01", contains="UTF-8")
    assert_rejected(fake, h, "gain", b"0.5\x00", contains="control characters")
    assert_rejected(fake, h, "desired_features", b"[" * 100_000, contains="too large")
    assert_rejected(fake, h, "desired_features", b"[" * 1000 + b" " * (MAX_PAYLOAD_BYTES - 2000) + b"]" * 1000,
                    contains="arrays/objects")
    assert_rejected(fake, h, "limits", b"[" * 500 + b"]" * 500)


def test_non_bytes_inputs_never_raise():
    fake, h = make("servoing")
    for field, payload in [(None, b"1"), (42, b"1"), ("gain", 12345), ("gain", object()), ("gain", None)]:
        r = h.handle(field, payload, "put")
        assert r["applied"] is False and isinstance(r["field"], str)
    assert fake.snapshot() == make("servoing")[0].snapshot()


def test_setter_exception_becomes_rejection_and_state_is_kept():
    fake, h = make("stopped")
    fake.fail_next = "set_law"
    r = assert_rejected(fake, h, "law", "pbvs", contains="daemon refused")
    assert "set_law refused" in r["reason"]
    # a failing set_limits leaves the handler's remembered limits untouched too
    fake.fail_next = "set_limits"
    assert_rejected(fake, h, "limits", json.dumps({"velocity": [0.1] * 6}))
    assert send(h, "limits", json.dumps({"jerk": [5.0] * 6}))["applied"]
    np.testing.assert_array_equal(fake.limits[0], fake.hard[0])


def test_unknown_field_reason_lists_fields():
    fake, h = make()
    r = assert_rejected(fake, h, "gian", "1")
    assert "unknown field" in r["reason"] and "target_lost_timeout_s" in r["reason"]


def test_every_documented_field_is_handled_and_has_an_example_that_applies():
    assert set(FIELD_NAMES) == {"enable", "disable", "stop", "law", "gain", "desired_features", "teach",
                                "limits", "target_lost_timeout_s"}
    for spec in FIELDS:
        fake, h = make("stopped")
        example = spec.example.split("  or  ")[0]
        assert send(h, spec.name, example)["applied"], spec.name
    assert "desired_features" in field_help()


def test_reasons_never_contain_nan_or_break_json():
    fake, h = make("servoing")
    for payload in ["1e308", "-1e308", "1e-320"]:
        r = send(h, "gain", payload)
        assert not math.isnan(r["value"]) if r["value"] is not None else True


# -- issue 10 item 7: subnormal limits, non-JSON numbers, padding ---------------------------------

@pytest.mark.parametrize("field,payload,words", [
    ("limits", '{"velocity": [1e-320, 0.1, 0.1, 0.5, 0.5, 0.5]}', "limits.velocity[0]"),
    ("limits", '{"acceleration": [1.0, 1.0, 1.0, 3.0, 3.0, 5e-324]}', "limits.acceleration[5]"),
    ("limits", '{"jerk": [1e-5, 1, 1, 1, 1, 1]}', "limits.jerk[0] = 1e-05 is below the floor 0.0001"),
    ("limits", '{"velocity": [1e-300, 0.1, 0.1, 0.5, 0.5, 0.5]}', "below the floor"),
    ("gain", "1e-320", "subnormal"),
    ("target_lost_timeout_s", "1e-320", "subnormal"),
])
def test_subnormal_and_below_floor_values_rejected_with_the_field(field, payload, words):
    fake, h = make("servoing")
    assert_rejected(fake, h, field, payload, contains=words)


def test_operating_limits_at_the_floor_are_accepted():
    fake, h = make("servoing")
    assert send(h, "limits", json.dumps({"velocity": [1e-4] * 6, "jerk": [1e-4] * 6}))["applied"]
    np.testing.assert_array_equal(fake.limits[0], [1e-4] * 6)


@pytest.mark.parametrize("payload,words", [
    ("01", "no leading zeros"), ("-01", "no leading zeros"), ("00.5", "no leading zeros"),
    ("+1", "no '+' sign"), (".5", "digit is needed before"), ("1.", "digit is needed after"),
    ("1.e3", "digit is needed after"),
])
def test_numbers_that_are_not_json_numbers_rejected_with_the_reason(payload, words):
    fake, h = make("servoing")
    r = assert_rejected(fake, h, "gain", payload, contains="is not a JSON number")
    assert words in r["reason"] and r["reason"].startswith("gain:")
    assert_rejected(fake, h, "limits", '{"velocity": [0.1, 0.1, 0.1, 0.5, 0.5, %s]}' % payload,
                    contains="broken JSON")  # inside JSON, json itself refuses them


@pytest.mark.parametrize("payload", [b" " * 8180 + b"0.5", b"0.5" + b" " * 8180, b"\n" * 17 + b"0.5",
                                     b"\t" * 4000 + b"true" + b"\t" * 4000],
                         ids=["8k-leading-spaces", "8k-trailing-spaces", "17-newlines", "4k-tabs-around"])
def test_padding_beyond_a_little_whitespace_rejected(payload):
    fake, h = make("servoing")
    r = assert_rejected(fake, h, "gain" if b"0.5" in payload else "stop", payload,
                        contains="whitespace characters (at most 16)")
    assert ("leading" in r["reason"]) or ("trailing" in r["reason"])


def test_whitespace_only_payloads():
    fake, h = make("servoing")
    assert send(h, "stop", b" \r\n")["applied"]
    fake, h = make("servoing")
    assert_rejected(fake, h, "stop", b" " * 8000, contains="whitespace characters")


def test_a_little_padding_is_fine():
    fake, h = make("servoing")
    assert send(h, "gain", b" " * 16 + b"0.5" + b"\r\n")["applied"] and fake.gain == 0.5
