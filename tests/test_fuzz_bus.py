"""Fuzzing the bus codec, the reader of every message a cell takes from the bus: generated JSON
(non-finite numbers, huge integers, deep nesting, repeated keys, wrong types), valid messages
with bytes flipped, cut or swapped, and raw bytes. Whatever arrives is either a message that
matches its schema, with finite numbers only, or one :class:`BusMessageError`, never another
exception, a hang or a memory blow-up."""

from __future__ import annotations

import json
import math
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from skillcell.bus.codec import BusMessageError, decode, state_from_message

pytestmark = pytest.mark.slow
SCHEMAS = ("bus-joints", "bus-state", "bus-goal", "bus-command", "bus-event", "bus-explain",
           "bus-plan", "bus-status")
VALID = {
    "bus-joints": {"seq": 3, "state_seq": 2, "joints": [0.0, -0.5, 0, -2.3, 0, 1.8, 0.785],
                   "gripper": 0.04},
    "bus-state": {"seq": 7, "t": 0.007, "joints": [0.0, -0.5, 0, -2.3, 0, 1.8, 0.785],
                  "ee": [0.3, 0, 0.5, 1, 0, 0, 0], "gripper": 0.08, "gripper_command": 0.08,
                  "grasped": False, "objects": {"letter": [0.5, 0.1, 0.09, 0, 0, 0, 1]},
                  "stopped": False},
    "bus-goal": {"id": "g1", "objects": {"letter": [0.5, 0.1, 0.09, 0, 0, 0, 1]}},
    "bus-command": {"reason": "test"},
    "bus-event": {"kind": "skill_started", "time": 1.0, "goal": "g1", "skill": "Pi_St"},
}
FUZZ = settings(max_examples=1800, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow])

scalars = st.one_of(st.none(), st.booleans(), st.floats(allow_nan=True, allow_infinity=True),
                    st.integers(min_value=-(10**30), max_value=10**30), st.text(max_size=20))
values = st.recursive(scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=8), st.dictionaries(st.text(max_size=12), inner, max_size=8)),
    max_leaves=40)


def finite(x: Any) -> bool:
    if isinstance(x, float):
        return math.isfinite(x)
    if isinstance(x, dict):
        return all(finite(v) for v in x.values())
    if isinstance(x, list):
        return all(finite(v) for v in x)
    return True


def check(payload: bytes, schema: str) -> None:
    """The codec's contract on ``payload``."""
    try:
        message = decode(payload, schema, f"fuzz/{schema}")
    except BusMessageError as e:
        assert str(e) and "\n" not in str(e)
        return
    assert isinstance(message, dict) and finite(message)
    if schema == "bus-state":
        state_from_message(message)


@FUZZ
@given(values, st.sampled_from(SCHEMAS))
def test_generated_json_is_taken_or_refused_in_one_line(value, schema):
    check(json.dumps(value, allow_nan=True).encode(), schema)


@FUZZ
@given(st.sampled_from(sorted(VALID)), st.data())
def test_a_valid_message_with_one_field_replaced_is_taken_or_refused(schema, data):
    message = dict(VALID[schema])
    field = data.draw(st.sampled_from(sorted(message) + ["extra"]))
    message[field] = data.draw(values)
    check(json.dumps(message, allow_nan=True).encode(), schema)


@FUZZ
@given(st.sampled_from(sorted(VALID)), st.data())
def test_a_valid_message_with_its_bytes_damaged_is_taken_or_refused(schema, data):
    raw = bytearray(json.dumps(VALID[schema]).encode())
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(raw) - 1))
        op = data.draw(st.sampled_from(("flip", "cut", "insert")))
        if op == "flip":
            raw[i] ^= 1 << data.draw(st.integers(0, 7))
        elif op == "cut":
            raw = raw[:i]
            break
        else:
            raw[i:i] = data.draw(st.sampled_from(
                [b"NaN", b"-Infinity", b"1e999", b"9" * 5000, b"[" * 5000, b'"seq":1,', b"\x00"]))
    check(bytes(raw), schema)


@FUZZ
@given(st.binary(max_size=300), st.sampled_from(SCHEMAS))
def test_raw_bytes_are_taken_or_refused(raw, schema):
    check(raw, schema)


def test_hostile_shapes_are_refused_in_one_line():
    """The cases found by hand: each used to raise something else or be taken."""
    cases = [b"[" * 100_000 + b"]" * 100_000,                      # RecursionError
             b'{"seq": ' + b"9" * 5000 + b"}",                     # ValueError (int digits)
             b'{"reason": "a", "reason": "b"}',                    # taken last-wins
             b'{"seq":1,"state_seq":-1,"joints":[NaN,0,0,0,0,0,0],"gripper":0.04}',
             b'{"seq":1,"state_seq":-1,"joints":[1e999,0,0,0,0,0,0],"gripper":0.04}',
             b" " * (5 << 20),                                      # 5 MiB
             b'{"reason": "a", "\\nforged log line": 1}']                # a newline in a field
    for raw in cases:
        for schema in ("bus-joints", "bus-command"):
            try:
                decode(raw, schema, "k")
            except BusMessageError as e:
                assert "\n" not in str(e)
            else:
                raise AssertionError(f"taken: {raw[:60]!r}")
