"""What can happen to the model: its commands and setpoints, and what it answers with.

Pure value types (frozen dataclasses and enums) shared by ``model`` (which consumes them) and the
MAVLink front end (which builds them from messages and turns the answers into ACKs/STATUSTEXTs).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Union

__all__ = [
    "Arm",
    "Command",
    "Disarm",
    "Event",
    "Land",
    "LandedState",
    "ManualControl",
    "OffboardSetpoint",
    "Reboot",
    "Reposition",
    "Result",
    "ReturnToLaunch",
    "SetHome",
    "SetMode",
    "Severity",
    "Takeoff",
    "Terminate",
]

Vec3 = tuple[float, float, float]
NAN = float("nan")


class Result(enum.IntEnum):
    """MAV_RESULT values PX4 answers with."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


class Severity(enum.IntEnum):
    """MAV_SEVERITY of a STATUSTEXT."""

    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6


class LandedState(enum.IntEnum):
    """EXTENDED_SYS_STATE.landed_state (MAV_LANDED_STATE)."""

    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


@dataclass(frozen=True)
class Event:
    """Something PX4 would say in a STATUSTEXT."""

    severity: Severity
    text: str


@dataclass(frozen=True)
class Arm:
    """COMPONENT_ARM_DISARM p1 = 1."""

    force: bool = False
    """p2 == 21196: skip the arming checks."""


@dataclass(frozen=True)
class Disarm:
    """COMPONENT_ARM_DISARM p1 = 0."""

    force: bool = False
    """p2 == 21196: disarm even in the air (motors off, the vehicle falls)."""


@dataclass(frozen=True)
class SetMode:
    """DO_SET_MODE params 1-3 (or the SET_MODE message), undecoded (NaN allowed)."""

    base_mode: float
    main_mode: float
    sub_mode: float


@dataclass(frozen=True)
class Takeoff:
    """NAV_TAKEOFF."""

    alt_down_m: float = NAN
    """Target altitude as local down [m]; NaN: current altitude + MIS_TAKEOFF_ALT."""


@dataclass(frozen=True)
class Land:
    """NAV_LAND: land at the current position."""


@dataclass(frozen=True)
class ReturnToLaunch:
    """NAV_RETURN_TO_LAUNCH."""


@dataclass(frozen=True)
class Reposition:
    """DO_REPOSITION (CHANGE_MODE set) or DO_CHANGE_ALTITUDE: Hold at a new point."""

    target_ned_m: Vec3
    """Local NED target [m]; a NaN component keeps the current value."""
    yaw_rad: float = NAN
    """Heading to hold [rad]; NaN keeps the current heading."""
    speed_m_s: float = NAN
    """Ground speed [m/s]; NaN or <= 0: MPC_XY_CRUISE."""


@dataclass(frozen=True)
class SetHome:
    """DO_SET_HOME."""

    home_ned_m: Vec3 | None = None
    """Local NED of the new home [m]; None: the current position."""


@dataclass(frozen=True)
class Terminate:
    """DO_FLIGHTTERMINATION p1 > 0.5: motors off for good."""


@dataclass(frozen=True)
class Reboot:
    """PREFLIGHT_REBOOT_SHUTDOWN p1 = 1 while disarmed: a fresh boot where the vehicle stands."""


@dataclass(frozen=True)
class OffboardSetpoint:
    """A validated SET_POSITION_TARGET_* (ignored components are NaN); proof of life."""

    pos_ned_m: Vec3 = (NAN, NAN, NAN)
    """Position setpoint, local NED [m]."""
    vel_m_s: Vec3 = (NAN, NAN, NAN)
    """Velocity setpoint [m/s]; NED, or body (forward, right, down) when ``body_frame``."""
    acc_m_s2: Vec3 = (NAN, NAN, NAN)
    """Acceleration setpoint [m/s^2], same frame as the velocity."""
    yaw_rad: float = NAN
    """Heading setpoint [rad, 0 = north, clockwise]."""
    yaw_rate_rad_s: float = NAN
    """Yaw-rate setpoint [rad/s]."""
    body_frame: bool = False
    """MAV_FRAME_BODY_NED: velocity/acceleration are rotated by the heading at reception."""


@dataclass(frozen=True)
class ManualControl:
    """MANUAL_CONTROL sticks, normalised: x/y/r in [-1, 1], z (throttle) in [0, 1]."""

    x: float
    y: float
    z: float
    r: float


Command = Union[
    Arm,
    Disarm,
    SetMode,
    Takeoff,
    Land,
    ReturnToLaunch,
    Reposition,
    SetHome,
    Terminate,
    Reboot,
    OffboardSetpoint,
    ManualControl,
]
