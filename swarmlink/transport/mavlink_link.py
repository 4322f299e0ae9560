"""The vehicle link over MAVLink 2 with pymavlink as a codec: one PX4 vehicle, one UDP socket.

Dialect: pymavlink's ``development`` (``common`` plus CURRENT_MODE etc., which PX4 sends).

Owns: the MAVLink endpoint syntax, the command and parameter protocols (retries, ACK matching),
telemetry decoding into the mission frame, and the offboard setpoint encoding. This is the ONLY
module in swarmlink that talks to an autopilot with pymavlink (``px4_truth.py`` only reads SIH's
ground truth with it), and it uses it purely as a codec
(``parse_buffer`` / ``msg.pack``) over a socket it owns: no ``mavutil``, no threads, no sleeps
outside the explicit ``wait_*`` helpers.

Rules:

1. Nothing blocks. ``poll(now_s)`` drains the socket, updates telemetry, resolves commands and
   sends what is due (heartbeat, retries). Operations return a ``CommandHandle`` at once; its
   ``result`` changes from PENDING to a final ``CommandResult`` in a later ``poll``.
2. Remote input never raises: malformed frames, foreign system ids and unexpected ACKs are
   counted in ``drops`` and logged at most once per ``DROP_LOG_INTERVAL_S``.
3. We own the setpoint stream: a setpoint goes out only when the caller's control step calls
   ``send_velocity_ned`` / ``send_body_velocity``; nothing is ever resent from a timer. If the
   agent stops stepping, PX4's offboard-loss failsafe (COM_OBL_RC_ACT, set before arming) acts.
4. Frames: telemetry positions are mapped from the vehicle's local NED frame (about its
   GPS_GLOBAL_ORIGIN) into the mission frame; velocities pass unchanged (both are NED, see
   ``swarmlink.geo.LocalFrameMap``).
"""

from __future__ import annotations

import logging
import math
import socket
import struct
import time
from collections import Counter, deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import TracebackType
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import development as mavlink

from swarmlink.errors import VehicleLinkError, VehicleTimeoutError
from swarmlink.geo import GeodeticPoint, LocalFrameMap, Vec3, px4_local_to_geodetic
from swarmlink.transport.mavlink_frames import frame_at
from swarmlink.transport.vehicle_link import (
    BODY_VELOCITY_TYPE_MASK,
    FORCE_DISARM_MAGIC,
    NED_VELOCITY_TYPE_MASK,
    OFFBOARD_LOSS_ACTIONS,
    CommandHandle,
    TelemetryState,
    poll_until_done,
    CommandResult,
    FlightMode,
    LandedState,
    MAV_RESULTS,
    MavlinkEndpoint,
    VehicleTelemetry,
    parse_mavlink_url,
    px4_sitl_endpoint,
)

__all__ = [
    "COMMAND_RETRIES",
    "COMMAND_TIMEOUT_S",
    "BODY_VELOCITY_TYPE_MASK",
    "NED_VELOCITY_TYPE_MASK",
    "OFFBOARD_LOSS_ACTIONS",
    "CommandHandle",
    "CommandResult",
    "FlightMode",
    "LandedState",
    "MavlinkEndpoint",
    "MavlinkVehicleLink",
    "frames_to_decode",
    "VehicleTelemetry",
    "decode_px4_mode",
    "encode_param_int32",
    "decode_param_int32",
    "parse_mavlink_url",
    "px4_sitl_endpoint",
    "setpoint_type_mask",
]

log = logging.getLogger(__name__)
M = mavlink

#: MAVSDK's command timing (``mavlink_command_sender.cpp``): 0.5 s per try, 3 retries.
COMMAND_TIMEOUT_S = 0.5
COMMAND_RETRIES = 3
#: An IN_PROGRESS ACK extends the wait for the final one (MAVSDK: 3 s).
IN_PROGRESS_TIMEOUT_S = 3.0
HEARTBEAT_INTERVAL_S = 1.0
#: MAVSDK declares a system lost after 3 s without HEARTBEAT.
HEARTBEAT_LOST_S = 3.0
DROP_LOG_INTERVAL_S = 5.0
#: A setpoint younger than this lets ``start_offboard`` ask for OFFBOARD (PX4 COM_OF_LOSS_T 1 s,
#: with margin for the command's own trip).
SETPOINT_FRESH_S = 0.5
#: A DO_SET_MODE second ACK (the commander's verdict, docs/px4-facts.md §14)
#: arrives within a few ms.
SET_MODE_FOLLOWUP_S = 0.5


_PX4_MAIN_AUTO = 4
_PX4_MAIN_OFFBOARD = 6
_PX4_SUB_LOITER = 3
_MAV_AUTOPILOT_COMPID = M.MAV_COMP_ID_AUTOPILOT1

_HANDLED_IDS: frozenset[int] = frozenset({
    M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,
    M.MAVLINK_MSG_ID_HOME_POSITION, M.MAVLINK_MSG_ID_COMMAND_ACK, M.MAVLINK_MSG_ID_STATUSTEXT,
    M.MAVLINK_MSG_ID_PARAM_VALUE,
})
"""The messages ``_handle`` reads; frames of any other id are skipped before decoding."""


def frames_to_decode(data: bytes, wanted: frozenset[int] = _HANDLED_IDS) -> bytes | None:
    """``data`` without the frames of messages not in ``wanted``, or None when nothing in it is.

    PX4's onboard link streams about twice as many messages as we use (SYS_STATUS,
    GLOBAL_POSITION_INT, ATTITUDE_QUATERNION, ALTITUDE, ...), and pymavlink's decode is most of
    an agent's CPU, so whole frames are skipped by their header's message id. Anything that does
    not split cleanly into MAVLink 1/2 frames is returned unchanged for pymavlink to judge (and
    us to count).
    """
    keep: list[bytes] = []
    i, n, skipped = 0, len(data), False
    while i < n:
        frame = frame_at(data, i)
        if frame is None:
            return data
        end, _, msgid = frame
        if msgid in wanted:
            keep.append(data[i:end])
        else:
            skipped = True
        i = end
    if not skipped:
        return data
    return b"".join(keep) if keep else None

# ---------------------------------------------------------------------------- endpoints


# ---------------------------------------------------------------------------- codec helpers


def setpoint_type_mask(
    *, position: bool = False, velocity: bool = False, acceleration: bool = False,
    yaw: bool = False, yaw_rate: bool = False,
) -> int:
    """POSITION_TARGET_TYPEMASK that *uses* the named groups (a set bit means "ignore")."""
    groups = (
        (position, (M.POSITION_TARGET_TYPEMASK_X_IGNORE, M.POSITION_TARGET_TYPEMASK_Y_IGNORE,
                    M.POSITION_TARGET_TYPEMASK_Z_IGNORE)),
        (velocity, (M.POSITION_TARGET_TYPEMASK_VX_IGNORE, M.POSITION_TARGET_TYPEMASK_VY_IGNORE,
                    M.POSITION_TARGET_TYPEMASK_VZ_IGNORE)),
        (acceleration, (M.POSITION_TARGET_TYPEMASK_AX_IGNORE, M.POSITION_TARGET_TYPEMASK_AY_IGNORE,
                        M.POSITION_TARGET_TYPEMASK_AZ_IGNORE)),
        (yaw, (M.POSITION_TARGET_TYPEMASK_YAW_IGNORE,)),
        (yaw_rate, (M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,)),
    )
    mask = 0
    for used, bits in groups:
        if not used:
            for bit in bits:
                mask |= bit
    return mask


def encode_param_int32(value: int) -> float:
    """PX4's bytewise INT32 encoding: the int32's bytes read as the float field
    (docs/px4-facts.md §7)."""
    return float(struct.unpack("<f", struct.pack("<i", value))[0])


def decode_param_int32(wire: float) -> int:
    """Inverse of ``encode_param_int32``."""
    return int(struct.unpack("<i", struct.pack("<f", wire))[0])


_MAIN_MODES = {1: FlightMode.MANUAL, 2: FlightMode.ALTCTL, 3: FlightMode.POSCTL, 5: FlightMode.ACRO,
               6: FlightMode.OFFBOARD, 7: FlightMode.STABILIZED, 10: FlightMode.TERMINATION}
_AUTO_SUB_MODES = {1: FlightMode.READY, 2: FlightMode.TAKEOFF, 3: FlightMode.HOLD, 4: FlightMode.MISSION,
                   5: FlightMode.RTL, 6: FlightMode.LAND, 8: FlightMode.FOLLOW_TARGET,
                   9: FlightMode.PRECLAND, 10: FlightMode.VTOL_TAKEOFF}


def decode_px4_mode(base_mode: int, custom_mode: int) -> FlightMode:
    """HEARTBEAT base_mode/custom_mode -> mode (``px4_custom_mode.h``; UNKNOWN without the flag)."""
    if not base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return FlightMode.UNKNOWN
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    if main == _PX4_MAIN_AUTO:
        return _AUTO_SUB_MODES.get(sub, FlightMode.UNKNOWN)
    if main == 3 and sub == 1:
        return FlightMode.ORBIT
    return _MAIN_MODES.get(main, FlightMode.UNKNOWN)


# ---------------------------------------------------------------------------- the link


@dataclass
class _Outgoing:
    handle: CommandHandle
    message: Any
    timeout_s: float = COMMAND_TIMEOUT_S
    retries_left: int = COMMAND_RETRIES
    deadline_s: float = -math.inf
    after: CommandHandle | None = None
    """Send only once this handle is ACCEPTED (fail with its result otherwise)."""
    param: tuple[str, int, float] | None = None
    """PARAM_SET: (name, type, wire value) the echo must match; PARAM_REQUEST_READ: value NaN."""
    set_mode: bool = False


@dataclass
class _State(TelemetryState):
    origin_from_gps: bool = False


class MavlinkVehicleLink:
    """One PX4 vehicle over MAVLink 2 on a UDP socket we own.

    Identity: we send as (``source_sysid``, ``source_compid``), by default (target sysid, 191
    MAV_COMP_ID_ONBOARD_COMPUTER): an agent is the vehicle's companion, and MAVLink gives the
    components of one vehicle its system id (MAVROS talks to PX4 the same way: its sysid, compid
    240). That can't collide with another vehicle (each vehicle's autopilot is compid 1), nor
    with MAVSDK (245/190, which filters 255/190 as QGC), and it stays unique when N agents share
    one network: agent k is (k, 191). Our HEARTBEAT says
    MAV_TYPE_GCS (autopilot INVALID), as MAVSDK's default does: PX4 sends STATUSTEXT (arming
    denials, failsafe reasons, which we log) only to links that hear a GCS heartbeat, and the
    agent is the vehicle's only commanding peer, so PX4's data-link-loss logic should watch it.

    Args:
        endpoint: the socket: ``udpin`` binds and learns the vehicle's address from its first
            packet; ``udpout`` sends to the address and heartbeats from the start.
        target_sysid: the vehicle's MAVLink system id (its autopilot is compid 1).
        mission_origin: (lat_deg, lon_deg, alt_m AMSL) of the mission frame.
        clock: monotonic seconds, used by the ``wait_*`` helpers and for setpoint time stamps.
        source_sysid, source_compid: our identity (defaults above).
        offboard_loss: ``failsafe.offboard_loss``, set as COM_OBL_RC_ACT before arming.

    Raises:
        ValueError: a bad sysid, origin or offboard_loss.
        VehicleLinkError: the socket cannot be bound.
    """

    def __init__(
        self,
        endpoint: MavlinkEndpoint,
        target_sysid: int,
        *,
        mission_origin: tuple[float, float, float],
        clock: Callable[[], float] = time.monotonic,
        source_sysid: int | None = None,
        source_compid: int = M.MAV_COMP_ID_ONBOARD_COMPUTER,
        offboard_loss: str = "hold",
    ) -> None:
        if not 1 <= target_sysid <= 254:
            raise ValueError(f"target_sysid must be 1..254; got {target_sysid}")
        src_sys = target_sysid if source_sysid is None else source_sysid
        if not 1 <= src_sys <= 255 or not 1 <= source_compid <= 255:
            raise ValueError(f"source ids must be 1..255; got sysid {src_sys}, compid {source_compid}")
        if src_sys == target_sysid and source_compid == _MAV_AUTOPILOT_COMPID:
            raise ValueError("source (sysid, compid) must differ from the autopilot's (target_sysid, 1)")
        if offboard_loss not in OFFBOARD_LOSS_ACTIONS:
            raise ValueError(f"offboard_loss must be one of {sorted(OFFBOARD_LOSS_ACTIONS)}; got {offboard_loss!r}")
        self.endpoint = endpoint
        self.target_sysid = target_sysid
        self.source_sysid = src_sys
        self.source_compid = source_compid
        self.offboard_loss = offboard_loss
        self.mission_origin = GeodeticPoint(*mission_origin)
        self._clock = clock
        self._mav = M.MAVLink(None, srcSystem=src_sys, srcComponent=source_compid)
        self._mav.robust_parsing = True
        self._boot_s = clock()
        self._peer: tuple[str, int] | None = None
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if endpoint.mode == "udpin":
                self._sock.bind((endpoint.host, endpoint.port))
            else:
                self._peer = (socket.gethostbyname(endpoint.host), endpoint.port)
                self._sock.bind(("0.0.0.0", 0))
        except OSError as exc:
            self._sock.close()
            raise VehicleLinkError(f"cannot open {endpoint} for sysid {target_sysid}: {exc.strerror or exc}") from exc
        self._sock.setblocking(False)
        self._state = _State()
        self._snapshot: VehicleTelemetry | None = None
        self._queues: dict[tuple[str, int | str], deque[_Outgoing]] = {}
        self._set_mode_followup: tuple[CommandHandle, float] | None = None
        self._failsafe: CommandHandle | None = None
        self._last_heartbeat_sent_s = -math.inf
        self._link_up = False
        self.params: dict[str, float] = {}
        """Every PARAM_VALUE seen: name -> value (INT32 decoded)."""
        self.drops: Counter[str] = Counter()
        """Input dropped or send failures, by reason ("bad_crc", "foreign_sysid", ...)."""
        self._drops_logged: Counter[str] = Counter()
        self._last_drop_log_s = -math.inf
        self.status_texts: deque[tuple[float, int, str]] = deque(maxlen=50)
        """Recent STATUSTEXTs: (clock time [s], MAV_SEVERITY, text); PX4 splits texts > 50 chars."""
        self.setpoints_sent = 0
        self.last_setpoint_s = -math.inf
        self._streaming = False
        self._closed = False

    # ---- lifecycle

    def __enter__(self) -> MavlinkVehicleLink:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        """Send one zero-velocity (hold) setpoint if we were streaming, then close the socket."""
        if self._closed:
            return
        if self._streaming:
            self.send_velocity_ned(np.zeros(3))
        self._closed = True
        self._sock.close()

    @property
    def local_port(self) -> int:
        """The port our socket is bound to."""
        return int(self._sock.getsockname()[1])

    @property
    def peer(self) -> tuple[str, int] | None:
        """Where we send: the udpout address, or (udpin) the vehicle's address once heard."""
        return self._peer

    def link_up(self, now_s: float) -> bool:
        """A HEARTBEAT arrived within the last ``HEARTBEAT_LOST_S``."""
        return now_s - self._state.heartbeat_s < HEARTBEAT_LOST_S

    @property
    def telemetry(self) -> VehicleTelemetry:
        # Built once per change: the agent reads it every step, and a snapshot maps the
        # position through latitude/longitude.
        if self._snapshot is None:
            self._snapshot = self._state.snapshot()
        return self._snapshot

    @property
    def frame_map(self) -> LocalFrameMap | None:
        """The vehicle-local -> mission frame mapping, once the origin is known."""
        return self._state.frame_map

    # ---- the loop

    def poll(self, now_s: float) -> None:
        """Drain the socket, update telemetry and commands, send what is due. Never blocks."""
        if self._closed:
            raise VehicleLinkError(f"link to sysid {self.target_sysid} on {self.endpoint} is closed")
        for _ in range(1000):  # bounded: one poll must not starve the control loop
            try:
                data, addr = self._sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self._drop("recv_error", now_s)  # ICMP port unreachable surfaces here (udpout)
                continue
            self._receive(data, addr, now_s)
        up = self.link_up(now_s)
        if up != self._link_up:
            self._link_up = up
            if up:
                log.info("sysid %d: link up on %s (peer %s)", self.target_sysid, self.endpoint, self._peer)
            else:
                log.warning("sysid %d: no HEARTBEAT for %.1f s, link down", self.target_sysid, HEARTBEAT_LOST_S)
        if self._peer is not None and now_s - self._last_heartbeat_sent_s >= HEARTBEAT_INTERVAL_S:
            self._last_heartbeat_sent_s = now_s
            self._send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                                   M.MAV_STATE_ACTIVE, 3))
        self._service(now_s)
        if self.drops != self._drops_logged and now_s - self._last_drop_log_s >= DROP_LOG_INTERVAL_S:
            self._flush_drop_log(now_s)

    def _receive(self, data: bytes, addr: tuple[str, int], now_s: float) -> None:
        if self._peer is not None and addr != self._peer:
            # Like PX4, we lock onto the first sender (udpin) or our target (udpout): a stranger
            # can neither inject telemetry nor hijack the link.
            self._drop("foreign_address", now_s)
            return
        wanted = frames_to_decode(data)
        if wanted is None:
            return
        data = wanted
        mav = self._mav
        try:
            msgs = mav.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - robust parsing should not raise; a bad packet must not
            msgs = []      # take the link down whatever pymavlink does with it
            self._drop("parse_error", now_s)
        if mav.buf_len() > 0:
            self._drop("truncated", now_s)
        # A datagram carries whole frames: drop a partial one so it can't swallow the next
        # datagram (pymavlink's stream parser keeps it otherwise).
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = M.HEADER_LEN_V1 + 2
        for msg in msgs:
            if isinstance(msg, M.MAVLink_bad_data):
                self._drop("bad_crc" if "CRC" in str(msg.reason) else "bad_frame", now_s)
                continue
            if isinstance(msg, M.MAVLink_unknown):
                self._drop("unknown_message", now_s)
                continue
            header = msg.get_header()
            if header.srcSystem != self.target_sysid:
                self._drop("foreign_sysid", now_s)
                continue
            if header.srcComponent != _MAV_AUTOPILOT_COMPID:
                self._drop("foreign_compid", now_s)
                continue
            if self._peer is None:
                self._peer = addr  # udpin: the first frame from the autopilot names its address
            try:
                self._handle(msg, now_s)
            except (ValueError, TypeError, OverflowError, struct.error):
                self._drop("bad_values", now_s)  # e.g. an absurd origin latitude

    def _handle(self, msg: Any, now_s: float) -> None:
        s = self._state
        self._snapshot = None
        mid = msg.get_msgId()
        s.updated_s = now_s
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            s.heartbeat_s = now_s
            s.mode = decode_px4_mode(int(msg.base_mode), int(msg.custom_mode))
            s.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            s.system_status = int(msg.system_status)
        elif mid == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            s.position_s = now_s
            s.local_pos = np.array([msg.x, msg.y, msg.z], dtype=np.float64)
            s.vel = np.array([msg.vx, msg.vy, msg.vz], dtype=np.float64)
        elif mid == M.MAVLINK_MSG_ID_ATTITUDE:
            s.yaw_rad = float(msg.yaw)
        elif mid == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            try:
                s.landed = LandedState(int(msg.landed_state))
            except ValueError:
                self._drop("bad_values", now_s)
        elif mid == M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
            origin = GeodeticPoint(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
            self._set_origin(origin, from_gps=True)
        elif mid == M.MAVLINK_MSG_ID_HOME_POSITION and not s.origin_from_gps:
            home = GeodeticPoint(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
            # origin = the point whose local position is 0: step back from home by home's x, y, z
            back = px4_local_to_geodetic(np.array([-msg.x, -msg.y, -msg.z]), home)
            self._set_origin(back, from_gps=False)
        elif mid == M.MAVLINK_MSG_ID_COMMAND_ACK:
            self._on_ack(msg, now_s)
        elif mid == M.MAVLINK_MSG_ID_STATUSTEXT:
            raw = msg.text
            text = (raw.decode("ascii", "replace") if isinstance(raw, bytes) else str(raw)).rstrip("\x00").rstrip()
            self.status_texts.append((now_s, int(msg.severity), text))
            # PX4's transitions (arming denied, failsafe, landing detected): worth a line each
            log.log(logging.WARNING if msg.severity <= M.MAV_SEVERITY_WARNING else logging.INFO,
                    "sysid %d says: %s", self.target_sysid, text)
        elif mid == M.MAVLINK_MSG_ID_PARAM_VALUE:
            self._on_param_value(msg)

    def _set_origin(self, origin: GeodeticPoint, *, from_gps: bool) -> None:
        s = self._state
        self._snapshot = None
        old = s.frame_map
        if old is not None and old.vehicle_origin == origin:
            s.origin_from_gps = s.origin_from_gps or from_gps
            return
        s.frame_map = LocalFrameMap(origin, self.mission_origin)
        s.origin_from_gps = from_gps
        offset = s.frame_map.to_mission(np.zeros(3))
        log.info("sysid %d: local origin %.7f, %.7f, %.2f m (from %s) is at mission NED %s",
                 self.target_sysid, origin.lat_deg, origin.lon_deg, origin.alt_m,
                 "GPS_GLOBAL_ORIGIN" if from_gps else "HOME_POSITION", np.round(offset, 3))

    def _on_ack(self, msg: Any, now_s: float) -> None:
        if msg.target_system not in (0, self.source_sysid) or msg.target_component not in (0, self.source_compid):
            self._drop("ack_not_for_us", now_s)
            return
        command = int(msg.command)
        result = MAV_RESULTS.get(int(msg.result))
        queue = self._queues.get(("cmd", command))
        head = queue[0] if queue else None
        followup = self._set_mode_followup
        if command == M.MAV_CMD_DO_SET_MODE and followup is not None and now_s <= followup[1]:
            # PX4 ACKs DO_SET_MODE twice: the receiver at once, then the commander's verdict.
            # The first one resolved the handle (as MAVSDK); this is the second of that pair.
            self._set_mode_followup = None
            handle = followup[0]
            handle.followup_result = result or CommandResult.FAILED
            if result is not CommandResult.ACCEPTED:
                log.warning("sysid %d: %s: first ACK ACCEPTED, commander then said %s", self.target_sysid,
                            handle.description, handle.followup_result.value)
            return
        if head is None or head.handle.sends == 0 or queue is None:
            self._drop("unexpected_ack", now_s)
            return
        if int(msg.result) == M.MAV_RESULT_IN_PROGRESS:
            head.deadline_s = now_s + IN_PROGRESS_TIMEOUT_S
            head.retries_left = 0
            return
        queue.popleft()
        head.handle._finish(result or CommandResult.FAILED)
        if head.set_mode:
            self._set_mode_followup = (head.handle, now_s + SET_MODE_FOLLOWUP_S)
        if head.handle.result is not CommandResult.ACCEPTED:
            log.warning("sysid %d: %s -> %s", self.target_sysid, head.handle.description, head.handle.result.value)
        self._service(now_s)  # the next queued command for this id may go at once

    def _on_param_value(self, msg: Any) -> None:
        raw = msg.param_id
        name = (raw.decode("ascii", "replace") if isinstance(raw, bytes) else str(raw)).rstrip("\x00")
        ptype = int(msg.param_type)
        wire = float(msg.param_value)
        value = float(decode_param_int32(wire)) if ptype == M.MAV_PARAM_TYPE_INT32 else wire
        self.params[name] = value
        queue = self._queues.get(("param", name))
        if not queue:
            return
        head = queue[0]
        if head.handle.sends == 0 or head.param is None:
            return
        _, want_type, want_wire = head.param
        if not math.isnan(want_wire):  # PARAM_SET: the echo must be what we sent (MAVSDK does this)
            same = ptype == want_type and struct.pack("<f", wire) == struct.pack("<f", want_wire)
            if not same:
                return  # another client's value, or not applied yet: the retry will tell
        queue.popleft()
        head.handle.value = value
        head.handle._finish(CommandResult.ACCEPTED)

    def _service(self, now_s: float) -> None:
        for queue in self._queues.values():
            while queue:
                head = queue[0]
                if head.after is not None and not head.after.done:
                    break
                if head.after is not None and not head.after.ok:
                    queue.popleft()
                    head.handle._finish(head.after.result)
                    continue
                if head.handle.sends == 0 or now_s >= head.deadline_s:
                    if head.handle.sends > 0 and head.retries_left <= 0:
                        queue.popleft()
                        head.handle._finish(CommandResult.TIMEOUT)
                        log.warning("sysid %d: %s: no answer after %d sends", self.target_sysid,
                                    head.handle.description, head.handle.sends)
                        continue
                    if self._peer is None:
                        break  # udpin: nothing heard yet; the request waits (no send counted)
                    if head.handle.sends > 0:
                        head.retries_left -= 1
                    self._send(head.message)  # identical content each time; only seq differs
                    head.handle.sends += 1
                    head.deadline_s = now_s + head.timeout_s
                break

    # ---- sending

    def _send(self, msg: Any) -> bool:
        if self._peer is None or self._closed:
            return False
        buf = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) & 0xFF
        try:
            self._sock.sendto(buf, self._peer)
        except OSError:
            self.drops["send_error"] += 1
            return False
        return True

    def _enqueue(self, key: tuple[str, int | str], out: _Outgoing) -> CommandHandle:
        self._queues.setdefault(key, deque()).append(out)
        return out.handle

    def send_command(self, command_id: int, *params: float, after: CommandHandle | None = None,
                     description: str | None = None) -> CommandHandle:
        """Queue a COMMAND_LONG to the autopilot; unused params (up to 7) go as NaN.

        One command per id is in flight at a time (later ones queue, as in MAVSDK); each waits
        ``COMMAND_TIMEOUT_S`` for its ACK and is resent identically up to ``COMMAND_RETRIES`` times.

        Args:
            command_id: MAV_CMD.
            params: param1.. in order; NaN means "unset" to PX4.
            after: send only once this handle is ACCEPTED; otherwise finish with its result.
        """
        if len(params) > 7:
            raise ValueError(f"a COMMAND_LONG has 7 params; got {len(params)}")
        p = [float(x) for x in params] + [math.nan] * (7 - len(params))
        msg = M.MAVLink_command_long_message(self.target_sysid, _MAV_AUTOPILOT_COMPID, command_id, 0, *p)
        name = M.enums["MAV_CMD"][command_id].name if command_id in M.enums["MAV_CMD"] else "?"
        handle = CommandHandle(description or f"COMMAND_LONG {command_id} ({name.removeprefix('MAV_CMD_')})")
        out = _Outgoing(handle, msg, after=after, set_mode=command_id == M.MAV_CMD_DO_SET_MODE)
        return self._enqueue(("cmd", command_id), out)

    def set_param(self, name: str, value: int | float, *, after: CommandHandle | None = None) -> CommandHandle:
        """PARAM_SET; an ``int`` goes as INT32 (bytewise), a ``float`` as REAL32.

        ACCEPTED once PX4 echoes the same name, type and value in PARAM_VALUE; TIMEOUT otherwise
        (PX4 does not answer an unknown name or a type mismatch).
        """
        _check_param_name(name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise TypeError(f"parameter {name} value must be int or float; got {value!r}")
        if isinstance(value, int):
            if not -(2**31) <= value < 2**31:
                raise ValueError(f"parameter {name} INT32 value out of range; got {value}")
            ptype, wire = M.MAV_PARAM_TYPE_INT32, encode_param_int32(value)
            if decode_param_int32(wire) != value:
                # bit patterns of a signalling NaN do not survive a Python float (no PX4 param has one)
                raise ValueError(f"parameter {name} INT32 value cannot be encoded bytewise; got {value}")
        else:
            if not math.isfinite(value):
                raise ValueError(f"parameter {name} value must be finite; got {value}")
            ptype, wire = M.MAV_PARAM_TYPE_REAL32, float(value)
        msg = M.MAVLink_param_set_message(self.target_sysid, _MAV_AUTOPILOT_COMPID, name.encode("ascii"), wire, ptype)
        handle = CommandHandle(f"PARAM_SET {name}={value}")
        return self._enqueue(("param", name), _Outgoing(handle, msg, after=after, param=(name, ptype, wire)))

    def read_param(self, name: str) -> CommandHandle:
        """PARAM_REQUEST_READ by name; the handle's ``value`` holds the answer."""
        _check_param_name(name)
        msg = M.MAVLink_param_request_read_message(self.target_sysid, _MAV_AUTOPILOT_COMPID, name.encode("ascii"), -1)
        handle = CommandHandle(f"PARAM_REQUEST_READ {name}")
        return self._enqueue(("param", name), _Outgoing(handle, msg, param=(name, 0, math.nan)))

    # ---- high-level operations (each returns at once)

    def request_message_intervals(self) -> CommandHandle:
        """Ask for the streams the agent needs and for the origin (composite handle).

        LOCAL_POSITION_NED 30 Hz (position, velocity), ATTITUDE 20 Hz (yaw), EXTENDED_SYS_STATE
        2 Hz (landed state), GPS_GLOBAL_ORIGIN by REQUEST_MESSAGE. HOME_POSITION is requested
        too but not part of the result (PX4 DENIES it until home is set).
        """
        rates_hz = ((M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 30.0), (M.MAVLINK_MSG_ID_ATTITUDE, 20.0),
                    (M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 2.0))
        # p3..p6 NaN; p7 = 0: response target "the requester" (PX4 FAILs anything else)
        parts = [self.send_command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1e6 / hz, math.nan, math.nan,
                                   math.nan, math.nan, 0.0) for mid, hz in rates_hz]
        parts.append(self.request_message(M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN))
        self.request_message(M.MAVLINK_MSG_ID_HOME_POSITION)
        return CommandHandle("stream rates and origin", parts)

    def request_message(self, message_id: int) -> CommandHandle:
        """MAV_CMD_REQUEST_MESSAGE: PX4 sends the message, then ACKs (DENIED if it can't)."""
        return self.send_command(M.MAV_CMD_REQUEST_MESSAGE, float(message_id))

    def configure_failsafe(self) -> CommandHandle:
        """Set COM_OBL_RC_ACT from ``offboard_loss`` (once; later calls return the same handle).

        PX4's default (0, Position) cannot run without RC and ends in RTL, which would fly a
        vehicle whose agent died straight home through the formation.
        """
        if self._failsafe is None or (self._failsafe.done and not self._failsafe.ok):
            self._failsafe = self.set_param("COM_OBL_RC_ACT", OFFBOARD_LOSS_ACTIONS[self.offboard_loss])
        return self._failsafe

    def arm(self) -> CommandHandle:
        """Arm (400, p1 = 1), after COM_OBL_RC_ACT is confirmed (it is set first if needed)."""
        return self.send_command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, after=self.configure_failsafe())

    def disarm(self, force: bool = False) -> CommandHandle:
        """Disarm (400, p1 = 0); PX4 refuses in the air (TEMPORARILY_REJECTED) unless ``force``
        (p2 = 21196: motors off whatever the land detector says)."""
        if force:
            return self.send_command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, float(FORCE_DISARM_MAGIC),
                                     description="COMMAND_LONG 400 (forced disarm)")
        return self.send_command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)

    def takeoff(self, alt_amsl_m: float | None = None) -> CommandHandle:
        """NAV_TAKEOFF to ``alt_amsl_m`` [m AMSL]; None: PX4's MIS_TAKEOFF_ALT above the vehicle.

        All other params are NaN: a pymavlink-style 0 would be "0 m AMSL" to PX4.
        """
        alt = math.nan if alt_amsl_m is None else float(alt_amsl_m)
        if alt_amsl_m is not None and not math.isfinite(alt):
            raise ValueError(f"takeoff alt_amsl_m must be finite or None; got {alt_amsl_m}")
        nan = math.nan
        return self.send_command(M.MAV_CMD_NAV_TAKEOFF, nan, nan, nan, nan, nan, nan, alt)

    def start_offboard(self, now_s: float | None = None) -> CommandHandle:
        """DO_SET_MODE OFFBOARD (main 6), only right after a setpoint (else NO_SETPOINT, unsent).

        PX4 takes the first of its two ACKs (always ACCEPTED) as the answer only in MAVSDK; we
        do the same, and the commander's verdict lands in ``followup_result``.
        """
        now = self._clock() if now_s is None else now_s
        if now - self.last_setpoint_s > SETPOINT_FRESH_S:
            handle = CommandHandle("DO_SET_MODE OFFBOARD")
            handle._finish(CommandResult.NO_SETPOINT)
            return handle
        # After COM_OBL_RC_ACT, also when taking over an airborne vehicle that was never armed
        # by us: PX4's default offboard-loss action would otherwise be RTL.
        return self._set_mode(_PX4_MAIN_OFFBOARD, 0, "OFFBOARD", after=self.configure_failsafe())

    def hold(self) -> CommandHandle:
        """DO_SET_MODE AUTO.LOITER (Hold); also how to leave offboard (MAVSDK ``offboard.stop``)."""
        return self._set_mode(_PX4_MAIN_AUTO, _PX4_SUB_LOITER, "HOLD")

    def land(self) -> CommandHandle:
        """NAV_LAND at the current position (always accepted by PX4)."""
        return self.send_command(M.MAV_CMD_NAV_LAND)

    def return_to_launch(self) -> CommandHandle:
        """NAV_RETURN_TO_LAUNCH."""
        return self.send_command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH)

    def _set_mode(self, main: int, sub: int, name: str, after: CommandHandle | None = None) -> CommandHandle:
        return self.send_command(M.MAV_CMD_DO_SET_MODE, float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                                 float(main), float(sub), after=after, description=f"DO_SET_MODE {name}")

    # ---- setpoints

    def send_velocity_ned(self, vel_mission_ned_m_s: Vec3) -> bool:
        """Send one velocity setpoint: (3,) [m/s; mission NED = vehicle local NED].

        SET_POSITION_TARGET_LOCAL_NED, MAV_FRAME_LOCAL_NED, ``NED_VELOCITY_TYPE_MASK`` (velocity,
        yaw_rate 0: hold heading). Call once per control step, at >= 2 Hz while in offboard.

        Returns:
            False if it could not be sent (no peer yet, socket error).

        Raises:
            ValueError: not 3 finite numbers.
        """
        v = _finite3(vel_mission_ned_m_s, "vel_mission_ned_m_s")
        return self._send_setpoint(M.MAV_FRAME_LOCAL_NED, NED_VELOCITY_TYPE_MASK, v, 0.0)

    def send_body_velocity(self, forward_m_s: float, vertical_m_s: float, yaw_rate_rad_s: float,
                           right_m_s: float = 0.0) -> bool:
        """Send one unicycle setpoint: forward speed [m/s], down speed [m/s], yaw rate [rad/s].

        MAV_FRAME_BODY_NED (PX4 rotates it by the current yaw), vx forward, vy ``right_m_s``
        (0 for a unicycle; the agent's velocity-bias correction may need some), vz, yaw_rate.
        """
        v = _finite3(np.array([forward_m_s, right_m_s, vertical_m_s]), "body velocity")
        if not math.isfinite(yaw_rate_rad_s):
            raise ValueError(f"yaw_rate_rad_s must be finite; got {yaw_rate_rad_s}")
        return self._send_setpoint(M.MAV_FRAME_BODY_NED, BODY_VELOCITY_TYPE_MASK, v, float(yaw_rate_rad_s))

    def _send_setpoint(self, frame: int, type_mask: int, v: Vec3, yaw_rate: float) -> bool:
        now = self._clock()
        boot_ms = int((now - self._boot_s) * 1000.0) & 0xFFFFFFFF
        msg = M.MAVLink_set_position_target_local_ned_message(
            boot_ms, self.target_sysid, _MAV_AUTOPILOT_COMPID, frame, type_mask,
            0.0, 0.0, 0.0, float(v[0]), float(v[1]), float(v[2]), 0.0, 0.0, 0.0, 0.0, yaw_rate,
        )
        if not self._send(msg):
            self.drops["setpoint_unsent"] += 1
            return False
        self.setpoints_sent += 1
        self.last_setpoint_s = now
        self._streaming = True
        return True

    # ---- blocking helpers (tests, start-up)

    def wait_connected(self, timeout_s: float) -> VehicleTelemetry:
        """Poll until a HEARTBEAT from the autopilot and the vehicle's origin are known.

        Requests the streams and the origin once the vehicle is heard (again each second while
        the origin is missing).

        Raises:
            VehicleTimeoutError: "no HEARTBEAT from sysid 3 on udpin:127.0.0.1:14561 within 5.0 s"
                (or "no GPS_GLOBAL_ORIGIN ...").
        """
        start = self._clock()
        deadline = start + timeout_s
        requested = -math.inf
        while True:
            now = self._clock()
            self.poll(now)
            s = self._state
            if s.heartbeat_s > -math.inf:
                if s.frame_map is not None:
                    return self.telemetry
                if requested == -math.inf:
                    self.request_message_intervals()
                    requested = now
                elif now - requested >= 1.0:
                    self.request_message(M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
                    requested = now
            if now >= deadline:
                what = "HEARTBEAT" if s.heartbeat_s == -math.inf else "GPS_GLOBAL_ORIGIN or HOME_POSITION"
                raise VehicleTimeoutError(
                    f"no {what} from sysid {self.target_sysid} on {self.endpoint} within {timeout_s:.1f} s")
            time.sleep(0.005)

    def wait(self, handle: CommandHandle, timeout_s: float = 10.0) -> CommandResult:
        """Poll until ``handle`` is done; returns its result (TIMEOUT/FAILED are results).

        Raises:
            VehicleTimeoutError: the handle is still PENDING after ``timeout_s``.
        """
        return poll_until_done(self.poll, self._clock, handle, timeout_s, f"sysid {self.target_sysid}")

    # ---- input accounting

    def _drop(self, reason: str, now_s: float) -> None:
        self.drops[reason] += 1
        if now_s - self._last_drop_log_s >= DROP_LOG_INTERVAL_S:
            self._flush_drop_log(now_s)

    def _flush_drop_log(self, now_s: float) -> None:
        new = self.drops - self._drops_logged
        # foreign traffic is normal on a shared port; only malformed input is worth a warning
        level = logging.WARNING if any(k in new for k in ("bad_crc", "bad_frame", "parse_error", "truncated",
                                                            "bad_values")) else logging.DEBUG
        if new:
            log.log(level, "sysid %d: dropped input since last report: %s (totals %s)", self.target_sysid,
                    dict(new), dict(self.drops))
            self._drops_logged = Counter(self.drops)
        self._last_drop_log_s = now_s


def _check_param_name(name: str) -> None:
    if not name or len(name) > 16 or not name.isascii():
        raise ValueError(f"parameter name must be 1..16 ASCII characters; got {name!r}")


def _finite3(v: Vec3 | Sequence[float], what: str) -> Vec3:
    arr = np.asarray(v, dtype=np.float64)
    if arr.shape != (3,) or not all(map(math.isfinite, arr.tolist())):
        raise ValueError(f"{what} must be 3 finite numbers (north, east, down) [m/s]; got {v!r}")
    return arr
