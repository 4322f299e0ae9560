"""MAVSDK's answers and names translated into the vehicle link's, and our messages into its.

Owns: the maps of MAVSDK's Action, Telemetry, Param and MavlinkDirect results onto
``CommandResult``; MAVSDK's flight modes onto ``FlightMode``; its status-text types onto
MAV_SEVERITY; its spelling of an endpoint; and the ``MavlinkMessage`` (JSON fields) that
``MavlinkDirect`` sends for us, with the fields from ``mavlink_codec``.

Must not: hold state, call into MAVSDK beyond building a ``MavlinkMessage`` (no plugins, no
system), start threads, log, or import pymavlink (``mavsdk_link`` loads none; the MAVLink
encodings come from the dialect-free ``mavlink_codec``).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

from mavsdk.plugins.action import ActionResult
from mavsdk.plugins.mavlink_direct import MavlinkDirectResult, MavlinkMessage
from mavsdk.plugins.param import ParamResult
from mavsdk.plugins.telemetry import FlightMode as MavsdkFlightMode
from mavsdk.plugins.telemetry import TelemetryResult

from swarmlink.transport.mavlink_codec import MAV_COMP_ID_AUTOPILOT1, command_result
from swarmlink.transport.vehicle_link import CommandResult, FlightMode, MavlinkEndpoint

__all__ = [
    "action_result",
    "direct_command_result",
    "direct_message",
    "flight_mode",
    "mavsdk_url",
    "param_result",
    "status_severity",
    "telemetry_result",
]

_MODES = {MavsdkFlightMode.RETURN_TO_LAUNCH: FlightMode.RTL, MavsdkFlightMode.FOLLOW_ME: FlightMode.FOLLOW_TARGET}


def mavsdk_url(endpoint: MavlinkEndpoint) -> str:
    """MAVSDK's spelling of an endpoint: ``udpin://HOST:PORT`` (bind) / ``udpout://HOST:PORT``."""
    return endpoint.url


#: What each MAVSDK result means to us; every result not named is FAILED. ActionResult's
#: COMMAND_DENIED* become DENIED (refined later from the ACK); the Param errors but TIMEOUT are
#: FAILED. (MAVSDK's results are IntEnums, so a plain int looks up the same.)
_ACTION_RESULTS = {
    ActionResult.SUCCESS: CommandResult.ACCEPTED,
    ActionResult.COMMAND_DENIED: CommandResult.DENIED,
    ActionResult.COMMAND_DENIED_LANDED_STATE_UNKNOWN: CommandResult.DENIED,
    ActionResult.COMMAND_DENIED_NOT_LANDED: CommandResult.DENIED,
    ActionResult.TIMEOUT: CommandResult.TIMEOUT,
    ActionResult.UNSUPPORTED: CommandResult.UNSUPPORTED,
}
_TELEMETRY_RESULTS = {
    TelemetryResult.SUCCESS: CommandResult.ACCEPTED,
    TelemetryResult.COMMAND_DENIED: CommandResult.DENIED,
    TelemetryResult.TIMEOUT: CommandResult.TIMEOUT,
    TelemetryResult.UNSUPPORTED: CommandResult.UNSUPPORTED,
}
_PARAM_RESULTS = {ParamResult.SUCCESS: CommandResult.ACCEPTED, ParamResult.TIMEOUT: CommandResult.TIMEOUT}


def action_result(result: Any) -> CommandResult:
    """ActionResult -> CommandResult (``_ACTION_RESULTS``)."""
    return _ACTION_RESULTS.get(result, CommandResult.FAILED)


def telemetry_result(result: Any) -> CommandResult:
    """TelemetryResult -> CommandResult (``_TELEMETRY_RESULTS``)."""
    return _TELEMETRY_RESULTS.get(result, CommandResult.FAILED)


def param_result(result: Any) -> CommandResult:
    """ParamResult -> CommandResult (``_PARAM_RESULTS``)."""
    return _PARAM_RESULTS.get(result, CommandResult.FAILED)


def direct_command_result(result: Any, ack: Any) -> CommandResult | None:
    """``MavlinkDirect.send_command``'s answer -> CommandResult, from the COMMAND_ACK's result
    when MAVSDK got one; None when that ACK's fields cannot be read (the caller counts it)."""
    if result == MavlinkDirectResult.TIMEOUT:
        return CommandResult.TIMEOUT
    if result != MavlinkDirectResult.SUCCESS:
        return CommandResult.FAILED
    try:
        return command_result(int(json.loads(ack.fields_json)["result"]))
    except (KeyError, TypeError, ValueError):
        return None


def flight_mode(mode: Any) -> FlightMode:
    """MAVSDK's Telemetry flight mode -> ``FlightMode`` (same names but two; UNKNOWN otherwise)."""
    try:
        return _MODES.get(mode) or FlightMode[MavsdkFlightMode(mode).name]
    except (KeyError, ValueError):
        return FlightMode.UNKNOWN


def status_severity(status_type: Any) -> int:
    """MAVSDK's StatusTextType -> MAV_SEVERITY: MAVSDK counts DEBUG 0 .. EMERGENCY 7, MAVLink
    the reverse.

    Raises:
        TypeError, ValueError: not a number (remote input: the caller counts it).
    """
    return 7 - int(status_type)


def direct_message(name: str, target_sysid: int, fields: Mapping[str, Any]) -> MavlinkMessage:
    """Message ``name`` with ``fields`` (common.xml names) to autopilot (``target_sysid``, 1),
    for ``MavlinkDirect``; MAVSDK fills in our ids."""
    return MavlinkMessage(name, 0, 0, target_sysid, MAV_COMP_ID_AUTOPILOT1, json.dumps(fields))
