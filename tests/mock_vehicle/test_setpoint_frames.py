"""The mock's own decoder of agents' setpoints (``handlers.setpoint_frame``) against pymavlink.

The mock reads a datagram that is one unsigned SET_POSITION_TARGET_LOCAL_NED with one struct
unpack instead of pymavlink's parser; anything it does not take, pymavlink reads as before. So
what it takes must be exactly what pymavlink would have made of the same bytes, and a damaged
frame must never be taken (pymavlink counts it as bad).
"""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import development as M

from mock_vehicle.handlers import setpoint_frame

FLOAT32 = st.floats(width=32, allow_nan=True, allow_infinity=True)
FIELDS = ("time_boot_ms", "target_system", "target_component", "coordinate_frame", "type_mask",
          "x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz", "yaw", "yaw_rate")


def packed(sysid: int, values: tuple, seq: int = 0) -> bytes:
    mav = M.MAVLink(None, srcSystem=sysid, srcComponent=191)
    mav.seq = seq
    return M.MAVLink_set_position_target_local_ned_message(*values).pack(mav)


def pymavlink_reads(data: bytes) -> list:
    return [m for m in M.MAVLink(None).parse_buffer(data) or []]


def same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


setpoint_values = st.tuples(
    st.integers(0, 2**32 - 1), st.integers(0, 255), st.integers(0, 255), st.integers(0, 255),
    st.integers(0, 2**16 - 1), *([FLOAT32] * 11))


@settings(max_examples=300, deadline=None)
@given(values=setpoint_values, sysid=st.integers(1, 255), seq=st.integers(0, 255))
def test_a_setpoint_reads_as_pymavlink_reads_it(values, sysid, seq):
    data = packed(sysid, values, seq)
    ours = setpoint_frame(data)
    theirs = pymavlink_reads(data)
    assert len(theirs) == 1 and theirs[0].get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert ours is not None and ours.get_msgId() == M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
    for name in FIELDS:
        assert same(getattr(ours, name), getattr(theirs[0], name)), name


def test_trailing_zeros_dropped_on_the_wire_read_as_zeros():
    """A velocity setpoint with no yaw rate, no frame and no targets (MAVLink 2 trims the
    payload's trailing zeros: the frame is shorter than the message)."""
    data = packed(1, (0, 0, 0, 0, 0, 0.0, 0.0, 0.0, 1.5, -0.5, 0.25, 0.0, 0.0, 0.0, 0.0, 0.0))
    assert data[1] < M.MAVLink_set_position_target_local_ned_message.unpacker.size
    ours = setpoint_frame(data)
    assert ours is not None
    assert (ours.vx, ours.vy, ours.vz, ours.yaw_rate, ours.coordinate_frame) == (1.5, -0.5, 0.25, 0.0, 0)


@settings(max_examples=300, deadline=None)
@given(values=setpoint_values, at=st.integers(0, 200), flip=st.integers(1, 255))
def test_a_damaged_setpoint_is_never_taken_unless_pymavlink_takes_it_the_same(values, at, flip):
    data = bytearray(packed(7, values))
    data[at % len(data)] ^= flip
    ours = setpoint_frame(bytes(data))
    if ours is None:
        return  # pymavlink reads it (and counts what is wrong with it)
    theirs = [m for m in pymavlink_reads(bytes(data)) if not isinstance(m, M.MAVLink_bad_data)]
    assert len(theirs) == 1 and theirs[0].get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    for name in FIELDS:
        assert same(getattr(ours, name), getattr(theirs[0], name)), name


def test_other_frames_are_left_to_pymavlink():
    mav = M.MAVLink(None, srcSystem=1, srcComponent=191)
    heartbeat = M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mav)
    setpoint = packed(1, (0, 1, 1, 1, 0, *([0.5] * 11)))
    signed_flag = bytearray(setpoint)
    signed_flag[2] = M.MAVLINK_IFLAG_SIGNED
    from pymavlink.dialects.v10 import common as v1

    version_1 = v1.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, 1, 0, *([0.5] * 11)).pack(v1.MAVLink(None, srcSystem=1, srcComponent=191))
    for data in (heartbeat, setpoint + heartbeat, setpoint[:-1], bytes(signed_flag), version_1,
                 b"", b"\xfd"):
        assert setpoint_frame(data) is None, data
