"""hil.telemetry.validate: every hostile payload gets its reason, valid
samples pass, and the compiled schema agrees with jsonschema."""
from __future__ import annotations

import json
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from telemetry_samples import VALID, raw, sample

from hil.telemetry import schema
from hil.telemetry.validate import (
    MAX_ABS_NUMBER,
    MAX_PAYLOAD_BYTES,
    Rejected,
    SampleValidator,
    SchemaUnsupported,
    parse,
)

VALIDATOR = SampleValidator()
TOPICS = sorted(VALID)


def reason(topic: str, payload: bytes) -> str | None:
    try:
        VALIDATOR.check(topic, payload)
    except Rejected as exc:
        return exc.reason
    return None


def test_every_topic_of_the_schema_has_a_valid_sample_that_passes() -> None:
    assert set(TOPICS) == set(schema.topics()) == VALIDATOR.topics
    for topic in TOPICS:
        assert schema.errors(topic, VALID[topic]) == []  # the template is right
        assert VALIDATOR.check(topic, raw(topic)) == VALID[topic]


HUGE_INT = "9" * 400

# (topic, payload, reason): the payloads and the rest of the checks
CASES = [
    ("busload", raw("busload", by_class=[1, 2]), "schema"),  # by_class is a list
    ("run/summary", raw("run/summary", triggers={"traction": "5", "steering": 1}), "schema"),
    ("run/summary", raw("run/summary", triggers={"traction": 1, "steering": 1}).replace(
        b'"traction": 1,', b'"traction": 1e400,'), "non_finite"),
    ("state", raw("state").replace(b'"sample": 200', f'"sample": {HUGE_INT}'.encode()),
     "out_of_bounds"),
    ("state", raw("state").replace(b'"x_m": 19.9', b'"x_m": -1e300'), "out_of_bounds"),
    ("state", raw("state").replace(b'"x_m": 19.9', b'"x_m": 1000000000000001'),
     "out_of_bounds"),
    ("state", raw("state").replace(b'"x_m": 19.9', b'"x_m": NaN'), "non_finite"),
    ("state", raw("state").replace(b'"x_m": 19.9', b'"x_m": -Infinity'), "non_finite"),
    ("state", b"\xff\xfe{}", "not_utf8"),
    ("controller/fault", b'{"wall_time_s": 1, "seq": 0, "t_s": 1, "reason": "\\ud800"}',
     "not_utf8"),
    ("state", b"{not json", "not_json"),
    ("state", b"", "not_json"),
    ("state", raw("state") + b" {}", "not_json"),
    ("state", b"[" * 100_000 + b"]" * 100_000, "not_json"),  # deeper than the recursion limit
    ("state", b"[1, 2, 3]", "not_object"),
    ("state", b'"a string"', "not_object"),
    ("state", b"null", "not_object"),
    ("no/such/topic", raw("state"), "unknown_topic"),
    ("state", b" " * (MAX_PAYLOAD_BYTES + 1), "too_large"),
    ("state", raw("state", counter=16), "schema"),  # 4-bit alive counter
    ("state", raw("state", counter=7.0), "schema"),  # an integer is an integer literal
    ("state", raw("state", counter=True), "schema"),  # a boolean is no number
    ("state", raw("state", x_m="1.0"), "schema"),
    ("state", json.dumps({k: v for k, v in VALID["state"].items() if k != "x_m"}).encode(),
     "schema"),
    ("heartbeat", raw("heartbeat", mode="armed"), "schema"),
    ("status", raw("status", fault="x" * 5000), "schema"),  # strings are bounded
    ("busload", raw("busload", by_class={"warp": VALID["busload"]["by_class"]["state"]}),
     "schema"),
    ("busload", raw("busload", by_id={"0x1g0": {"frames": 1, "bits": 1, "load": 0.0}}),
     "schema"),
    ("busload", raw("busload", window_s=0), "schema"),
    ("controller/internals", raw("controller/internals", extra={"nested": 1}), "schema"),
    ("run/metadata", raw("run/metadata", parameters={"deep": {"x": float("inf")}}).replace(
        b"Infinity", b"1e999"), "non_finite"),  # checked inside free-form objects too
]


@pytest.mark.parametrize("topic, payload, expected", CASES,
                         ids=[f"{t}-{r}-{i}" for i, (t, _, r) in enumerate(CASES)])
def test_hostile_payloads_are_refused_with_their_reason(topic, payload, expected) -> None:
    assert reason(topic, payload) == expected
    if expected == "schema":
        # jsonschema (an independent implementation) refuses it too, except where
        # validate.py is stricter on purpose: 7.0 as an integer, strings > 4096 chars
        parsed = json.loads(payload)
        stricter = type(parsed.get("counter")) is float or any(
            isinstance(v, str) and len(v) > 4096 for v in parsed.values())
        assert bool(schema.errors(topic, parsed)) is not stricter


def test_numbers_at_the_bounds_pass() -> None:
    assert reason("state", raw("state", x_m=MAX_ABS_NUMBER, y_m=-MAX_ABS_NUMBER,
                               sample=10 ** 15)) is None
    assert reason("state", raw("state", x_m=5e-324)) is None  # subnormal, finite


def test_the_compiler_refuses_keywords_it_does_not_implement() -> None:
    doc = {"x-topics": {"t": "t"}, "$defs": {"t": {"type": "object", "maxProperties": 3}}}
    with pytest.raises(SchemaUnsupported, match="maxProperties"):
        SampleValidator(doc)


@given(st.binary(max_size=300))
@settings(max_examples=300, deadline=None)
def test_arbitrary_bytes_never_raise_anything_but_rejected(data) -> None:
    for topic in ("state", "busload", "run/summary"):
        try:
            VALIDATOR.check(topic, data)
        except Rejected:
            pass


# ------------------------------------------------ random JSON against jsonschema
def _non_integral(x: float) -> float:
    return x + 0.5 if x.is_integer() else x


json_scalars = (st.none() | st.booleans() | st.integers(-10 ** 17, 10 ** 17)
                | st.floats(allow_nan=False, allow_infinity=False, width=64).map(_non_integral)
                | st.text(max_size=12))
json_values = st.recursive(json_scalars, lambda inner: st.lists(inner, max_size=4)
                           | st.dictionaries(st.text(max_size=8), inner, max_size=4),
                           max_leaves=12)


def _numbers(value):
    if type(value) in (int, float):
        yield value
    elif isinstance(value, dict):
        for item in value.values():
            yield from _numbers(item)
    elif isinstance(value, list):
        for item in value:
            yield from _numbers(item)


def expected_reason(topic: str, value) -> str | None:
    """An oracle that does not use validate.py: bounds by hand, then jsonschema.
    (Floats are generated non-integral, where JSON Schema's "integer" would
    accept 2.0 and ours refuses it; strings are short.)"""
    if any(abs(n) > MAX_ABS_NUMBER for n in _numbers(value)):
        return "out_of_bounds"
    if not isinstance(value, dict):
        return "not_object"
    return "schema" if schema.errors(topic, value) else None


@st.composite
def samples(draw):
    """A valid sample with fields replaced, added or removed, or random JSON."""
    topic = draw(st.sampled_from(TOPICS))
    if draw(st.integers(0, 4)) == 0:
        return topic, draw(json_values)
    payload = sample(topic)
    for _ in range(draw(st.integers(1, 3))):
        field = draw(st.sampled_from(sorted(payload)) | st.text(max_size=6))
        if draw(st.booleans()) and field in payload:
            del payload[field]
        else:
            payload[field] = draw(json_values)
    return topic, payload


@given(samples())
@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_random_json_verdicts_agree_with_jsonschema(case) -> None:
    topic, value = case
    got = reason(topic, json.dumps(value).encode())
    assert got == expected_reason(topic, value), (topic, value)
    if got is None:
        assert all(math.isfinite(n) and abs(n) <= MAX_ABS_NUMBER for n in _numbers(value))


def test_parse_returns_plain_json() -> None:
    assert parse(b' {"a": [1, 2.5, null, true, "x"]} ') == {"a": [1, 2.5, None, True, "x"]}
