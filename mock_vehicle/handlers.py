"""What the mock does with each incoming message (everything but the commands' meanings).

Owns target filtering (docs/px4-facts.md §1, §5: every handler checks target_system and
target_component, because MAVSDK sends everything to every remote), COMMAND_ACK addressing (to the sender only),
retransmission idempotence, setpoints, MANUAL_CONTROL, the parameter and mission protocols,
PING/TIMESYNC, GCS-heartbeat tracking and heartbeat forwarding between links.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import development as mavlink

from mock_vehicle import model
from mock_vehicle.geo import ALT_LIMIT_M, valid_lat_lon
from mock_vehicle.commands import (
    MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    MAV_CMD_REQUEST_PROTOCOL_VERSION,
    STATEFUL_COMMANDS,
    CommandArgs,
    execute_command,
)
from mock_vehicle.crc import crc16_mcrf4xx
from mock_vehicle.model import Result, Severity
from mock_vehicle.modes import MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
from mock_vehicle.offboard import SetpointRejected, decode_local_ned
from mock_vehicle.params import encode_param_value

if TYPE_CHECKING:
    from mock_vehicle.server import Link, MockVehicle

__all__ = ["RETRANSMIT_WINDOW_S", "dispatch"]

M = mavlink
Addr = tuple[str, int]
#: An identical command from the same sender within this window is a retransmission
#: (MAVSDK: 4 sends over 2 s, docs/px4-facts.md §4).
RETRANSMIT_WINDOW_S = 2.5
_BROADCAST_OK_COMMANDS = (MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, MAV_CMD_REQUEST_PROTOCOL_VERSION)


def _for_us(vehicle: MockVehicle, target_system: int, target_component: int,
            broadcast_ok: bool = False) -> bool:
    if target_component not in (0, 1):
        return False
    return target_system == vehicle.sysid or (broadcast_ok and target_system == 0)


def _src(msg: Any) -> tuple[int, int]:
    header = msg.get_header()
    return int(header.srcSystem), int(header.srcComponent)


def _ack(vehicle: MockVehicle, link: Link, addr: Addr, src: tuple[int, int], command: int,
         results: list[Result]) -> None:
    for result in results:
        link.send(M.MAVLink_command_ack_message(command, int(result), 0, 0, src[0], src[1]), addr)


def _on_command(vehicle: MockVehicle, link: Link, addr: Addr, msg: Any, now: float) -> None:
    is_int = msg.get_msgId() == M.MAVLINK_MSG_ID_COMMAND_INT
    command = int(msg.command)
    if not _for_us(vehicle, msg.target_system, msg.target_component,
                   broadcast_ok=command in _BROADCAST_OK_COMMANDS):
        return  # not ours: no ACK (PX4 v1.16)
    src = _src(msg)
    payload = bytes(msg.get_payload())
    key = (id(link), src[0], src[1])
    cached = vehicle.command_cache.get(key)
    if (command in STATEFUL_COMMANDS and cached is not None and cached[0] == payload
            and now - cached[1] <= RETRANSMIT_WINDOW_S):
        _ack(vehicle, link, addr, src, command, cached[2])  # a retransmission: same answer, no effect
        return
    args = CommandArgs.from_int(msg) if is_int else CommandArgs.from_long(msg)
    results = list(execute_command(vehicle, link, addr, src, args, now))
    if results and all(r is Result.ACCEPTED for r in results):
        vehicle.command_cache[key] = (payload, now, results)
    else:
        # a refused command changed nothing, so a resend (e.g. ARM after the cause was fixed)
        # must be evaluated again, as PX4 does
        vehicle.command_cache.pop(key, None)
    _ack(vehicle, link, addr, src, command, results)


def _on_set_mode(vehicle: MockVehicle, link: Link, addr: Addr, msg: Any, now: float) -> None:
    if msg.target_system != vehicle.sysid:
        return
    custom = int(msg.custom_mode)
    base = int(msg.base_mode)
    main, sub = (custom >> 16) & 0xFF, (custom >> 24) & 0xFF
    if not base & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        main = sub = 0
    result = vehicle.apply(model.SetMode(float(base), float(main), float(sub)), now)
    _ack(vehicle, link, addr, _src(msg), M.MAV_CMD_DO_SET_MODE, [result])


def _apply_setpoint(vehicle: MockVehicle, decoded: model.OffboardSetpoint | SetpointRejected,
                    now: float) -> None:
    if isinstance(decoded, SetpointRejected):
        vehicle.drop(f"setpoint_{decoded.reason}", now)
        if decoded.text is not None:
            vehicle.say_limited(decoded.reason, Severity.CRITICAL, decoded.text, now)
        return
    vehicle.apply(decoded, now)


_SETPOINT = M.MAVLink_set_position_target_local_ned_message
_SETPOINT_CRC_EXTRA = bytes((_SETPOINT.crc_extra,))


def setpoint_frame(data: bytes) -> Any | None:
    """The SET_POSITION_TARGET_LOCAL_NED in ``data`` if the datagram is exactly one whole,
    unsigned MAVLink 2 frame of it with a good CRC (how an agent sends its 20 Hz setpoints),
    decoded with one struct unpack into pymavlink's own message class; else None, and
    pymavlink's parser should read it (it also counts what is wrong with a bad frame)."""
    n = len(data) - 12
    unpacker = _SETPOINT.unpacker
    if (n < 1 or n > unpacker.size or data[0] != M.PROTOCOL_MARKER_V2 or data[1] != n or data[2]
            or data[7] != M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED or data[8] or data[9]):
        return None
    if crc16_mcrf4xx(_SETPOINT_CRC_EXTRA, crc16_mcrf4xx(data[1:10 + n])) != data[10 + n] | (data[11 + n] << 8):
        return None
    payload = data[10:10 + n]
    if n < unpacker.size:  # MAVLink 2 drops a payload's trailing zeros
        payload += bytes(unpacker.size - n)
    (t, x, y, z, vx, vy, vz, afx, afy, afz, yaw, yaw_rate, type_mask, target_system,
     target_component, frame) = unpacker.unpack(payload)
    return _SETPOINT(t, target_system, target_component, frame, type_mask, x, y, z, vx, vy, vz,
                     afx, afy, afz, yaw, yaw_rate)


def _on_local_ned(vehicle: MockVehicle, link: Link, addr: Addr, msg: Any, now: float) -> None:
    if not _for_us(vehicle, msg.target_system, msg.target_component, broadcast_ok=True):
        return
    if vehicle.params["MAV_FWDEXTSP"] == 0:
        vehicle.drop("setpoint_disabled", now)
        return
    decoded = decode_local_ned(
        int(msg.coordinate_frame), int(msg.type_mask), (msg.x, msg.y, msg.z),
        (msg.vx, msg.vy, msg.vz), (msg.afx, msg.afy, msg.afz), msg.yaw, msg.yaw_rate,
    )
    _apply_setpoint(vehicle, decoded, now)


_GLOBAL_SETPOINT_FRAMES = (
    M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
)


def _on_global_int(vehicle: MockVehicle, link: Link, addr: Addr, msg: Any, now: float) -> None:
    if not _for_us(vehicle, msg.target_system, msg.target_component, broadcast_ok=True):
        return
    if vehicle.params["MAV_FWDEXTSP"] == 0:
        vehicle.drop("setpoint_disabled", now)
        return
    name = "SET_POSITION_TARGET_GLOBAL_INT"
    frame = int(msg.coordinate_frame)
    if frame not in _GLOBAL_SETPOINT_FRAMES:
        _apply_setpoint(vehicle, SetpointRejected("frame", f"{name} coordinate frame {frame} unsupported"), now)
        return
    lat, lon, alt = msg.lat_int * 1e-7, msg.lon_int * 1e-7, float(msg.alt)
    if not msg.type_mask & 0x7:  # position used
        if not valid_lat_lon(lat, lon) or not (math.isfinite(alt) and abs(alt) <= ALT_LIMIT_M):
            vehicle.drop("setpoint_non_finite", now)
            return
    n, e = vehicle.origin.project(lat, lon)
    if frame == M.MAV_FRAME_GLOBAL_INT:
        down = vehicle.origin.alt_m - alt
    elif frame == M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT:
        down = vehicle.state.home_ned_m[2] - alt
    else:
        down = -alt  # flat terrain: above ground = above the origin
    decoded = decode_local_ned(
        M.MAV_FRAME_LOCAL_NED, int(msg.type_mask), (n, e, down), (msg.vx, msg.vy, msg.vz),
        (msg.afx, msg.afy, msg.afz), msg.yaw, msg.yaw_rate, message=name,
    )
    _apply_setpoint(vehicle, decoded, now)


def _on_attitude_target(vehicle: MockVehicle, link: Link, addr: Addr, msg: Any, now: float) -> None:
    if not _for_us(vehicle, msg.target_system, msg.target_component, broadcast_ok=True):
        return
    values = [*msg.q, msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate, msg.thrust]
    if not all(math.isfinite(v) for v in values):
        vehicle.drop("setpoint_non_finite", now)
        return
    # The mock has no attitude dynamics: an attitude setpoint is proof of life for offboard and
    # holds the vehicle where it is (zero velocity).
    vehicle.apply(model.OffboardSetpoint(vel_m_s=(0.0, 0.0, 0.0)), now)


def _on_manual_control(vehicle: MockVehicle, link: Link, addr: Addr, msg: Any, now: float) -> None:
    if msg.target != vehicle.sysid:
        return
    if any(abs(v) > 1000 for v in (msg.x, msg.y, msg.r)) or not 0 <= msg.z <= 1000:
        vehicle.drop("manual_control_range", now)
        return
    vehicle.apply(model.ManualControl(msg.x / 1000.0, msg.y / 1000.0, msg.z / 1000.0, msg.r / 1000.0), now)


def _on_heartbeat(vehicle: MockVehicle, link: Link, addr: Addr, msg: Any, now: float) -> None:
    if msg.type == M.MAV_TYPE_GCS:
        was_connected = link.gcs_connected
        link.gcs_seen_s = now
        link.gcs_connected = True
        if link.gcs_ever and not was_connected:
            vehicle.say(Severity.INFO, "GCS connection regained", now)
        link.gcs_ever = True
    raw = bytes(msg.get_msgbuf())
    for other in vehicle.links:  # PX4 forwards heartbeats between its links (-f)
        if other is not link and other.dests:
            other.send_bytes(raw)


def _param_value(vehicle: MockVehicle, name: str) -> Any:
    store = vehicle.params
    ptype = store.type_of(name)
    return M.MAVLink_param_value_message(
        name.encode("ascii"), encode_param_value(ptype, store[name]), ptype, len(store),
        store.index_of(name),
    )


def _param_name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).rstrip("\x00").strip()


def _on_param_request_list(vehicle: MockVehicle, link: Link, addr: Addr, msg: Any, now: float) -> None:
    if not _for_us(vehicle, msg.target_system, msg.target_component):
        return
    for name in vehicle.params:
        link.send(_param_value(vehicle, name), addr)


def _on_param_request_read(vehicle: MockVehicle, link: Link, addr: Addr, msg: Any, now: float) -> None:
    if not _for_us(vehicle, msg.target_system, msg.target_component):
        return
    if msg.param_index == -1:
        name: str | None = _param_name(msg.param_id)
        if name not in vehicle.params:
            name = None
    else:
        name = vehicle.params.name_at(int(msg.param_index))
    if name is None:
        vehicle.drop("param_unknown", now)  # PX4 does not answer; the client times out
        return
    link.send(_param_value(vehicle, name), addr)


def _on_param_set(vehicle: MockVehicle, link: Link, addr: Addr, msg: Any, now: float) -> None:
    if not _for_us(vehicle, msg.target_system, msg.target_component):
        return
    name = _param_name(msg.param_id)
    if not vehicle.params.set(name, int(msg.param_type), float(msg.param_value)):
        vehicle.drop("param_set_refused", now)  # unknown, wrong type or non-finite: no answer
        return
    reply = _param_value(vehicle, name)
    for each in vehicle.links:  # PX4 broadcasts a changed value on every link
        each.send(reply)
        if addr not in each.dests and each is link:
            each.send(reply, addr)


def _mission_target_ok(vehicle: MockVehicle, msg: Any) -> bool:
    return _for_us(vehicle, msg.target_system, msg.target_component)


def _on_mission_request_list(vehicle: MockVehicle, link: Link, addr: Addr, msg: Any, now: float) -> None:
    if _mission_target_ok(vehicle, msg):
        src = _src(msg)
        link.send(M.MAVLink_mission_count_message(src[0], src[1], 0, msg.mission_type), addr)


def _mission_ack(link: Link, addr: Addr, msg: Any, result: int) -> None:
    src = _src(msg)
    link.send(M.MAVLink_mission_ack_message(src[0], src[1], result, msg.mission_type), addr)


def _on_mission_clear_all(vehicle: MockVehicle, link: Link, addr: Addr, msg: Any, now: float) -> None:
    if _mission_target_ok(vehicle, msg):
        _mission_ack(link, addr, msg, M.MAV_MISSION_ACCEPTED)


def _on_mission_count(vehicle: MockVehicle, link: Link, addr: Addr, msg: Any, now: float) -> None:
    if _mission_target_ok(vehicle, msg):
        # An empty upload is a clear; anything else is refused cleanly (no mission support).
        _mission_ack(link, addr, msg, M.MAV_MISSION_ACCEPTED if msg.count == 0 else M.MAV_MISSION_UNSUPPORTED)


def _on_mission_stray(vehicle: MockVehicle, link: Link, addr: Addr, msg: Any, now: float) -> None:
    if _mission_target_ok(vehicle, msg):
        if msg.get_msgId() in (M.MAVLINK_MSG_ID_MISSION_REQUEST_INT, M.MAVLINK_MSG_ID_MISSION_REQUEST):
            _mission_ack(link, addr, msg, M.MAV_MISSION_INVALID_SEQUENCE)  # nothing to download
        else:
            _mission_ack(link, addr, msg, M.MAV_MISSION_UNSUPPORTED)


def _on_ping(vehicle: MockVehicle, link: Link, addr: Addr, msg: Any, now: float) -> None:
    if msg.target_system == 0 and msg.target_component == 0:
        src = _src(msg)
        link.send(M.MAVLink_ping_message(msg.time_usec, msg.seq, src[0], src[1]), addr)


def _on_timesync(vehicle: MockVehicle, link: Link, addr: Addr, msg: Any, now: float) -> None:
    if msg.tc1 == 0:
        now_ns = int(vehicle.model_time(now) * 1e9)
        link.send(M.MAVLink_timesync_message(now_ns, msg.ts1), addr)


def _ignore(vehicle: MockVehicle, link: Link, addr: Addr, msg: Any, now: float) -> None:
    return None


Handler = Callable[["MockVehicle", "Link", Addr, Any, float], None]

_HANDLERS: dict[int, Handler] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: _on_heartbeat,
    M.MAVLINK_MSG_ID_COMMAND_LONG: _on_command,
    M.MAVLINK_MSG_ID_COMMAND_INT: _on_command,
    M.MAVLINK_MSG_ID_SET_MODE: _on_set_mode,
    M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: _on_local_ned,
    M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT: _on_global_int,
    M.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET: _on_attitude_target,
    M.MAVLINK_MSG_ID_MANUAL_CONTROL: _on_manual_control,
    M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: _on_param_request_list,
    M.MAVLINK_MSG_ID_PARAM_REQUEST_READ: _on_param_request_read,
    M.MAVLINK_MSG_ID_PARAM_SET: _on_param_set,
    M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: _on_mission_request_list,
    M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL: _on_mission_clear_all,
    M.MAVLINK_MSG_ID_MISSION_COUNT: _on_mission_count,
    M.MAVLINK_MSG_ID_MISSION_ITEM_INT: _on_mission_stray,
    M.MAVLINK_MSG_ID_MISSION_ITEM: _on_mission_stray,
    M.MAVLINK_MSG_ID_MISSION_REQUEST_INT: _on_mission_stray,
    M.MAVLINK_MSG_ID_MISSION_REQUEST: _on_mission_stray,
    M.MAVLINK_MSG_ID_PING: _on_ping,
    M.MAVLINK_MSG_ID_TIMESYNC: _on_timesync,
}


def dispatch(vehicle: MockVehicle, link: Link, addr: Addr, msg: Any, now: float) -> None:
    """Handle one decoded message that arrived on ``link`` from ``addr``."""
    handler = _HANDLERS.get(msg.get_msgId(), _ignore)
    handler(vehicle, link, addr, msg, now)
