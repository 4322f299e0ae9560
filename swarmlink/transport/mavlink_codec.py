"""The MAVLink encodings both vehicle-link backends share, as plain numbers and pure functions.

Owns: the common.xml numbers the backends send and read (frames, commands, flags, parameter
types), PX4's custom-mode numbers and their decoding into ``FlightMode``, PX4's bytewise INT32
parameter encoding, the fields of our SET_POSITION_TARGET_LOCAL_NED velocity setpoint, the
seven-param padding of a COMMAND_LONG, the MAV_RESULT -> ``CommandResult`` lookup, and the
PX4 / MAVSDK timings both backends keep (heartbeat loss, setpoint freshness, DO_SET_MODE's
second ACK). ``mavlink_link`` (pymavlink) and ``mavsdk_link`` (MAVSDK's ``MavlinkDirect``) both
encode from here, so the two put the same numbers on the wire.

Must not: import pymavlink or mavsdk (the MAVSDK backend loads this module, and
``tests/unit/test_mavlink_codec.py`` checks that it loads no pymavlink; the same file checks
every literal here against pymavlink's dialect), open sockets, start threads, sleep, log, or
keep state. Whatever needs the dialect (message classes, the frame filter, masks built from
pymavlink's constants) lives in ``mavlink_dialect.py``; the backend-neutral types (modes,
results, the type-mask literals, ``MAV_RESULTS``) in ``vehicle_link.py``.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from typing import Final

import numpy as np

from swarmlink.geo import Vec3
from swarmlink.transport.vehicle_link import MAV_RESULTS, CommandResult, FlightMode

__all__ = [
    "HEARTBEAT_LOST_S",
    "MAV_CMD_COMPONENT_ARM_DISARM",
    "MAV_CMD_DO_SET_MODE",
    "MAV_CMD_NAV_LAND",
    "MAV_CMD_NAV_TAKEOFF",
    "MAV_COMP_ID_AUTOPILOT1",
    "MAV_COMP_ID_ONBOARD_COMPUTER",
    "MAV_FRAME_BODY_NED",
    "MAV_FRAME_LOCAL_NED",
    "MAV_MODE_FLAG_CUSTOM_MODE_ENABLED",
    "MAV_MODE_FLAG_SAFETY_ARMED",
    "MAV_PARAM_TYPE_INT32",
    "MAV_PARAM_TYPE_REAL32",
    "MAV_RESULT_IN_PROGRESS",
    "MAV_SEVERITY_WARNING",
    "PX4_MAIN_AUTO",
    "PX4_MAIN_OFFBOARD",
    "PX4_SUB_LOITER",
    "SETPOINT_FRESH_S",
    "SET_MODE_FOLLOWUP_S",
    "check_param_name",
    "command_long_params",
    "command_result",
    "decode_param_int32",
    "decode_param_value",
    "decode_px4_mode",
    "encode_param_int32",
    "finite3",
    "mavlink_text",
    "set_mode_params",
    "setpoint_fields",
    "time_boot_ms",
]

# ---------------------------------------------------------------------------- common.xml numbers

MAV_COMP_ID_AUTOPILOT1: Final = 1
MAV_COMP_ID_ONBOARD_COMPUTER: Final = 191
MAV_FRAME_LOCAL_NED: Final = 1
MAV_FRAME_BODY_NED: Final = 8
MAV_CMD_NAV_LAND: Final = 21
MAV_CMD_NAV_TAKEOFF: Final = 22
MAV_CMD_DO_SET_MODE: Final = 176
MAV_CMD_COMPONENT_ARM_DISARM: Final = 400
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED: Final = 1
MAV_MODE_FLAG_SAFETY_ARMED: Final = 128
MAV_PARAM_TYPE_INT32: Final = 6
MAV_PARAM_TYPE_REAL32: Final = 9
MAV_RESULT_IN_PROGRESS: Final = 5
"""Not a final result (``MAV_RESULTS`` leaves it out): each backend extends its wait on it."""
MAV_SEVERITY_WARNING: Final = 4
"""STATUSTEXT severities up to this one (EMERGENCY 0 .. WARNING 4) are logged as warnings."""

# ---------------------------------------------------------------------------- timings both keep

#: MAVSDK declares a system lost after 3 s without HEARTBEAT; so do both backends.
HEARTBEAT_LOST_S = 3.0
#: A setpoint younger than this lets ``start_offboard`` ask for OFFBOARD (PX4 COM_OF_LOSS_T 1 s,
#: with margin for the command's own trip).
SETPOINT_FRESH_S = 0.5
#: A DO_SET_MODE second ACK (the commander's verdict, docs/px4-facts.md §14)
#: arrives within a few ms.
SET_MODE_FOLLOWUP_S = 0.5

# ---------------------------------------------------------------------------- PX4 custom modes

PX4_MAIN_AUTO: Final = 4
PX4_MAIN_OFFBOARD: Final = 6
PX4_SUB_LOITER: Final = 3
"""AUTO.LOITER, which MAVSDK and QGC call Hold."""

_MAIN_MODES = {1: FlightMode.MANUAL, 2: FlightMode.ALTCTL, 3: FlightMode.POSCTL, 5: FlightMode.ACRO,
               6: FlightMode.OFFBOARD, 7: FlightMode.STABILIZED, 10: FlightMode.TERMINATION}
_AUTO_SUB_MODES = {1: FlightMode.READY, 2: FlightMode.TAKEOFF, 3: FlightMode.HOLD, 4: FlightMode.MISSION,
                   5: FlightMode.RTL, 6: FlightMode.LAND, 8: FlightMode.FOLLOW_TARGET,
                   9: FlightMode.PRECLAND, 10: FlightMode.VTOL_TAKEOFF}


def decode_px4_mode(base_mode: int, custom_mode: int) -> FlightMode:
    """HEARTBEAT base_mode/custom_mode -> mode (``px4_custom_mode.h``; UNKNOWN without the flag)."""
    if not base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return FlightMode.UNKNOWN
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    if main == PX4_MAIN_AUTO:
        return _AUTO_SUB_MODES.get(sub, FlightMode.UNKNOWN)
    if main == 3 and sub == 1:
        return FlightMode.ORBIT
    return _MAIN_MODES.get(main, FlightMode.UNKNOWN)


def set_mode_params(main: int, sub: int) -> tuple[float, float, float]:
    """DO_SET_MODE param1..3 for PX4 mode ``main``.``sub``: CUSTOM_MODE_ENABLED, main, sub."""
    return float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub)


# ---------------------------------------------------------------------------- parameters


def encode_param_int32(value: int) -> float:
    """PX4's bytewise INT32 encoding: the int32's bytes read as the float field
    (docs/px4-facts.md §7)."""
    return float(struct.unpack("<f", struct.pack("<i", value))[0])


def decode_param_int32(wire: float) -> int:
    """Inverse of ``encode_param_int32``."""
    return int(struct.unpack("<i", struct.pack("<f", wire))[0])


def decode_param_value(param_type: int, wire: float) -> float:
    """A PARAM_VALUE's value: INT32 (type 6) decoded from the bytewise encoding, else ``wire``.

    Raises:
        OverflowError, struct.error: ``wire`` is not a float32 (remote input: the caller counts it).
    """
    return float(decode_param_int32(wire)) if param_type == MAV_PARAM_TYPE_INT32 else wire


def check_param_name(name: str) -> None:
    """Raises ValueError unless ``name`` fits PARAM_SET's param_id: 1..16 ASCII characters."""
    if not name or len(name) > 16 or not name.isascii():
        raise ValueError(f"parameter name must be 1..16 ASCII characters; got {name!r}")


# ---------------------------------------------------------------------------- commands


def command_long_params(params: Sequence[float]) -> list[float]:
    """COMMAND_LONG param1..7: ``params`` in order, the unused ones NaN ("unset" to PX4).

    Raises:
        ValueError: more than 7.
    """
    if len(params) > 7:
        raise ValueError(f"a COMMAND_LONG has 7 params; got {len(params)}")
    return [float(x) for x in params] + [math.nan] * (7 - len(params))


def command_result(mav_result: int, default: CommandResult = CommandResult.FAILED) -> CommandResult:
    """COMMAND_ACK.result -> ``CommandResult`` (``vehicle_link.MAV_RESULTS``); ``default`` for a
    number that is not a final MAV_RESULT (unknown, or IN_PROGRESS)."""
    return MAV_RESULTS.get(mav_result, default)


# ---------------------------------------------------------------------------- setpoints


def time_boot_ms(now_s: float, boot_s: float) -> int:
    """A message's time_boot_ms: milliseconds since the link started, wrapped to uint32."""
    return int((now_s - boot_s) * 1000.0) & 0xFFFFFFFF


def setpoint_fields(boot_ms: int, target_system: int, coordinate_frame: int, type_mask: int,
                    v: Vec3, yaw_rate: float) -> dict[str, int | float]:
    """SET_POSITION_TARGET_LOCAL_NED's fields, in the message's order, for one velocity setpoint.

    To the autopilot (compid 1); velocity ``v`` (3,) [m/s] in ``coordinate_frame``, ``yaw_rate``
    [rad/s]; position, acceleration and yaw 0 (``type_mask`` makes PX4 ignore them). The names
    are common.xml's: pymavlink's message constructor takes them as keywords, MAVSDK's
    ``MavlinkDirect`` as JSON.
    """
    return {"time_boot_ms": boot_ms, "target_system": target_system,
            "target_component": MAV_COMP_ID_AUTOPILOT1, "coordinate_frame": coordinate_frame,
            "type_mask": type_mask, "x": 0.0, "y": 0.0, "z": 0.0,
            "vx": float(v[0]), "vy": float(v[1]), "vz": float(v[2]),
            "afx": 0.0, "afy": 0.0, "afz": 0.0, "yaw": 0.0, "yaw_rate": yaw_rate}


def finite3(v: Vec3 | Sequence[float], what: str) -> Vec3:
    """``v`` as a (3,) float64 array; ValueError naming ``what`` unless 3 finite numbers."""
    arr = np.asarray(v, dtype=np.float64)
    if arr.shape != (3,) or not all(map(math.isfinite, arr.tolist())):
        raise ValueError(f"{what} must be 3 finite numbers (north, east, down) [m/s]; got {v!r}")
    return arr


# ---------------------------------------------------------------------------- text fields


def mavlink_text(raw: bytes | str) -> str:
    """A char[N] field (STATUSTEXT.text, PARAM_VALUE.param_id) as text, trailing NULs removed."""
    return (raw.decode("ascii", "replace") if isinstance(raw, bytes) else str(raw)).rstrip("\x00")
