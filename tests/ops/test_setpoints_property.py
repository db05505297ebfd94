"""Properties of SetpointHandler over generated payloads (hypothesis, derandomized): it never
raises, always answers a well-formed JSON-friendly reply, never hands the daemon an invalid
value, and a rejection changes nothing."""

from __future__ import annotations

import json
import math

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.ops.fake_controls import FakeControls
from vsd.telemetry.setpoints import FIELD_NAMES, MODES, SetpointHandler

SETTINGS = settings(max_examples=400, derandomize=True, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])

numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**30, 10**30))
json_values = st.recursive(
    st.one_of(st.none(), st.booleans(), numbers, st.text(max_size=12)),
    lambda children: st.one_of(st.lists(children, max_size=7),
                               st.dictionaries(st.sampled_from(["velocity", "acceleration", "jerk", "lambda_0",
                                                                "lambda_inf", "slope_0", "points_px", "x"]),
                                               children, max_size=4)),
    max_leaves=12)
fields = st.one_of(st.sampled_from(FIELD_NAMES), st.text(max_size=20))
modes = st.sampled_from(MODES)


def dump(value) -> bytes:
    # json.dumps writes NaN/Infinity tokens for non-finite floats: malformed on purpose
    return json.dumps(value).encode()


def check(fake: FakeControls, handler: SetpointHandler, field, payload: bytes) -> dict:
    before = fake.snapshot()
    reply = handler.handle(field, payload, "put")
    assert set(reply) == {"applied", "reason", "field", "value"}
    assert isinstance(reply["applied"], bool) and isinstance(reply["reason"], str) and reply["reason"]
    json.dumps(reply, allow_nan=False)
    assert fake.violations == []
    if not reply["applied"]:
        assert fake.snapshot() == before and reply["value"] is None
    return reply


@settings(SETTINGS, max_examples=150)
@given(field=fields, value=json_values, mode=modes)
def test_generated_json_values(field, value, mode):
    fake = FakeControls(mode=mode)
    check(fake, SetpointHandler(fake), field, dump(value))


@SETTINGS
@given(field=fields, payload=st.binary(max_size=300), mode=modes)
def test_generated_bytes(field, payload, mode):
    fake = FakeControls(mode=mode)
    check(fake, SetpointHandler(fake), field, payload)


@SETTINGS
@given(x=numbers)
def test_numbers_for_scalar_fields_applied_only_when_in_range(x):
    for field, lo, hi, lo_open in (("gain", 0.0, 100.0, True), ("target_lost_timeout_s", 0.001, 60.0, False)):
        fake = FakeControls(mode="servoing")
        reply = check(fake, SetpointHandler(fake), field, dump(x))
        f = float(x) if not isinstance(x, int) or abs(x) < 1e300 else math.inf
        normal = f == 0.0 or abs(f) >= 2.2250738585072014e-308  # subnormals are refused
        ok = math.isfinite(f) and normal and (f > lo if lo_open else f >= lo) and f <= hi
        assert reply["applied"] is ok, (field, x, reply)
