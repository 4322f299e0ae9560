"""COMMAND_LONG / COMMAND_INT handling: which MAV_CMD does what, and what it answers.

The facts are docs/px4-facts.md §5.

Owns the translation of a command's seven parameters into model commands (NaN-safe rounding,
AMSL altitudes into local down, lat/lon into local NED about the vehicle's origin) and the
stream-control and request commands the front end answers itself (``vehicle.send_requested``,
``link.set_interval``). It returns the list of
MAV_RESULTs to ACK (DO_SET_MODE gets two, as on PX4; an empty list means "no ACK").
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import development as mavlink

from mock_vehicle import model
from mock_vehicle.geo import ALT_LIMIT_M, valid_lat_lon
from mock_vehicle.model import Result
from mock_vehicle.modes import nan_safe_round

if TYPE_CHECKING:
    from mock_vehicle.server import Link, MockVehicle

__all__ = ["CommandArgs", "STATEFUL_COMMANDS", "execute_command"]

M = mavlink
NAN = float("nan")
INT32_MAX = 2**31 - 1
#: The bit pattern of a float NaN sent through COMMAND_INT's int32 x/y (PX4 answers DENIED).
NAN_AS_INT = 0x7FF80000

MAV_CMD_REQUEST_PROTOCOL_VERSION = 519
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
MAVLINK_MSG_ID_PROTOCOL_VERSION = 300

#: Commands whose effect a retransmission must not repeat (the server replays the ACK instead).
STATEFUL_COMMANDS = frozenset({
    M.MAV_CMD_COMPONENT_ARM_DISARM,
    M.MAV_CMD_DO_SET_MODE,
    M.MAV_CMD_NAV_TAKEOFF,
    M.MAV_CMD_NAV_LAND,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    M.MAV_CMD_DO_REPOSITION,
    M.MAV_CMD_DO_CHANGE_ALTITUDE,
    M.MAV_CMD_DO_SET_HOME,
    M.MAV_CMD_DO_FLIGHTTERMINATION,
    M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
})

_GLOBAL_AMSL_FRAMES = (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT)
_GLOBAL_REL_FRAMES = (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)


@dataclass(frozen=True)
class CommandArgs:
    """A command with COMMAND_LONG and COMMAND_INT normalised to seven float params."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    """p1..p7; for COMMAND_INT p5/p6 are x/y * 1e-7 (INT32_MAX -> NaN) and p7 is z."""
    frame: int | None = None
    """COMMAND_INT frame; None for COMMAND_LONG (altitudes are then AMSL)."""
    raw_xy: tuple[int, int] | None = None
    """COMMAND_INT x/y as sent."""

    @classmethod
    def from_long(cls, msg: object) -> CommandArgs:
        m: object = msg
        return cls(
            int(m.command),  # type: ignore[attr-defined]
            tuple(float(getattr(m, f"param{i}")) for i in range(1, 8)),  # type: ignore[arg-type]
        )

    @classmethod
    def from_int(cls, msg: object) -> CommandArgs:
        m: object = msg
        x, y = int(m.x), int(m.y)  # type: ignore[attr-defined]
        frame = int(m.frame)  # type: ignore[attr-defined]
        if frame == M.MAV_FRAME_MISSION:
            p5, p6 = float(x), float(y)
        else:
            p5 = NAN if x == INT32_MAX else x * 1e-7
            p6 = NAN if y == INT32_MAX else y * 1e-7
        p = (float(m.param1), float(m.param2), float(m.param3), float(m.param4),  # type: ignore[attr-defined]
             p5, p6, float(m.z))  # type: ignore[attr-defined]
        return cls(int(m.command), p, frame, (x, y))  # type: ignore[attr-defined]


def _unset(value: float) -> bool:
    return math.isnan(value)


def _amsl_to_down(vehicle: MockVehicle, alt: float, frame: int | None) -> float:
    """Local down [m] of an altitude given in the command's frame (NaN stays NaN)."""
    if not math.isfinite(alt):
        return NAN
    origin_alt = vehicle.origin.alt_m
    if frame in _GLOBAL_REL_FRAMES:
        return vehicle.state.home_ned_m[2] - alt
    return origin_alt - alt


def execute_command(vehicle: MockVehicle, link: Link, addr: tuple[str, int],
                    src: tuple[int, int], args: CommandArgs, now: float) -> Sequence[Result]:
    """Run one command for ``vehicle``; return the ACK results to send (possibly none)."""
    cmd = args.command
    p1, p2, p3, p4, p5, p6, p7 = args.params
    if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
        arm = nan_safe_round(p1, default=-1)
        force = nan_safe_round(p2) == model.FORCE_ARM_MAGIC
        if arm == 1:
            return [vehicle.apply(model.Arm(force=force), now)]
        if arm == 0:
            return [vehicle.apply(model.Disarm(force=force), now)]
        vehicle.say(model.Severity.ERROR, f"Unsupported ARM_DISARM param: {p1:.1f}", now)
        return []  # PX4 v1.16 sends no ACK here
    if cmd == M.MAV_CMD_DO_SET_MODE:
        # PX4: the MAVLink receiver ACKs at once, then the commander sends its real result.
        return [Result.ACCEPTED, vehicle.apply(model.SetMode(p1, p2, p3), now)]
    if cmd == M.MAV_CMD_NAV_TAKEOFF:
        if math.isfinite(p7) and abs(p7) > ALT_LIMIT_M:
            return [Result.DENIED]
        return [vehicle.apply(model.Takeoff(_amsl_to_down(vehicle, p7, args.frame)), now)]
    if cmd == M.MAV_CMD_NAV_LAND:
        return [vehicle.apply(model.Land(), now)]
    if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
        return [vehicle.apply(model.ReturnToLaunch(), now)]
    if cmd == M.MAV_CMD_DO_REPOSITION:
        return [_reposition(vehicle, args, now)]
    if cmd == M.MAV_CMD_DO_CHANGE_ALTITUDE:
        down = _amsl_to_down(vehicle, p1, args.frame)
        if not math.isfinite(down) or abs(p1) > ALT_LIMIT_M:
            return [Result.DENIED]
        return [vehicle.apply(model.Reposition((NAN, NAN, down)), now)]
    if cmd == M.MAV_CMD_DO_CHANGE_SPEED:
        return [Result.ACCEPTED]  # accepted as PX4's navigator does; the mock keeps its speeds
    if cmd == M.MAV_CMD_DO_SET_HOME:
        if nan_safe_round(p1) == 1:
            return [vehicle.apply(model.SetHome(None), now)]
        if not (valid_lat_lon(p5, p6) and math.isfinite(p7) and abs(p7) <= ALT_LIMIT_M):
            return [Result.DENIED]
        n, e = vehicle.origin.project(p5, p6)
        return [vehicle.apply(model.SetHome((n, e, vehicle.origin.alt_m - p7)), now)]
    if cmd == M.MAV_CMD_DO_FLIGHTTERMINATION:
        if math.isfinite(p1) and p1 > 0.5:
            return [vehicle.apply(model.Terminate(), now)]
        return [Result.ACCEPTED]
    if cmd == M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
        what = nan_safe_round(p1)
        if what == 0:
            return [Result.ACCEPTED]
        if what == 1:
            return [vehicle.apply(model.Reboot(), now)]
        return [Result.UNSUPPORTED]
    if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
        return [_set_message_interval(vehicle, link, args, now)]
    if cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
        msg_id = nan_safe_round(p1, default=-1)
        interval_s = link.interval_of(msg_id)
        interval_us = int(round(interval_s * 1e6)) if interval_s else 0
        vehicle.send_to(link, addr, M.MAVLink_message_interval_message(msg_id & 0xFFFF, interval_us))
        return [Result.ACCEPTED]
    if cmd == M.MAV_CMD_REQUEST_MESSAGE:
        msg_id = nan_safe_round(p1, default=-1)
        return [Result.ACCEPTED if vehicle.send_requested(link, addr, msg_id, now) else Result.DENIED]
    if cmd == MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
        if nan_safe_round(p1) != 1:
            return [Result.ACCEPTED]
        vehicle.send_requested(link, addr, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, now)
        return [Result.ACCEPTED]
    if cmd == MAV_CMD_REQUEST_PROTOCOL_VERSION:
        vehicle.send_requested(link, addr, MAVLINK_MSG_ID_PROTOCOL_VERSION, now)
        return [Result.ACCEPTED]
    if cmd == M.MAV_CMD_GET_HOME_POSITION:
        vehicle.send_requested(link, addr, M.MAVLINK_MSG_ID_HOME_POSITION, now)
        return [Result.ACCEPTED]
    return [Result.UNSUPPORTED]


def _reposition(vehicle: MockVehicle, args: CommandArgs, now: float) -> Result:
    p1, p2, _, p4, p5, p6, p7 = args.params
    if args.raw_xy == (NAN_AS_INT, NAN_AS_INT):
        return Result.DENIED
    if nan_safe_round(p2) != M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
        return Result.UNSUPPORTED  # PX4 needs CHANGE_MODE and knows no other flag
    if args.frame is not None and args.frame not in _GLOBAL_AMSL_FRAMES + _GLOBAL_REL_FRAMES:
        return Result.UNSUPPORTED
    for value in (p1, p4, p5, p6, p7):
        if math.isinf(value):
            return Result.DENIED
    if abs(p7) > ALT_LIMIT_M:
        return Result.DENIED
    if _unset(p5) or _unset(p6):
        north = east = NAN
    elif not valid_lat_lon(p5, p6):
        return Result.DENIED
    else:
        north, east = vehicle.origin.project(p5, p6)
    down = _amsl_to_down(vehicle, p7, args.frame)
    return vehicle.apply(model.Reposition((north, east, down), p4, p1), now)


def _set_message_interval(vehicle: MockVehicle, link: Link, args: CommandArgs, now: float) -> Result:
    p1, p2, p3, p4, _, _, p7 = args.params
    msg_id = nan_safe_round(p1, default=-1)
    for extra in (p3, p4, p7):
        if not (math.isnan(extra) or extra == 0.0):
            return Result.FAILED  # PX4: response target / instance parameters unsupported
    if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT or not math.isfinite(p2) or p2 > INT32_MAX:
        return Result.FAILED
    if msg_id not in vehicle.streamable_ids:
        return Result.FAILED
    if p2 < 0:
        link.set_interval(msg_id, None, now)
    elif p2 == 0:
        link.set_interval(msg_id, link.default_interval(msg_id), now)
    else:
        link.set_interval(msg_id, max(p2, 1000.0) * 1e-6, now)  # at most 1 kHz per message
    return Result.ACCEPTED
