"""The vehicle link over MAVLink 2 with pymavlink as a codec: one PX4 vehicle, one UDP socket.

Dialect: pymavlink's ``development`` (``common`` plus CURRENT_MODE etc., which PX4 sends).

Owns: the socket and the link's identity on it, telemetry decoding into the mission frame, the
heartbeat, the offboard setpoints, the PX4 operations (arm, takeoff, offboard, ...) and the
drop accounting. This and the modules below are the ONLY ones in swarmlink that talk to an
autopilot with pymavlink (``px4_truth.py`` only reads SIH's ground truth with it), and they use
it purely as a codec (``parse_buffer`` / ``msg.pack``) over a socket this module owns: no
``mavutil``, no threads, no sleeps outside the explicit ``wait_*`` helpers.

Where the rest lives (this module re-exports every name it had, so no import changes):

- ``mavlink_codec.py``: the encodings both backends share, without a dialect (PX4 modes, the
  bytewise INT32 parameters, the setpoint's fields, MAVLink numbers, timings);
- ``mavlink_dialect.py``: what needs pymavlink's dialect (``M``, ``setpoint_type_mask``,
  ``frames_to_decode``);
- ``mavlink_commands.py``: the command and parameter protocol (``CommandQueues``: queues,
  retries, ACK and PARAM_VALUE matching);
- ``vehicle_link.py``: the interface and types both backends implement.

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
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Any

import numpy as np

from pymavlink.generator.mavcrc import x25crc

from swarmlink.errors import VehicleLinkError, VehicleTimeoutError
from swarmlink.geo import GeodeticPoint, LocalFrameMap, Vec3, px4_local_to_geodetic
from swarmlink.transport.mavlink_codec import (
    HEARTBEAT_LOST_S,
    MAV_COMP_ID_AUTOPILOT1,
    PX4_MAIN_AUTO,
    PX4_MAIN_OFFBOARD,
    PX4_SUB_LOITER,
    SET_MODE_FOLLOWUP_S,
    SETPOINT_FRESH_S,
    decode_param_int32,
    decode_param_value,
    decode_px4_mode,
    encode_param_int32,
    finite3,
    mavlink_text,
    set_mode_params,
    setpoint_fields,
    time_boot_ms,
)
from swarmlink.transport.mavlink_commands import (
    COMMAND_RETRIES,
    COMMAND_TIMEOUT_S,
    IN_PROGRESS_TIMEOUT_S,
    CommandQueues,
)
from swarmlink.transport.mavlink_dialect import M, frames_to_decode, setpoint_type_mask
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
    MavlinkEndpoint,
    VehicleTelemetry,
    parse_mavlink_url,
    px4_sitl_endpoint,
)

__all__ = [
    "COMMAND_RETRIES",
    "COMMAND_TIMEOUT_S",
    "DROP_LOG_INTERVAL_S",
    "HEARTBEAT_INTERVAL_S",
    "HEARTBEAT_LOST_S",
    "IN_PROGRESS_TIMEOUT_S",
    "SETPOINT_FRESH_S",
    "SET_MODE_FOLLOWUP_S",
    "BODY_VELOCITY_TYPE_MASK",
    "NED_VELOCITY_TYPE_MASK",
    "OFFBOARD_LOSS_ACTIONS",
    "UNREAD_STREAMS",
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

HEARTBEAT_INTERVAL_S = 1.0
DROP_LOG_INTERVAL_S = 5.0

_V2_MAGIC = 0xFD
_STREAM_DECODERS: dict[int, tuple[bytes, struct.Struct]] = {
    msg.id: (bytes((msg.crc_extra,)), msg.unpacker)
    for msg in (M.MAVLink_local_position_ned_message, M.MAVLink_attitude_message)
}
"""``_receive_stream``'s messages: their CRC_EXTRA and wire layout (uint32 time_boot_ms, then six
float32: x, y, z, vx, vy, vz or roll, pitch, yaw and their rates), from pymavlink's dialect."""

UNREAD_STREAMS: tuple[int, ...] = (
    M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_GPS_RAW_INT, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
    M.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT, M.MAVLINK_MSG_ID_RC_CHANNELS, M.MAVLINK_MSG_ID_VFR_HUD,
    M.MAVLINK_MSG_ID_ATTITUDE_TARGET, M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    M.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT, M.MAVLINK_MSG_ID_HIGHRES_IMU,
    M.MAVLINK_MSG_ID_TIMESYNC, M.MAVLINK_MSG_ID_ALTITUDE, M.MAVLINK_MSG_ID_WIND_COV,
    M.MAVLINK_MSG_ID_ODOMETRY,
)
"""PX4's ONBOARD-mode streams at 5 Hz or more that this backend never reads (docs/px4-facts.md
§3; PX4: mavlink_main.cpp configure_streams_to_default): up to about 300 messages a second at
PX4's default rates (a stream sends only when its data changed), 50 on the mock, each a datagram
the agent receives and drops. Stopped only with
``trim_streams``: PX4's rates are per link, so another program on the same link would lose them."""


# ---------------------------------------------------------------------------- the link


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
        trim_streams: bool = False,
    ) -> None:
        if not 1 <= target_sysid <= 254:
            raise ValueError(f"target_sysid must be 1..254; got {target_sysid}")
        src_sys = target_sysid if source_sysid is None else source_sysid
        if not 1 <= src_sys <= 255 or not 1 <= source_compid <= 255:
            raise ValueError(f"source ids must be 1..255; got sysid {src_sys}, compid {source_compid}")
        if src_sys == target_sysid and source_compid == MAV_COMP_ID_AUTOPILOT1:
            raise ValueError("source (sysid, compid) must differ from the autopilot's (target_sysid, 1)")
        if offboard_loss not in OFFBOARD_LOSS_ACTIONS:
            raise ValueError(f"offboard_loss must be one of {sorted(OFFBOARD_LOSS_ACTIONS)}; got {offboard_loss!r}")
        self.endpoint = endpoint
        self.target_sysid = target_sysid
        self.source_sysid = src_sys
        self.source_compid = source_compid
        self.offboard_loss = offboard_loss
        self.trim_streams = trim_streams
        """Also turn off ``UNREAD_STREAMS`` when asking for the streams (the link is ours alone)."""
        self.stream_trims: list[CommandHandle] = []
        """The requests that stopped ``UNREAD_STREAMS`` (with ``trim_streams``), latest first asked."""
        self.unread_datagrams = 0
        """Datagrams from the autopilot that held only messages this backend does not read."""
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
        self._commands = CommandQueues(target_sysid, src_sys, source_compid, send=self._send,
                                       ready=lambda: self._peer is not None, drop=self._drop)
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
        self._commands.service(now_s)
        if self.drops != self._drops_logged and now_s - self._last_drop_log_s >= DROP_LOG_INTERVAL_S:
            self._flush_drop_log(now_s)

    def _receive(self, data: bytes, addr: tuple[str, int], now_s: float) -> None:
        if self._peer is not None and addr != self._peer:
            # Like PX4, we lock onto the first sender (udpin) or our target (udpout): a stranger
            # can neither inject telemetry nor hijack the link.
            self._drop("foreign_address", now_s)
            return
        if self._receive_stream(data, addr, now_s):
            return
        wanted = frames_to_decode(data)
        if wanted is None:
            self.unread_datagrams += 1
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
            if header.srcComponent != MAV_COMP_ID_AUTOPILOT1:
                self._drop("foreign_compid", now_s)
                continue
            if self._peer is None:
                self._peer = addr  # udpin: the first frame from the autopilot names its address
            try:
                self._handle(msg, now_s)
            except (ValueError, TypeError, OverflowError, struct.error):
                self._drop("bad_values", now_s)  # e.g. an absurd origin latitude

    def _receive_stream(self, data: bytes, addr: tuple[str, int], now_s: float) -> bool:
        """The datagrams that are most of the telemetry (LOCAL_POSITION_NED at 30 Hz, ATTITUDE at
        20 Hz: one unsigned MAVLink 2 frame each, as PX4 sends them), checked and decoded here
        with one struct unpack; pymavlink's parser costs ~20x more per frame in Python. False
        for anything else, which ``_receive`` hands to pymavlink: the same checks and outcome,
        a frame that fails its CRC is counted as ``bad_crc`` either way."""
        n = len(data) - 12
        if n < 1 or data[0] != _V2_MAGIC or data[1] != n or data[2]:  # one whole unsigned v2 frame
            return False
        msg_id = data[7] | (data[8] << 8) | (data[9] << 16)
        spec = _STREAM_DECODERS.get(msg_id)
        if spec is None or n > spec[1].size:
            return False
        crc_extra, unpacker = spec
        crc = x25crc(data[1:10 + n])
        crc.accumulate(crc_extra)
        if crc.crc != data[10 + n] | (data[11 + n] << 8):
            self._drop("bad_crc", now_s)
            return True
        if data[5] != self.target_sysid:
            self._drop("foreign_sysid", now_s)
            return True
        if data[6] != MAV_COMP_ID_AUTOPILOT1:
            self._drop("foreign_compid", now_s)
            return True
        if self._peer is None:
            self._peer = addr
        payload = data[10:10 + n]
        if n < unpacker.size:  # MAVLink 2 drops a payload's trailing zeros
            payload += bytes(unpacker.size - n)
        _, a, b, c, d, e, f = unpacker.unpack(payload)
        s = self._state
        self._snapshot = None
        s.updated_s = now_s
        if msg_id == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            s.position_s = now_s
            s.local_pos = np.array((a, b, c), dtype=np.float64)
            s.vel = np.array((d, e, f), dtype=np.float64)
        else:
            s.yaw_rad = c
        return True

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
            self._commands.on_ack(msg, now_s)
        elif mid == M.MAVLINK_MSG_ID_STATUSTEXT:
            text = mavlink_text(msg.text).rstrip()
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

    def _on_param_value(self, msg: Any) -> None:
        name = mavlink_text(msg.param_id)
        ptype = int(msg.param_type)
        wire = float(msg.param_value)
        value = decode_param_value(ptype, wire)
        self.params[name] = value
        self._commands.on_param_value(name, ptype, wire, value)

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

    def send_command(self, command_id: int, *params: float, after: CommandHandle | None = None,
                     description: str | None = None, quiet: bool = False) -> CommandHandle:
        """Queue a COMMAND_LONG to the autopilot; unused params (up to 7) go as NaN.

        One command per id is in flight at a time (later ones queue, as in MAVSDK); each waits
        ``COMMAND_TIMEOUT_S`` for its ACK and is resent identically up to ``COMMAND_RETRIES`` times
        (``CommandQueues.send_command``).

        Args:
            command_id: MAV_CMD.
            params: param1.. in order; NaN means "unset" to PX4.
            after: send only once this handle is ACCEPTED; otherwise finish with its result.
            quiet: log a refusal or timeout at DEBUG (a request that may not apply here).
        """
        return self._commands.send_command(command_id, *params, after=after, description=description,
                                           quiet=quiet)

    def set_param(self, name: str, value: int | float, *, after: CommandHandle | None = None) -> CommandHandle:
        """PARAM_SET; an ``int`` goes as INT32 (bytewise), a ``float`` as REAL32.

        ACCEPTED once PX4 echoes the same name, type and value in PARAM_VALUE; TIMEOUT otherwise
        (PX4 does not answer an unknown name or a type mismatch).
        """
        return self._commands.set_param(name, value, after=after)

    def read_param(self, name: str) -> CommandHandle:
        """PARAM_REQUEST_READ by name; the handle's ``value`` holds the answer."""
        return self._commands.read_param(name)

    # ---- high-level operations (each returns at once)

    def request_message_intervals(self) -> CommandHandle:
        """Ask for the streams the agent needs and for the origin (composite handle).

        LOCAL_POSITION_NED 30 Hz (position, velocity), ATTITUDE 20 Hz (yaw), EXTENDED_SYS_STATE
        2 Hz (landed state), GPS_GLOBAL_ORIGIN by REQUEST_MESSAGE. HOME_POSITION is requested
        too but not part of the result (PX4 DENIES it until home is set). With ``trim_streams``
        the ``UNREAD_STREAMS`` are stopped too (interval -1), also outside the result.
        """
        rates_hz = ((M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 30.0), (M.MAVLINK_MSG_ID_ATTITUDE, 20.0),
                    (M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 2.0))
        # p3..p6 NaN; p7 = 0: response target "the requester" (PX4 FAILs anything else)
        parts = [self.send_command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1e6 / hz, math.nan, math.nan,
                                   math.nan, math.nan, 0.0) for mid, hz in rates_hz]
        parts.append(self.request_message(M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN))
        self.request_message(M.MAVLINK_MSG_ID_HOME_POSITION)
        if self.trim_streams:
            # Queued behind the three above (one SET_MESSAGE_INTERVAL at a time), and not part of
            # the result: an autopilot that has no such stream FAILs the request, which is fine.
            self.stream_trims = [
                self.send_command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, -1.0, math.nan, math.nan,
                                  math.nan, math.nan, 0.0, quiet=True,
                                  description=f"stop stream {M.mavlink_map[mid].msgname}")
                for mid in UNREAD_STREAMS]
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
        return self._set_mode(PX4_MAIN_OFFBOARD, 0, "OFFBOARD", after=self.configure_failsafe())

    def hold(self) -> CommandHandle:
        """DO_SET_MODE AUTO.LOITER (Hold); also how to leave offboard (MAVSDK ``offboard.stop``)."""
        return self._set_mode(PX4_MAIN_AUTO, PX4_SUB_LOITER, "HOLD")

    def land(self) -> CommandHandle:
        """NAV_LAND at the current position (always accepted by PX4)."""
        return self.send_command(M.MAV_CMD_NAV_LAND)

    def return_to_launch(self) -> CommandHandle:
        """NAV_RETURN_TO_LAUNCH."""
        return self.send_command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH)

    def _set_mode(self, main: int, sub: int, name: str, after: CommandHandle | None = None) -> CommandHandle:
        return self.send_command(M.MAV_CMD_DO_SET_MODE, *set_mode_params(main, sub), after=after,
                                 description=f"DO_SET_MODE {name}")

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
        v = finite3(vel_mission_ned_m_s, "vel_mission_ned_m_s")
        return self._send_setpoint(M.MAV_FRAME_LOCAL_NED, NED_VELOCITY_TYPE_MASK, v, 0.0)

    def send_body_velocity(self, forward_m_s: float, vertical_m_s: float, yaw_rate_rad_s: float,
                           right_m_s: float = 0.0) -> bool:
        """Send one unicycle setpoint: forward speed [m/s], down speed [m/s], yaw rate [rad/s].

        MAV_FRAME_BODY_NED (PX4 rotates it by the current yaw), vx forward, vy ``right_m_s``
        (0 for a unicycle; the agent's velocity-bias correction may need some), vz, yaw_rate.
        """
        v = finite3(np.array([forward_m_s, right_m_s, vertical_m_s]), "body velocity")
        if not math.isfinite(yaw_rate_rad_s):
            raise ValueError(f"yaw_rate_rad_s must be finite; got {yaw_rate_rad_s}")
        return self._send_setpoint(M.MAV_FRAME_BODY_NED, BODY_VELOCITY_TYPE_MASK, v, float(yaw_rate_rad_s))

    def _send_setpoint(self, frame: int, type_mask: int, v: Vec3, yaw_rate: float) -> bool:
        now = self._clock()
        fields = setpoint_fields(time_boot_ms(now, self._boot_s), self.target_sysid, frame, type_mask, v,
                                 yaw_rate)
        msg = M.MAVLink_set_position_target_local_ned_message(**fields)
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
