"""The vehicle link interface: what an agent may ask of one vehicle, whatever carries it.

Owns the types both backends share (``mavlink_link.MavlinkVehicleLink`` over pymavlink, and
``mavsdk_link`` over the native MAVSDK): the endpoint syntax, flight modes and landed states,
the non-blocking ``CommandHandle`` with its ``CommandResult``, the ``VehicleTelemetry``
snapshot in the mission frame, and the ``VehicleLink`` Protocol the agent programs against.
Imports neither pymavlink nor mavsdk. The MAVLink encodings both backends share (PX4 modes,
parameters, setpoint fields) are ``mavlink_codec.py``, which builds on these types.
"""

from __future__ import annotations

import enum
import re
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from types import TracebackType
from typing import Literal, Protocol

import numpy as np

from swarmlink.geo import LocalFrameMap, Vec3

__all__ = [
    "BODY_VELOCITY_TYPE_MASK",
    "NED_VELOCITY_TYPE_MASK",
    "OFFBOARD_LOSS_ACTIONS",
    "PX4_SITL_PORT_BASE",
    "TelemetryState",
    "poll_until_done",
    "CommandHandle",
    "CommandResult",
    "FlightMode",
    "LandedState",
    "MAV_RESULTS",
    "MavlinkEndpoint",
    "VehicleLink",
    "VehicleTelemetry",
    "MAVLINK_URL_FORMS",
    "mavlink_port",
    "parse_mavlink_url",
    "px4_sitl_endpoint",
    "split_mavlink_url",
]

#: ``failsafe.offboard_loss`` -> PX4 COM_OBL_RC_ACT (``failsafe.cpp`` fromOffboardLossActParam).
OFFBOARD_LOSS_ACTIONS: dict[str, int] = {"hold": 5, "land": 4, "rtl": 3}

FORCE_DISARM_MAGIC = 21196
"""COMPONENT_ARM_DISARM param2 that makes PX4 disarm whatever its land detector says."""

# SET_POSITION_TARGET_*.type_mask, MAVLink's POSITION_TARGET_TYPEMASK (common.xml): a set bit
# makes PX4 ignore that field. Bits 0-2 X/Y/Z_IGNORE, 3-5 VX/VY/VZ_IGNORE, 6-8 AX/AY/AZ_IGNORE,
# 9 FORCE_SET, 10 YAW_IGNORE, 11 YAW_RATE_IGNORE. Literals, so that the MAVSDK backend needs no
# pymavlink dialect; tests/unit/test_mavlink_codec.py checks them against
# mavlink_dialect.setpoint_type_mask, which builds them from pymavlink's constants.

#: Velocity + yaw rate, yaw ignored (0x5C7: X/Y/Z, AX/AY/AZ and YAW ignored). MAVSDK's
#: set_velocity_ned uses 0x9C7 and sends a yaw angle; the swarm has no heading target, so we
#: ignore yaw and send yaw_rate 0: PX4 then holds the current heading instead of turning to an
#: arbitrary yaw (0 = north) or letting it drift.
NED_VELOCITY_TYPE_MASK = 0x5C7
#: MAVSDK's set_velocity_body mask (0x5C7): forward/right/down velocity and yaw rate.
BODY_VELOCITY_TYPE_MASK = 0x5C7


@dataclass(frozen=True)
class MavlinkEndpoint:
    """Where the link's socket lives: ``udpin`` binds HOST:PORT, ``udpout`` sends to it."""

    mode: Literal["udpin", "udpout"]
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.mode}:{self.host}:{self.port}"

    @property
    def url(self) -> str:
        """MAVSDK's spelling, ``udpin://HOST:PORT`` (an IPv6 host in brackets), which
        ``parse_mavlink_url`` reads back."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.mode}://{host}:{self.port}"


MAVLINK_URL_FORMS = ("udpin://HOST:PORT", "udpout://HOST:PORT", "udp://HOST:PORT",
                     "udpin:HOST:PORT", "udpout:HOST:PORT")
"""The UDP endpoint forms of MAVSDK (``udpin://``) and pymavlink (``udpin:``); ``udp://`` binds,
as in MAVSDK. Serial links are not accepted yet."""

# One rule for the mission check and the agent, so that every URL a mission accepts the agent
# can open. The port is matched as any run of digits so that callers can tell a bad port from a
# bad form (``mavlink_port``).
_URL = re.compile(
    r"(udpin://|udpout://|udp://|udpin:|udpout:)(\[[0-9A-Fa-f:.]+\]|[^:/\s\[\]]+):([0-9]+)")


def split_mavlink_url(url: str) -> tuple[Literal["udpin", "udpout"], str, str] | None:
    """(mode, host, port digits) of ``url`` if it is in one of ``MAVLINK_URL_FORMS``, else None.

    The host loses the brackets of an IPv6 address; the port digits are not range-checked
    (``mavlink_port``). ``url`` is taken as it is (no whitespace stripped).
    """
    m = _URL.fullmatch(url)
    if m is None:
        return None
    scheme, host, digits = m.groups()
    mode: Literal["udpin", "udpout"] = "udpout" if scheme.startswith("udpout") else "udpin"
    return mode, host.strip("[]"), digits


def mavlink_port(digits: str) -> int | None:
    """The UDP port written as ``digits``, or None unless it is 1..65535 in at most 5 digits."""
    port = int(digits)
    return port if len(digits) <= 5 and 1 <= port <= 65535 else None


def parse_mavlink_url(url: str) -> MavlinkEndpoint:
    """Parse a MAVSDK / pymavlink style UDP endpoint (surrounding whitespace ignored).

    Accepts ``udpin://HOST:PORT``, ``udpout://HOST:PORT``, ``udpin:HOST:PORT``,
    ``udpout:HOST:PORT``, and ``udp://HOST:PORT`` (= udpin, as in MAVSDK).

    Raises:
        ValueError: naming the URL and the accepted forms.
    """
    parts = split_mavlink_url(url.strip())
    if parts is None:
        raise ValueError(
            f"mavlink URL must be udpin://HOST:PORT, udpout://HOST:PORT (or udpin:HOST:PORT, "
            f"udpout:HOST:PORT, udp://HOST:PORT); got {url!r}"
        )
    mode, host, digits = parts
    port = mavlink_port(digits)
    if port is None:
        raise ValueError(f"mavlink URL port must be 1..65535; got {int(digits)} in {url!r}")
    return MavlinkEndpoint(mode, host, port)


PX4_SITL_PORT_BASE = 14540
"""PX4 SITL instance k's onboard (API) link sends to this + k (MAVSDK's ``udpin://:14540``)."""


def px4_sitl_endpoint(instance: int, *, host: str = "0.0.0.0",
                      port_base: int = PX4_SITL_PORT_BASE) -> tuple[MavlinkEndpoint, int]:
    """PX4 SITL multi-vehicle defaults for instance k: ``udpin://0.0.0.0:(14540+k)``, sysid k+1.

    ``host`` and ``port_base`` move the same layout elsewhere (the launcher's loopback mock).
    """
    if not 0 <= instance <= 253:
        raise ValueError(f"PX4 SITL instance must be 0..253; got {instance}")
    return MavlinkEndpoint("udpin", host, port_base + instance), instance + 1


class FlightMode(enum.Enum):
    """PX4 flight modes by the names MAVSDK uses (HOLD = AUTO.LOITER)."""

    UNKNOWN = "UNKNOWN"
    MANUAL = "MANUAL"
    ALTCTL = "ALTCTL"
    POSCTL = "POSCTL"
    ORBIT = "ORBIT"
    ACRO = "ACRO"
    OFFBOARD = "OFFBOARD"
    STABILIZED = "STABILIZED"
    TERMINATION = "TERMINATION"
    READY = "READY"
    TAKEOFF = "TAKEOFF"
    HOLD = "HOLD"
    MISSION = "MISSION"
    RTL = "RTL"
    LAND = "LAND"
    FOLLOW_TARGET = "FOLLOW_TARGET"
    PRECLAND = "PRECLAND"
    VTOL_TAKEOFF = "VTOL_TAKEOFF"


class LandedState(enum.IntEnum):
    """EXTENDED_SYS_STATE.landed_state (MAV_LANDED_STATE)."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class CommandResult(enum.Enum):
    """Outcome of a command or parameter operation (MAV_RESULT plus local outcomes)."""

    PENDING = "PENDING"
    ACCEPTED = "ACCEPTED"
    TEMPORARILY_REJECTED = "TEMPORARILY_REJECTED"
    DENIED = "DENIED"
    UNSUPPORTED = "UNSUPPORTED"
    FAILED = "FAILED"
    CANCELLED = "CANCELLED"
    TIMEOUT = "TIMEOUT"
    """No ACK / PARAM_VALUE echo after all retries."""
    NO_SETPOINT = "NO_SETPOINT"
    """``start_offboard`` refused locally: no fresh setpoint was sent (as MAVSDK's NO_SETPOINT_SET)."""


MAV_RESULTS: dict[int, CommandResult] = {
    0: CommandResult.ACCEPTED,              # MAV_RESULT_ACCEPTED
    1: CommandResult.TEMPORARILY_REJECTED,  # MAV_RESULT_TEMPORARILY_REJECTED
    2: CommandResult.DENIED,                # MAV_RESULT_DENIED
    3: CommandResult.UNSUPPORTED,           # MAV_RESULT_UNSUPPORTED
    4: CommandResult.FAILED,                # MAV_RESULT_FAILED
    6: CommandResult.CANCELLED,             # MAV_RESULT_CANCELLED, absent from pymavlink 2.4.50
}
"""COMMAND_ACK.result (MAV_RESULT, common.xml) -> the final ``CommandResult``, for both backends.
Literals, so that the MAVSDK backend needs no pymavlink dialect. 5 (IN_PROGRESS) is not a final
result and is left out: each backend handles it where it waits."""


class CommandHandle:
    """A non-blocking operation in flight; ``result`` is final once ``done``.

    A composite handle (``parts``) is ACCEPTED when every part is, otherwise it takes the first
    part's failure.
    """

    def __init__(self, description: str, parts: Sequence[CommandHandle] = ()) -> None:
        self.description = description
        """What was asked, e.g. "COMMAND_LONG 400 (COMPONENT_ARM_DISARM)"."""
        self.parts = tuple(parts)
        self.sends = 0
        """How many times the request went on the wire (1 + retries)."""
        self.followup_result: CommandResult | None = None
        """DO_SET_MODE only: PX4's second ACK (the commander's verdict); ``result`` is the first."""
        self.value: float | None = None
        """Parameter operations: the value PX4 echoed (ints decoded from the bytewise encoding)."""
        self._result = CommandResult.PENDING

    @property
    def result(self) -> CommandResult:
        if not self.parts:
            return self._result
        for part in self.parts:
            if part.result is CommandResult.PENDING:
                return CommandResult.PENDING
        for part in self.parts:
            if part.result is not CommandResult.ACCEPTED:
                return part.result
        return CommandResult.ACCEPTED

    @property
    def done(self) -> bool:
        return self.result is not CommandResult.PENDING

    @property
    def ok(self) -> bool:
        return self.result is CommandResult.ACCEPTED

    def _finish(self, result: CommandResult) -> None:
        if self._result is CommandResult.PENDING:
            self._result = result

    def __repr__(self) -> str:
        return f"CommandHandle({self.description!r}, result={self.result.value}, sends={self.sends})"


@dataclass(frozen=True)
class VehicleTelemetry:
    """What the link knows about its vehicle at one instant (positions in the mission frame)."""

    updated_s: float
    """Clock time of the last telemetry message of any kind [s]; -inf before any."""
    pos_ned_m: Vec3
    """(3,) float64 [m; mission NED]; NaN until LOCAL_POSITION_NED and the origin are known."""
    vel_ned_m_s: Vec3
    """(3,) float64 [m/s; NED]; NaN until LOCAL_POSITION_NED is known."""
    local_pos_ned_m: Vec3
    """(3,) float64 [m; the vehicle's own local NED about its GPS_GLOBAL_ORIGIN]."""
    position_s: float
    """Clock time of the last LOCAL_POSITION_NED [s]; -inf before any."""
    yaw_rad: float
    """Heading [rad, clockwise from north, -pi..pi] from ATTITUDE; NaN before any."""
    mode: FlightMode
    """Flight mode from the last HEARTBEAT."""
    armed: bool
    """HEARTBEAT base_mode SAFETY_ARMED."""
    landed_state: LandedState
    """EXTENDED_SYS_STATE.landed_state."""
    system_status: int
    """HEARTBEAT.system_status (MAV_STATE: 3 STANDBY, 4 ACTIVE, 5 CRITICAL, ...); -1 before any."""
    origin_known: bool
    """The vehicle's GPS_GLOBAL_ORIGIN (or HOME_POSITION) is known, so pos_ned_m is valid."""
    heartbeat_s: float
    """Clock time of the last HEARTBEAT from the autopilot [s]; -inf before any."""


def nan3() -> Vec3:
    """A (3,) vector of NaN: "not known yet"."""
    return np.full(3, math.nan, dtype=np.float64)


def _frozen(v: Vec3) -> Vec3:
    out = np.array(v, dtype=np.float64)
    out.setflags(write=False)
    return out


@dataclass
class TelemetryState:
    """What a backend has heard of its vehicle, in the vehicle's own local frame (mutable).

    Both backends keep one and hand out ``snapshot()``s; arrays are replaced, never mutated, so
    a shallow copy is a consistent snapshot.
    """

    updated_s: float = -math.inf
    heartbeat_s: float = -math.inf
    position_s: float = -math.inf
    local_pos: Vec3 = field(default_factory=nan3)
    vel: Vec3 = field(default_factory=nan3)
    yaw_rad: float = math.nan
    mode: FlightMode = FlightMode.UNKNOWN
    armed: bool = False
    landed: LandedState = LandedState.UNDEFINED
    system_status: int = -1
    frame_map: LocalFrameMap | None = None

    def snapshot(self) -> VehicleTelemetry:
        """The ``VehicleTelemetry`` of this state, positions mapped into the mission frame."""
        if self.frame_map is not None and np.all(np.isfinite(self.local_pos)):
            pos = self.frame_map.to_mission(self.local_pos)
        else:
            pos = nan3()
        return VehicleTelemetry(
            updated_s=self.updated_s, pos_ned_m=_frozen(pos), vel_ned_m_s=_frozen(self.vel),
            local_pos_ned_m=_frozen(self.local_pos), position_s=self.position_s,
            yaw_rad=self.yaw_rad, mode=self.mode, armed=self.armed, landed_state=self.landed,
            system_status=self.system_status, origin_known=self.frame_map is not None,
            heartbeat_s=self.heartbeat_s,
        )


def poll_until_done(
    poll: Callable[[float], None],
    clock: Callable[[], float],
    handle: CommandHandle,
    timeout_s: float,
    who: str,
) -> CommandResult:
    """Poll a link until ``handle`` is done (start-up and tests; the agent never blocks).

    Raises:
        VehicleTimeoutError: still PENDING after ``timeout_s`` (a bug: every request times out
            on its own after its retries).
    """
    from swarmlink.errors import VehicleTimeoutError

    deadline = clock() + timeout_s
    while not handle.done:
        now = clock()
        poll(now)
        if handle.done:
            break
        if now >= deadline:
            raise VehicleTimeoutError(f"{handle.description} to {who} still pending after {timeout_s:.1f} s")
        time.sleep(0.005)
    return handle.result


class VehicleLink(Protocol):
    """One vehicle, as the agent drives it. Nothing blocks: operations return a handle at once.

    Positions are in the mission frame; velocities NED. A setpoint goes out only when the agent
    calls ``send_velocity_ned`` / ``send_body_velocity`` from a fresh control step.
    """

    @property
    def setpoints_sent(self) -> int:
        """Setpoints sent so far."""

    @property
    def drops(self) -> Mapping[str, int]:
        """Input dropped, by reason."""

    def poll(self, now_s: float) -> None:
        """Receive what arrived, resolve commands, send what is due (heartbeats, retries)."""

    @property
    def telemetry(self) -> VehicleTelemetry:
        """The latest state of the vehicle."""

    def link_up(self, now_s: float) -> bool:
        """The autopilot was heard recently."""

    def request_message_intervals(self) -> CommandHandle:
        """Ask for the telemetry streams and the vehicle's origin."""

    def configure_failsafe(self) -> CommandHandle:
        """Set PX4's offboard-loss action (COM_OBL_RC_ACT) from ``failsafe.offboard_loss``."""

    def arm(self) -> CommandHandle:
        """Arm (after the failsafe is configured)."""

    def disarm(self, force: bool = False) -> CommandHandle:
        """Disarm (refused in the air); ``force``: PX4's param2 21196, which disarms whatever
        the land detector says (motors off: only for a vehicle known to be on the ground)."""

    def takeoff(self, alt_amsl_m: float | None = None) -> CommandHandle:
        """Take off to an altitude [m AMSL] (None: PX4's MIS_TAKEOFF_ALT above the vehicle)."""

    def start_offboard(self, now_s: float | None = None) -> CommandHandle:
        """Switch to OFFBOARD right after a setpoint."""

    def hold(self) -> CommandHandle:
        """Switch to Hold (leaves offboard)."""

    def land(self) -> CommandHandle:
        """Land at the current position."""

    def send_velocity_ned(self, vel_mission_ned_m_s: Vec3) -> bool:
        """One velocity setpoint [m/s; NED]."""

    def send_body_velocity(self, forward_m_s: float, vertical_m_s: float, yaw_rate_rad_s: float,
                           right_m_s: float = 0.0) -> bool:
        """One unicycle setpoint: forward and down speed [m/s], yaw rate [rad/s]."""

    def close(self) -> None:
        """Send a zero-velocity setpoint if streaming, then release the link."""

    def __enter__(self) -> VehicleLink: ...

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None: ...
