"""MAVSDK's answers in the vehicle link's terms (swarmlink/transport/mavsdk_results.py), without
a vehicle: result maps, flight modes, status-text severities and the messages for MavlinkDirect."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("mavsdk")

from mavsdk.plugins.action import ActionResult  # noqa: E402
from mavsdk.plugins.mavlink_direct import MavlinkDirectResult  # noqa: E402
from mavsdk.plugins.param import ParamResult  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode as MavsdkFlightMode  # noqa: E402
from mavsdk.plugins.telemetry import StatusTextType, TelemetryResult  # noqa: E402

from swarmlink.transport import mavsdk_link  # noqa: E402
from swarmlink.transport.mavsdk_results import (  # noqa: E402
    action_result,
    direct_command_result,
    direct_message,
    flight_mode,
    mavsdk_url,
    param_result,
    status_severity,
    telemetry_result,
)
from swarmlink.transport.vehicle_link import CommandResult, FlightMode, parse_mavlink_url  # noqa: E402


def test_mavsdk_link_re_exports_mavsdk_url():
    assert mavsdk_link.mavsdk_url is mavsdk_url
    assert mavsdk_url(parse_mavlink_url("udpin:127.0.0.1:14561")) == "udpin://127.0.0.1:14561"


def test_denials_fold_to_denied_and_the_rest_to_failed():
    assert action_result(ActionResult.SUCCESS) is CommandResult.ACCEPTED
    for denied in (ActionResult.COMMAND_DENIED, ActionResult.COMMAND_DENIED_NOT_LANDED,
                   ActionResult.COMMAND_DENIED_LANDED_STATE_UNKNOWN):
        assert action_result(denied) is CommandResult.DENIED
    assert action_result(ActionResult.TIMEOUT) is CommandResult.TIMEOUT
    assert action_result(ActionResult.BUSY) is CommandResult.FAILED
    assert telemetry_result(TelemetryResult.COMMAND_DENIED) is CommandResult.DENIED
    assert telemetry_result(TelemetryResult.UNSUPPORTED) is CommandResult.UNSUPPORTED
    assert param_result(ParamResult.TIMEOUT) is CommandResult.TIMEOUT
    assert param_result(ParamResult.WRONG_TYPE) is CommandResult.FAILED


class _Ack:
    def __init__(self, fields_json: str) -> None:
        self.fields_json = fields_json


def test_a_direct_command_takes_the_ack_result_and_flags_an_unreadable_ack():
    assert direct_command_result(MavlinkDirectResult.SUCCESS, _Ack('{"result": 1}')) is (
        CommandResult.TEMPORARILY_REJECTED)
    assert direct_command_result(MavlinkDirectResult.SUCCESS, _Ack('{"result": 5}')) is CommandResult.FAILED
    assert direct_command_result(MavlinkDirectResult.SUCCESS, _Ack("{}")) is None
    assert direct_command_result(MavlinkDirectResult.TIMEOUT, None) is CommandResult.TIMEOUT


@pytest.mark.parametrize("mode", list(MavsdkFlightMode))
def test_every_mavsdk_flight_mode_has_a_name_of_ours(mode):
    mine = flight_mode(mode)
    expected = {"RETURN_TO_LAUNCH": FlightMode.RTL, "FOLLOW_ME": FlightMode.FOLLOW_TARGET,
                "RATTITUDE": FlightMode.UNKNOWN}.get(mode.name)
    assert mine is (expected or FlightMode[mode.name])


def test_status_text_types_count_the_other_way_from_mav_severity():
    assert status_severity(StatusTextType.EMERGENCY) == 0
    assert status_severity(StatusTextType.WARNING) == 4
    assert status_severity(StatusTextType.DEBUG) == 7


def test_direct_messages_go_to_the_autopilot_as_json():
    message = direct_message("COMMAND_LONG", 4, {"command": 400, "param1": None})
    assert (message.target_system_id, message.target_component_id) == (4, 1)
    assert message.message_name == "COMMAND_LONG"
    assert json.loads(message.fields_json) == {"command": 400, "param1": None}
