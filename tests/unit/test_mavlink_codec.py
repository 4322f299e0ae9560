"""MAVLink encoding of the vehicle link, with the dialect codec and no socket: endpoint URLs,
setpoint type masks, PX4 mode decoding and the bytewise INT32 parameter encoding.

The shared encodings live in ``mavlink_codec`` (no dialect: the MAVSDK backend loads it), the
dialect-bound ones in ``mavlink_dialect``; ``mavlink_link`` re-exports the names it had."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest
from pymavlink.dialects.v20 import development as M

from swarmlink.transport import mavlink_codec, mavlink_dialect, mavlink_link, vehicle_link
from swarmlink.transport.mavlink_codec import (
    command_long_params,
    command_result,
    decode_param_int32,
    decode_param_value,
    decode_px4_mode,
    encode_param_int32,
    mavlink_text,
    set_mode_params,
    setpoint_fields,
    time_boot_ms,
)
from swarmlink.transport.mavlink_dialect import setpoint_type_mask
from swarmlink.transport.mavlink_link import (
    BODY_VELOCITY_TYPE_MASK,
    NED_VELOCITY_TYPE_MASK,
    FlightMode,
    MavlinkEndpoint,
    parse_mavlink_url,
    px4_sitl_endpoint,
)


@pytest.mark.parametrize(
    ("url", "expected"),
    [
        ("udpin://0.0.0.0:14540", MavlinkEndpoint("udpin", "0.0.0.0", 14540)),
        ("udpout://127.0.0.1:14580", MavlinkEndpoint("udpout", "127.0.0.1", 14580)),
        ("udpin:127.0.0.1:14561", MavlinkEndpoint("udpin", "127.0.0.1", 14561)),
        ("udpout:localhost:14581", MavlinkEndpoint("udpout", "localhost", 14581)),
        ("udp://0.0.0.0:14540", MavlinkEndpoint("udpin", "0.0.0.0", 14540)),
        ("  udp://192.168.1.7:14550 ", MavlinkEndpoint("udpin", "192.168.1.7", 14550)),
    ],
)
def test_mavsdk_and_pymavlink_url_forms_parse(url, expected):
    assert parse_mavlink_url(url) == expected


@pytest.mark.parametrize("url", ["tcp://127.0.0.1:5760", "udpin://127.0.0.1", "udpin//127.0.0.1:1",
                                 "serial:/dev/ttyUSB0:57600", "udpout://127.0.0.1:0", "udpin://h:99999", "",
                                 # the mission's rule (one definition): no bare udp:, no stray
                                 # brackets in a host name, at most five port digits
                                 "udp:127.0.0.1:14540", "udpin://a]b:14540", "udpin://h:014540"])
def test_bad_urls_raise_value_error_naming_the_url(url):
    with pytest.raises(ValueError, match="mavlink URL") as info:
        parse_mavlink_url(url)
    assert repr(url) in str(info.value)


def test_endpoint_prints_in_pymavlink_form():
    assert str(parse_mavlink_url("udpin://127.0.0.1:14561")) == "udpin:127.0.0.1:14561"


@pytest.mark.parametrize("k", [0, 1, 7])
def test_px4_sitl_defaults_per_instance(k):
    endpoint, sysid = px4_sitl_endpoint(k)
    assert endpoint == MavlinkEndpoint("udpin", "0.0.0.0", 14540 + k)
    assert sysid == k + 1


def test_type_masks_match_the_numbers_in_the_px4_notes():
    assert setpoint_type_mask(velocity=True, yaw=True) == 0x9C7  # MAVSDK set_velocity_ned
    assert setpoint_type_mask(velocity=True) == 0xDC7
    assert setpoint_type_mask(position=True, yaw=True) == 0x9F8  # MAVSDK set_position_ned
    assert NED_VELOCITY_TYPE_MASK == BODY_VELOCITY_TYPE_MASK == 0x5C7


def test_the_backend_neutral_mask_literals_are_the_pymavlink_built_masks():
    # vehicle_link writes them as literals so the MAVSDK backend loads no dialect.
    assert vehicle_link.NED_VELOCITY_TYPE_MASK == setpoint_type_mask(velocity=True, yaw_rate=True)
    assert vehicle_link.BODY_VELOCITY_TYPE_MASK == setpoint_type_mask(velocity=True, yaw_rate=True)
    assert NED_VELOCITY_TYPE_MASK is vehicle_link.NED_VELOCITY_TYPE_MASK
    assert BODY_VELOCITY_TYPE_MASK is vehicle_link.BODY_VELOCITY_TYPE_MASK


def test_the_mav_result_literals_are_the_dialect_numbers():
    table = vehicle_link.MAV_RESULTS
    for name in ("ACCEPTED", "TEMPORARILY_REJECTED", "DENIED", "UNSUPPORTED", "FAILED"):
        assert table[getattr(M, f"MAV_RESULT_{name}")] is vehicle_link.CommandResult[name]
    assert table[6] is vehicle_link.CommandResult.CANCELLED  # common.xml; not in this dialect
    assert M.MAV_RESULT_IN_PROGRESS not in table  # not a final result
    assert len(table) == 6


def test_the_mavsdk_backend_loads_no_pymavlink():
    pytest.importorskip("mavsdk")
    probe = "import sys, swarmlink.transport.mavsdk_link; print('pymavlink' in sys.modules)"
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "False"


def test_the_shared_codec_loads_neither_pymavlink_nor_mavsdk():
    probe = ("import sys, swarmlink.transport.mavlink_codec; "
             "print(sorted(m for m in ('pymavlink', 'mavsdk') if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"


@pytest.mark.parametrize("name", [
    "MAV_COMP_ID_AUTOPILOT1", "MAV_COMP_ID_ONBOARD_COMPUTER", "MAV_FRAME_LOCAL_NED", "MAV_FRAME_BODY_NED",
    "MAV_CMD_NAV_LAND", "MAV_CMD_NAV_TAKEOFF", "MAV_CMD_DO_SET_MODE", "MAV_CMD_COMPONENT_ARM_DISARM",
    "MAV_MODE_FLAG_CUSTOM_MODE_ENABLED", "MAV_MODE_FLAG_SAFETY_ARMED", "MAV_PARAM_TYPE_INT32",
    "MAV_PARAM_TYPE_REAL32", "MAV_RESULT_IN_PROGRESS", "MAV_SEVERITY_WARNING",
])
def test_the_codec_literals_are_the_dialect_numbers(name):
    # mavlink_codec writes them as literals so the MAVSDK backend loads no dialect.
    assert getattr(mavlink_codec, name) == getattr(M, name)


def test_mavlink_link_re_exports_the_codec_names_it_had():
    for name in ("decode_px4_mode", "encode_param_int32", "decode_param_int32", "HEARTBEAT_LOST_S",
                 "SETPOINT_FRESH_S", "SET_MODE_FOLLOWUP_S"):
        assert getattr(mavlink_link, name) is getattr(mavlink_codec, name), name
    for name in ("setpoint_type_mask", "frames_to_decode"):
        assert getattr(mavlink_link, name) is getattr(mavlink_dialect, name), name
    for name in mavlink_link.__all__:
        assert hasattr(mavlink_link, name), name


def test_setpoint_fields_build_the_message_both_backends_send():
    v = [1.0, -0.5, 0.25]
    fields = setpoint_fields(time_boot_ms(12.3456, 10.0), 3, M.MAV_FRAME_BODY_NED, BODY_VELOCITY_TYPE_MASK,
                             v, 0.1)
    by_name = M.MAVLink_set_position_target_local_ned_message(**fields)
    positional = M.MAVLink_set_position_target_local_ned_message(
        2345, 3, 1, M.MAV_FRAME_BODY_NED, BODY_VELOCITY_TYPE_MASK,
        0.0, 0.0, 0.0, 1.0, -0.5, 0.25, 0.0, 0.0, 0.0, 0.0, 0.1)
    tx = M.MAVLink(None, srcSystem=3, srcComponent=191)
    assert by_name.pack(tx) == positional.pack(M.MAVLink(None, srcSystem=3, srcComponent=191))
    assert list(fields) == by_name.get_fieldnames()  # common.xml's order: MavlinkDirect's JSON too


def test_time_boot_ms_wraps_to_uint32():
    assert time_boot_ms(1.5, 1.0) == 500
    assert time_boot_ms(2**32 / 1000.0 + 2.0, 1.0) == 1000


def test_command_params_pad_with_nan_and_stop_at_seven():
    p = command_long_params((1, 2.5))
    assert p[:2] == [1.0, 2.5] and len(p) == 7 and all(math.isnan(x) for x in p[2:])
    with pytest.raises(ValueError, match="7 params; got 8"):
        command_long_params([0.0] * 8)


def test_set_mode_params_are_px4_main_and_sub_mode():
    assert set_mode_params(mavlink_codec.PX4_MAIN_AUTO, mavlink_codec.PX4_SUB_LOITER) == (1.0, 4.0, 3.0)
    assert set_mode_params(mavlink_codec.PX4_MAIN_OFFBOARD, 0) == (1.0, 6.0, 0.0)


def test_command_results_default_for_numbers_that_are_not_final():
    results = vehicle_link.CommandResult
    assert command_result(M.MAV_RESULT_TEMPORARILY_REJECTED) is results.TEMPORARILY_REJECTED
    assert command_result(M.MAV_RESULT_IN_PROGRESS) is results.FAILED
    assert command_result(99, results.DENIED) is results.DENIED


def test_param_values_and_texts_decode_as_pymavlink_hands_them_over():
    assert decode_param_value(M.MAV_PARAM_TYPE_INT32, encode_param_int32(5)) == 5.0
    assert decode_param_value(M.MAV_PARAM_TYPE_REAL32, 0.25) == 0.25
    assert mavlink_text(b"COM_OBL_RC_ACT\x00\x00") == mavlink_text("COM_OBL_RC_ACT") == "COM_OBL_RC_ACT"


def test_velocity_mask_uses_velocity_and_yaw_rate_only():
    mask = NED_VELOCITY_TYPE_MASK
    for ignored in ("X", "Y", "Z", "AX", "AY", "AZ", "YAW"):
        assert mask & getattr(M, f"POSITION_TARGET_TYPEMASK_{ignored}_IGNORE")
    for used in ("VX", "VY", "VZ", "YAW_RATE"):
        assert not mask & getattr(M, f"POSITION_TARGET_TYPEMASK_{used}_IGNORE")
    assert not mask & M.POSITION_TARGET_TYPEMASK_FORCE_SET


def test_setpoint_round_trips_through_the_dialect():
    tx = M.MAVLink(None, srcSystem=3, srcComponent=M.MAV_COMP_ID_ONBOARD_COMPUTER)
    msg = M.MAVLink_set_position_target_local_ned_message(
        1234, 3, 1, M.MAV_FRAME_LOCAL_NED, NED_VELOCITY_TYPE_MASK,
        0.0, 0.0, 0.0, 1.0, -0.5, 0.25, 0.0, 0.0, 0.0, 0.0, 0.0)
    rx = M.MAVLink(None)
    (decoded,) = rx.parse_buffer(msg.pack(tx))
    assert decoded.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert (decoded.coordinate_frame, decoded.type_mask) == (1, 0x5C7)
    assert (decoded.vx, decoded.vy, decoded.vz, decoded.yaw_rate) == (1.0, -0.5, 0.25, 0.0)
    assert (decoded.get_srcSystem(), decoded.get_srcComponent()) == (3, 191)


@pytest.mark.parametrize(
    ("base", "custom", "mode"),
    [
        (29, 50593792, FlightMode.HOLD),
        (157, 33816576, FlightMode.TAKEOFF),
        (145, 393216, FlightMode.OFFBOARD),
        (29, 84148224, FlightMode.RTL),
        (29, 100925440, FlightMode.LAND),
        (81, 196608, FlightMode.POSCTL),
        (29, 67371008, FlightMode.MISSION),
        (65, 327680, FlightMode.ACRO),
        (0, 393216, FlightMode.UNKNOWN),  # no CUSTOM_MODE_ENABLED: MAVSDK says UNKNOWN too
        (1, 0x07040000, FlightMode.UNKNOWN),  # AUTO sub 7 is reserved
    ],
)
def test_px4_custom_modes_decode_as_in_the_notes(base, custom, mode):
    assert decode_px4_mode(base, custom) is mode


@pytest.mark.parametrize("value", [0, 1, 5, -1, 10040, 2**31 - 1, -(2**31)])
def test_int32_params_travel_bytewise(value):
    wire = encode_param_int32(value)
    assert decode_param_int32(wire) == value
    if value == 5:
        assert wire != 5.0 and 0.0 < wire < 1e-40  # a denormal, not a cast


def test_int32_encoding_survives_the_param_set_wire():
    tx = M.MAVLink(None, srcSystem=1, srcComponent=191)
    msg = M.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", encode_param_int32(5), M.MAV_PARAM_TYPE_INT32)
    (decoded,) = M.MAVLink(None).parse_buffer(msg.pack(tx))
    assert decode_param_int32(decoded.param_value) == 5
    assert not math.isnan(decoded.param_value)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"target_sysid": 0}, r"target_sysid must be 1\.\.254; got 0"),
        ({"offboard_loss": "home"}, r"offboard_loss must be one of \['hold', 'land', 'rtl'\]; got 'home'"),
        ({"source_sysid": 4, "source_compid": 1}, r"must differ from the autopilot's"),
        ({"mission_origin": (95.0, 0.0, 0.0)}, r"latitude must be in \[-90, 90\]"),
    ],
)
def test_link_arguments_are_checked_before_any_socket_opens(kwargs, message):
    from swarmlink.transport.mavlink_link import MavlinkVehicleLink

    args = {"target_sysid": 4, "mission_origin": (47.4, 8.5, 488.0)} | kwargs
    sysid = args.pop("target_sysid")
    with pytest.raises(ValueError, match=message):
        MavlinkVehicleLink(parse_mavlink_url("udpout://127.0.0.1:9"), sysid, **args)


# --- skipping frames we never read, before pymavlink decodes them -------------------------

from swarmlink.transport.mavlink_frames import HEARTBEAT_ID, frame_at  # noqa: E402
from swarmlink.transport.mavlink_link import frames_to_decode  # noqa: E402


def _frame(msg, *, v1: bool = False, signed: bool = False) -> bytes:
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    if v1:
        mav.WIRE_PROTOCOL_VERSION = "1.0"
        return bytes(msg.pack(mav, force_mavlink1=True))
    if signed:
        mav.signing.secret_key = bytes(32)
        mav.signing.link_id = 1
        mav.signing.timestamp = 1
        mav.signing.sign_outgoing = True
    return bytes(msg.pack(mav))


def _decoded_ids(data: bytes) -> list[int]:
    mav = M.MAVLink(None)
    mav.robust_parsing = True
    return [m.get_msgId() for m in mav.parse_buffer(data) or [] if not isinstance(m, M.MAVLink_bad_data)]


POSITION = M.MAVLink_local_position_ned_message(1, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3)
SYS_STATUS = M.MAVLink_sys_status_message(0, 0, 0, 500, 12000, -1, -1, 0, 0, 0, 0, 0, 0)
HEARTBEAT = M.MAVLink_heartbeat_message(2, 12, 29, 0, 3, 3)


def test_a_datagram_of_only_unread_messages_is_not_decoded_at_all():
    assert frames_to_decode(_frame(SYS_STATUS)) is None


def test_unread_frames_are_cut_out_and_the_rest_decodes_intact():
    data = _frame(SYS_STATUS) + _frame(POSITION) + _frame(SYS_STATUS) + _frame(HEARTBEAT)
    kept = frames_to_decode(data)
    assert kept is not None
    assert _decoded_ids(kept) == [M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_HEARTBEAT]


def test_signed_and_mavlink1_frames_are_measured_right():
    skipped = _frame(SYS_STATUS, signed=True)
    assert skipped[2] & 0x01  # really signed: 13 more bytes than the header says
    data = skipped + _frame(POSITION, signed=True) + _frame(HEARTBEAT, v1=True)
    kept = frames_to_decode(data)
    assert kept == data[len(skipped):]
    assert _decoded_ids(kept) == [M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_HEARTBEAT]


def test_frame_at_reads_end_sysid_and_msgid_from_the_header_alone():
    v2, signed, v1 = _frame(HEARTBEAT), _frame(POSITION, signed=True), _frame(HEARTBEAT, v1=True)
    assert frame_at(v2) == (len(v2), 1, M.MAVLINK_MSG_ID_HEARTBEAT) and frame_at(v2)[1:] == (1, HEARTBEAT_ID)
    assert frame_at(signed) == (len(signed), 1, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    assert frame_at(v1) == (len(v1), 1, M.MAVLINK_MSG_ID_HEARTBEAT)
    assert frame_at(v2 + v1, len(v2)) == (len(v2) + len(v1), 1, M.MAVLINK_MSG_ID_HEARTBEAT)
    for cut in (b"", v2[:5], v2[:9], v2[:-1], v1[:-1], b"\x00" + v2):
        assert frame_at(cut) is None, cut


@pytest.mark.parametrize("data", [
    b"\x00\xffgarbage",                      # no magic: pymavlink must see it and count it
    _frame(POSITION)[:-3],                   # truncated
    _frame(SYS_STATUS) + b"\x01\x02",        # trailing bytes after a frame we would skip
])
def test_anything_that_is_not_whole_frames_goes_to_pymavlink_unchanged(data):
    assert frames_to_decode(data) == data
