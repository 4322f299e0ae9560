"""The AgentState wire format: round trips, and every refusal with its reason and message."""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from swarmlink.errors import PeerMessageError
from swarmlink.messages import (
    REJECT_REASONS,
    SCHEMA_VERSION,
    AgentState,
    StateMessageError,
    decode_state,
    encode_state,
    is_valid_id,
)

STATE = AgentState(
    sender="uav-1",
    seq=7,
    stamp_s=1_765_600_000.25,
    phase="formation",
    pos_ned_m=(10.0, -2.5, -5.0),
    vel_ned_m_s=(0.5, 0.0, -0.125),
    yaw_rad=1.25,
    v_share=0.03,
    degraded=False,
)


def wire(**changes: object) -> dict[str, object]:
    """The wire object of STATE with some keys changed (a value of ... deletes the key)."""
    obj = json.loads(encode_state(STATE))
    for key, value in changes.items():
        if value is ...:
            del obj[key]
        else:
            obj[key] = value
    return obj


def dumps(obj: object) -> bytes:
    """JSON as Python writes it, NaN and Infinity included (a hostile peer can send them)."""
    return json.dumps(obj).encode()


def rejection(payload: bytes, key_sender: str | None = None) -> StateMessageError:
    with pytest.raises(StateMessageError) as info:
        decode_state(payload, key_sender=key_sender)
    assert info.value.reason in REJECT_REASONS
    return info.value


def test_round_trip_gives_back_the_same_state():
    assert decode_state(encode_state(STATE)) == STATE
    assert decode_state(encode_state(STATE), key_sender="uav-1") == STATE


def test_wire_format_is_compact_json_with_short_keys_and_the_schema_version():
    payload = encode_state(STATE)
    assert b" " not in payload
    assert json.loads(payload) == {
        "v": 1, "id": "uav-1", "sq": 7, "t": 1_765_600_000.25, "ph": "formation",
        "p": [10.0, -2.5, -5.0], "u": [0.5, 0.0, -0.125], "y": 1.25, "V": 0.03, "dg": False,
    }
    assert SCHEMA_VERSION == 1


def test_integers_are_accepted_in_float_fields_and_come_back_as_floats():
    state = decode_state(dumps(wire(p=[1, 2, 3], y=0, t=1_765_600_000)))
    assert state.pos_ned_m == (1.0, 2.0, 3.0)
    assert all(type(x) is float for x in (*state.pos_ned_m, state.yaw_rad, state.stamp_s))


def test_the_error_is_a_peer_message_error_and_a_value_error():
    with pytest.raises(PeerMessageError):
        decode_state(b"nope")
    with pytest.raises(ValueError):
        decode_state(b"nope")


BAD_MESSAGES = [
    (b"\xff\xfe{}", "decode", r"must be UTF-8"),
    ('{"v":1}'.encode("utf-16"), "decode", r"must be UTF-8"),
    (b"", "decode", r"must be JSON"),
    (b"{not json", "decode", r"must be JSON; got '\{not json'"),
    (b"[1, 2, 3]", "decode", r"must be a JSON object; got list"),
    (b'"text"', "decode", r"must be a JSON object; got str"),
    (b"[" * 100_000, "decode", r"must be JSON"),
    (b"1" * 5000, "decode", r"must be JSON"),
    (dumps(wire(v=...)), "version", r"'v' \(schema version\) must be 1; got nothing"),
    (dumps(wire(v=2)), "version", r"must be 1; got 2"),
    (dumps(wire(v="1")), "version", r"must be 1; got '1'"),
    (dumps(wire(v=True)), "version", r"must be 1; got True"),
    (dumps(wire(v=1.0)), "version", r"must be 1; got 1.0"),
    (dumps({"v": 2, "other": "schema"}), "version", r"got 2"),
    (dumps(wire(p=...)), "schema", r"keys must be exactly .*; got missing 'p'"),
    (dumps(wire(extra=1)), "schema", r"got unknown 'extra'"),
    (dumps(wire(id=5)), "schema", r"'id' \(sender\) must match \[A-Za-z0-9_-\]\{1,64\}; got 5"),
    (dumps(wire(id="")), "schema", r"'id' \(sender\) must match .*; got ''"),
    (dumps(wire(id="a/b")), "schema", r"got 'a/b'"),
    (dumps(wire(id="a*")), "schema", r"got 'a\*'"),
    (dumps(wire(id="x" * 65)), "schema", r"'id' \(sender\) must match .*; got 'xxx.*\.\.\."),
    (dumps(wire(sq=-1)), "schema", r"'sq' \(seq\) must be an integer in \[0, 2\*\*53\]; got -1"),
    (dumps(wire(sq=2**53 + 1)), "schema", r"'sq' \(seq\)"),
    (dumps(wire(sq=1.0)), "schema", r"'sq' \(seq\) .*; got 1.0"),
    (dumps(wire(sq=True)), "schema", r"'sq' \(seq\) .*; got True"),
    (dumps(wire(ph="")), "schema", r"'ph' \(phase\) must match"),
    (dumps(wire(ph=None)), "schema", r"'ph' \(phase\) .*; got None"),
    (dumps(wire(dg=0)), "schema", r"'dg' \(degraded\) must be true or false; got 0"),
    (dumps(wire(t="now")), "schema", r"'t' \(stamp_s\) must be a number; got 'now'"),
    (dumps(wire(y=False)), "schema", r"'y' \(yaw_rad\) must be a number; got False"),
    (dumps(wire(V=-0.5)), "schema", r"'V' \(v_share\) must be >= 0; got -0.5"),
    (dumps(wire(p=[1.0, 2.0])), "schema", r"'p' \(pos_ned_m\) must be a list of 3 numbers .*got 2 items"),
    (dumps(wire(u=[1.0, 2.0, 3.0, 4.0])), "schema", r"'u' \(vel_ned_m_s\) .*got 4 items"),
    (dumps(wire(p={"n": 1})), "schema", r"'p' \(pos_ned_m\) .*got \{'n': 1\}"),
    (dumps(wire(u=[0.0, "1", 0.0])), "schema", r"'u\[1\]' \(vel_ned_m_s\) must be a number; got '1'"),
    (dumps(wire(p=[0.0, 0.0, math.nan])), "nonfinite", r"'p\[2\]' \(pos_ned_m\) must be finite; got nan"),
    (dumps(wire(u=[math.inf, 0.0, 0.0])), "nonfinite", r"'u\[0\]' .* got inf"),
    (dumps(wire(y=-math.inf)), "nonfinite", r"'y' \(yaw_rad\) must be finite; got -inf"),
    (dumps(wire(t=math.nan)), "nonfinite", r"'t' \(stamp_s\) must be finite"),
    (dumps(wire(V=math.nan)), "nonfinite", r"'V' \(v_share\) must be finite"),
    (encode_state(STATE).replace(b'"y":1.25', b'"y":1e999'), "nonfinite", r"'y' .* got inf"),
    (encode_state(STATE).replace(b'"y":1.25', b'"y":' + b"9" * 400), "nonfinite",
     r"'y' \(yaw_rad\) must fit a float; got an integer of 400 digits"),
]


@pytest.mark.parametrize(
    ("payload", "reason", "match"),
    BAD_MESSAGES,
    ids=[f"{i}-{reason}" for i, (_, reason, _) in enumerate(BAD_MESSAGES)],
)
def test_bad_messages_are_refused_with_a_reason_and_a_message_naming_the_field(
    payload, reason, match
):
    error = rejection(payload)
    assert error.reason == reason, str(error)
    assert error.args[0].startswith("state message: ")
    assert len(str(error)) < 300, "messages about hostile payloads must stay short"
    with pytest.raises(StateMessageError, match=match):
        decode_state(payload)


def test_a_sender_different_from_the_key_expression_is_refused_as_spoofed():
    error = rejection(encode_state(STATE), key_sender="uav-2")
    assert error.reason == "spoofed"
    assert "key expression's agent 'uav-2'; got 'uav-1'" in str(error)


def test_version_is_checked_before_the_keys_so_a_newer_schema_reads_as_version():
    assert rejection(dumps({"v": 2})).reason == "version"


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("pos_ned_m", (0.0, math.nan, 0.0), r"uav-1.*Out of range float values|p\[1\]"),
        ("sender", "bad id", r"'id' \(sender\) must match"),
        ("seq", -3, r"'sq' \(seq\)"),
        ("phase", "", r"'ph' \(phase\)"),
        ("vel_ned_m_s", (1.0, 2.0), r"'u' \(vel_ned_m_s\) .*got 2 items"),
    ],
)
def test_encode_refuses_what_peers_would_refuse(field, value, match):
    import dataclasses

    bad = dataclasses.replace(STATE, **{field: value})
    with pytest.raises(ValueError, match=match) as info:
        encode_state(bad)
    assert not isinstance(info.value, PeerMessageError), "our own misuse is not a remote error"


def test_valid_ids_are_the_mission_file_ids_up_to_64_characters():
    assert is_valid_id("uav_1-B")
    assert is_valid_id("x" * 64)
    for bad in ("", "x" * 65, "a/b", "a b", "é", "a*", "$a", "a#", "a?"):
        assert not is_valid_id(bad), bad


finite = st.floats(allow_nan=False, allow_infinity=False)
ids = st.from_regex(r"[A-Za-z0-9_-]{1,64}", fullmatch=True)
states = st.builds(
    AgentState,
    sender=ids,
    seq=st.integers(0, 2**53),
    stamp_s=finite,
    phase=st.from_regex(r"[A-Za-z0-9_-]{1,32}", fullmatch=True),
    pos_ned_m=st.tuples(finite, finite, finite),
    vel_ned_m_s=st.tuples(finite, finite, finite),
    yaw_rad=finite,
    v_share=st.floats(min_value=0.0, allow_nan=False, allow_infinity=False),
    degraded=st.booleans(),
)


@given(states)
def test_any_valid_state_survives_the_round_trip_bit_for_bit(state):
    back = decode_state(encode_state(state), key_sender=state.sender)
    assert back == state
    # Equality treats -0.0 as 0.0; the wire must keep the sign too.
    assert [math.copysign(1.0, x) for x in back.pos_ned_m] == [
        math.copysign(1.0, x) for x in state.pos_ned_m
    ]
