"""The pure vehicle model: kinematics, flight modes, failsafes, landed detection, auto-disarm.

Rule 1: no sockets, no clock, no logging. Time enters only as ``dt_s``; the model keeps its
own ``time_s`` (seconds since the vehicle booted) by summing the steps.
Rule 2: the state is immutable. ``step(state, command, dt_s, params)`` returns a new
``VehicleState``; what happened during the step (the command's MAV_RESULT and the STATUSTEXTs
PX4 would print) is carried in the returned state's ``result`` and ``events``.

Physics (single integrator with limits, notes §5.3)::

    p' = v,   v' = clamp_acc(v_sp - v),   |v_sp,xy| <= MPC_XY_VEL_MAX,
    -MPC_Z_VEL_MAX_UP <= v_sp,z <= MPC_Z_VEL_MAX_DN,   z <= 0 (the ground, local NED)

where clamp_acc limits the horizontal change to MPC_ACC_HOR and the vertical one to
MPC_ACC_UP_MAX (upwards) / MPC_ACC_DOWN_MAX (downwards). Positions are local NED about the
vehicle's own origin (its spawn point, on the ground). With ``Kinematics.UNICYCLE`` horizontal
motion is constrained to the heading (lateral setpoint components are ignored) and the yaw rate
to MOCK_UNI_YR_MAX; vertical motion is the multicopter's.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any, Union

from mock_vehicle.modes import MavState, NavMode, mode_from_set_mode

__all__ = [
    "Arm",
    "Disarm",
    "Event",
    "Kinematics",
    "Land",
    "LandedState",
    "ManualControl",
    "Command",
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
    "VehicleState",
    "initial_state",
    "step",
]

Vec3 = tuple[float, float, float]
NAN = float("nan")
GRAVITY_M_S2 = 9.81
#: Continuous ground contact needed before PX4's land detector says "landed" [s].
LAND_DETECT_S = 0.5
#: Height above the ground at which a climbing vehicle counts as airborne [m].
LIFTOFF_HEIGHT_M = 0.05
#: Terminal speed of a vehicle with its motors off [m/s].
FALL_SPEED_MAX_M_S = 30.0
FORCE_ARM_MAGIC = 21196
#: Position gain of the auto modes [1/s]. PX4 flies them along a jerk-limited trajectory; the
#: mock approximates that with a braking profile at half the acceleration limit and this gain
#: for the last metre, so an auto target is reached without PX4's slow exponential tail.
AUTO_POSITION_GAIN = 2.0


class Kinematics(enum.Enum):
    """How horizontal motion follows the velocity setpoint."""

    SINGLE_INTEGRATOR = "single_integrator"
    UNICYCLE = "unicycle"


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


# ---------------------------------------------------------------------------- commands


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


# ---------------------------------------------------------------------------- state


@dataclass(frozen=True)
class VehicleState:
    """Everything the model knows about one vehicle. Positions: local NED about its origin."""

    time_s: float = 0.0
    """Seconds since boot (sum of the steps)."""
    kinematics: Kinematics = Kinematics.SINGLE_INTEGRATOR
    """Horizontal motion model."""
    origin_alt_m: float = 0.0
    """AMSL altitude of the local origin [m] (only for the wording of STATUSTEXTs)."""
    pos_ned_m: Vec3 = (0.0, 0.0, 0.0)
    """Position [m; local NED]; down <= 0 (the ground is at 0)."""
    vel_ned_m_s: Vec3 = (0.0, 0.0, 0.0)
    """Velocity [m/s; local NED]."""
    yaw_rad: float = 0.0
    """Heading [rad, -pi..pi, 0 = north]."""
    yaw_rate_rad_s: float = 0.0
    """Heading rate [rad/s]."""
    armed: bool = False
    landed: bool = True
    """Land-detector output."""
    contact_s: float = 0.0
    """Time of continuous ground contact without a climb command [s]."""
    mode: NavMode = NavMode.AUTO_LOITER
    """Active navigation state (what HEARTBEAT shows)."""
    user_mode: NavMode = NavMode.AUTO_LOITER
    """What the user asked for (CURRENT_MODE.intended_custom_mode)."""
    after_disarm_mode: NavMode = NavMode.AUTO_LOITER
    """Last user mode that allows arming: the mode after a disarm (notes §2.1)."""
    mode_ever_changed: bool = False
    failsafe: bool = False
    """A failsafe overrides the user's mode (system_status CRITICAL)."""
    terminated: bool = False
    armed_at_s: float = 0.0
    took_off: bool = False
    """Airborne at some time since arming (selects COM_DISARM_LAND over COM_DISARM_PRFLT)."""
    landed_at_s: float = 0.0
    home_ned_m: Vec3 = (0.0, 0.0, 0.0)
    home_yaw_rad: float = 0.0
    target_ned_m: Vec3 = (0.0, 0.0, 0.0)
    """Position target of the auto modes [m; local NED]."""
    target_yaw_rad: float = 0.0
    """Heading target of the auto modes [rad]."""
    auto_speed_m_s: float = NAN
    """Reposition speed [m/s]; NaN: MPC_XY_CRUISE."""
    rtl_phase: int = 0
    """0 climb, 1 return, 2 land."""
    rtl_alt_down_m: float = 0.0
    setpoint: OffboardSetpoint | None = None
    """Latest offboard setpoint, velocity already rotated into NED."""
    setpoint_time_s: float = -math.inf
    manual: ManualControl | None = None
    manual_time_s: float = -math.inf
    result: Result | None = None
    """MAV_RESULT of the command applied in the last step (None: no command or no ACK)."""
    events: tuple[Event, ...] = ()
    """STATUSTEXTs produced by the last step."""

    # ---- derived views (pure functions of the state and the params)

    def offboard_ok(self, params: Mapping[str, float]) -> bool:
        """A setpoint younger than COM_OF_LOSS_T exists (PX4 offboardCheck)."""
        return _offboard_ok(self, params)

    def manual_ok(self, params: Mapping[str, float]) -> bool:
        """A MANUAL_CONTROL source younger than COM_RC_LOSS_T exists."""
        return _manual_ok(self, params)

    def can_run(self, mode: NavMode, params: Mapping[str, float]) -> bool:
        """Whether ``mode`` could fly now (mode_requirements.cpp, reduced to the mock's inputs)."""
        return _can_run(self, mode, params)

    def arming_ok(self, params: Mapping[str, float]) -> bool:
        """Preflight checks for the current mode pass (HEARTBEAT STANDBY, SYS_STATUS PREARM)."""
        return _arming_ok(self, params)

    def system_status(self, params: Mapping[str, float]) -> MavState:
        """HEARTBEAT.system_status (§14 rules)."""
        if self.terminated:
            return MavState.FLIGHT_TERMINATION
        if self.armed:
            return MavState.CRITICAL if self.failsafe else MavState.ACTIVE
        return MavState.STANDBY if self.arming_ok(params) else MavState.UNINIT

    @property
    def landed_state(self) -> LandedState:
        """EXTENDED_SYS_STATE.landed_state."""
        if self.landed:
            return LandedState.ON_GROUND
        if self.mode is NavMode.AUTO_TAKEOFF and self.armed:
            return LandedState.TAKEOFF
        if self.armed and (
            self.mode is NavMode.AUTO_LAND or (self.mode is NavMode.AUTO_RTL and self.rtl_phase == 2)
        ):
            return LandedState.LANDING
        return LandedState.IN_AIR


# These take either a VehicleState or step()'s mutable working copy (same attribute names).


def _offboard_ok(s: Any, params: Mapping[str, float]) -> bool:
    return s.setpoint is not None and s.time_s - s.setpoint_time_s <= params["COM_OF_LOSS_T"]


def _manual_ok(s: Any, params: Mapping[str, float]) -> bool:
    return s.manual is not None and s.time_s - s.manual_time_s <= params["COM_RC_LOSS_T"]


def _can_run(s: Any, mode: NavMode, params: Mapping[str, float]) -> bool:
    if mode is NavMode.OFFBOARD:
        return _offboard_ok(s, params)
    if mode.needs_manual_control:
        return _manual_ok(s, params)
    if mode in (NavMode.AUTO_MISSION, NavMode.TERMINATION):
        return False  # the mock has no mission; termination is not a selectable mode
    return True


def _arming_ok(s: Any, params: Mapping[str, float]) -> bool:
    return (
        not s.terminated
        and params["MOCK_HEALTH_FAIL"] == 0
        and not s.mode.prevents_arming
        and _can_run(s, s.mode, params)
    )


def initial_state(
    kinematics: Kinematics = Kinematics.SINGLE_INTEGRATOR,
    yaw_rad: float = 0.0,
    origin_alt_m: float = 0.0,
) -> VehicleState:
    """A vehicle just booted on the ground at its origin, disarmed, in Hold."""
    return VehicleState(
        kinematics=kinematics,
        yaw_rad=yaw_rad,
        home_yaw_rad=yaw_rad,
        target_yaw_rad=yaw_rad,
        origin_alt_m=origin_alt_m,
    )


# ---------------------------------------------------------------------------- step


def step(
    state: VehicleState,
    command: Command | None,
    dt_s: float,
    params: Mapping[str, float],
) -> VehicleState:
    """Apply ``command`` (if any) at ``state.time_s``, then advance the physics by ``dt_s``.

    Args:
        state: the vehicle before the step.
        command: a command or setpoint to apply first; None for a pure time step.
        dt_s: seconds to advance after the command (0 applies the command only); must be
            finite and >= 0, larger steps are split internally so the limits hold.
        params: parameter values by PX4 name (see ``mock_vehicle.params``).

    Returns:
        The new state; ``result`` is the command's MAV_RESULT (None for setpoints),
        ``events`` the STATUSTEXTs of this step.
    """
    w: Any = SimpleNamespace(**state.__dict__)
    w.events = []
    w.result = None
    if command is not None:
        _apply(w, command, params)
    if math.isfinite(dt_s) and dt_s > 0:
        remaining = dt_s
        while remaining > 1e-9:
            h = min(remaining, 0.05)
            _advance(w, h, params)
            remaining -= h
    w.events = tuple(w.events)
    return _freeze(vars(w))


def _freeze(fields: dict[str, Any]) -> VehicleState:
    """A VehicleState from a complete field dict, without the generated __init__.

    The frozen dataclass's __init__ sets each of its ~40 fields through object.__setattr__ and
    was most of a step's cost; every field is present here, so filling __dict__ is equivalent.
    """
    new = object.__new__(VehicleState)
    new.__dict__.update(fields)
    return new


# ---------------------------------------------------------------------------- commands


def _say(w: Any, severity: Severity, text: str) -> None:
    w.events.append(Event(severity, text))


def _user_select(w: Any, mode: NavMode) -> None:
    w.user_mode = mode
    w.mode_ever_changed = True
    if not mode.prevents_arming and mode is not NavMode.AUTO_TAKEOFF:
        w.after_disarm_mode = mode


def _apply(w: Any, command: Command, params: Mapping[str, float]) -> None:
    if isinstance(command, OffboardSetpoint):
        _accept_setpoint(w, command)
    elif isinstance(command, ManualControl):
        w.manual = command
        w.manual_time_s = w.time_s
        if not w.mode_ever_changed and not w.armed and w.mode is NavMode.AUTO_LOITER:
            # PX4 switches to Position the first time a manual control source appears,
            # if nobody ever chose a mode (Commander.cpp).
            _user_select(w, NavMode.POSCTL)
            _enter(w, NavMode.POSCTL, params)
    elif isinstance(command, Arm):
        w.result = _arm(w, command.force, params)
    elif isinstance(command, Disarm):
        w.result = _disarm_command(w, command.force)
    elif isinstance(command, SetMode):
        mode = mode_from_set_mode(command.base_mode, command.main_mode, command.sub_mode)
        if mode is None or mode is NavMode.TERMINATION:
            _say(w, Severity.CRITICAL, "Unsupported auto mode" if mode is None else "Unsupported mode")
            w.result = Result.TEMPORARILY_REJECTED
        else:
            w.result = _request_mode(w, mode, params)
    elif isinstance(command, Takeoff):
        w.result = _takeoff(w, command.alt_down_m, params)
    elif isinstance(command, Land):
        if w.terminated:
            w.result = Result.TEMPORARILY_REJECTED
        else:
            if w.mode is not NavMode.AUTO_LAND or w.failsafe:
                _say(w, Severity.INFO, "Landing at current position")
            w.result = _request_mode(w, NavMode.AUTO_LAND, params)
    elif isinstance(command, ReturnToLaunch):
        w.result = _request_mode(w, NavMode.AUTO_RTL, params)
    elif isinstance(command, Reposition):
        w.result = _reposition(w, command, params)
    elif isinstance(command, SetHome):
        if params["COM_HOME_EN"] == 0:
            w.result = Result.DENIED
        else:
            w.home_ned_m = command.home_ned_m if command.home_ned_m is not None else w.pos_ned_m
            w.result = Result.ACCEPTED
    elif isinstance(command, Terminate):
        if not w.armed:
            w.result = Result.DENIED
        else:
            w.terminated = True
            w.armed = False
            w.mode = NavMode.TERMINATION
            w.failsafe = False
            _say(w, Severity.CRITICAL, "Flight termination active")
            w.result = Result.ACCEPTED
    elif isinstance(command, Reboot):
        if w.armed:
            w.result = Result.DENIED
        else:
            fresh = initial_state(w.kinematics, w.yaw_rad, w.origin_alt_m)
            for name, value in fresh.__dict__.items():
                if name not in ("pos_ned_m", "time_s"):
                    setattr(w, name, value)
            w.events = []
            w.home_ned_m = w.target_ned_m = w.pos_ned_m
            w.landed = w.pos_ned_m[2] >= -LIFTOFF_HEIGHT_M
            w.result = Result.ACCEPTED


def _accept_setpoint(w: Any, sp: OffboardSetpoint) -> None:
    if sp.body_frame:
        c, s = math.cos(w.yaw_rad), math.sin(w.yaw_rad)
        vx, vy, vz = sp.vel_m_s
        ax, ay, az = sp.acc_m_s2
        sp = dataclasses.replace(
            sp,
            vel_m_s=(c * vx - s * vy, s * vx + c * vy, vz),
            acc_m_s2=(c * ax - s * ay, s * ax + c * ay, az),
            body_frame=False,
        )
    w.setpoint = sp
    w.setpoint_time_s = w.time_s


def _arm(w: Any, force: bool, params: Mapping[str, float]) -> Result:
    if w.armed:
        return Result.ACCEPTED
    if w.terminated:
        _say(w, Severity.CRITICAL, "Arming denied: flight termination active")
        return Result.TEMPORARILY_REJECTED
    if not force and not _arming_ok(w, params):
        _say(w, Severity.CRITICAL, "Arming denied: Resolve system health failures first")
        return Result.TEMPORARILY_REJECTED
    w.armed = True
    w.armed_at_s = w.time_s
    w.took_off = not w.landed
    w.failsafe = False
    if w.landed and params["COM_HOME_EN"] != 0:
        w.home_ned_m = w.pos_ned_m
        w.home_yaw_rad = w.yaw_rad
    if w.mode is not NavMode.AUTO_TAKEOFF:
        w.target_ned_m = w.pos_ned_m
        w.target_yaw_rad = w.yaw_rad
    _say(w, Severity.INFO, "Armed by external command")
    return Result.ACCEPTED


def _disarm_command(w: Any, force: bool) -> Result:
    if not w.armed:
        return Result.ACCEPTED
    if not w.landed and not force:
        _say(w, Severity.CRITICAL, "Disarming denied: not landed")
        return Result.TEMPORARILY_REJECTED
    _disarm(w, "Disarmed by external command")
    return Result.ACCEPTED


def _disarm(w: Any, text: str) -> None:
    w.armed = False
    w.failsafe = False
    w.took_off = False
    if not w.terminated:
        w.mode = w.user_mode = w.after_disarm_mode
    w.target_ned_m = w.pos_ned_m
    w.target_yaw_rad = w.yaw_rad
    _say(w, Severity.INFO, text)


def _request_mode(w: Any, mode: NavMode, params: Mapping[str, float]) -> Result:
    """A user mode change (DO_SET_MODE, NAV_LAND, NAV_RTL, ...), with PX4's acceptance rules."""
    if w.terminated:
        return Result.TEMPORARILY_REJECTED
    if w.armed and mode is not NavMode.AUTO_LAND:
        if not _can_run(w, mode, params):
            _say(w, Severity.CRITICAL, f"Switching to {mode.label} is currently not available")
            return Result.TEMPORARILY_REJECTED
    same = mode is w.mode and not w.failsafe
    _user_select(w, mode)
    w.failsafe = False
    if not same:  # a resend of the active mode must not re-target (idempotence)
        _enter(w, mode, params)
    return Result.ACCEPTED


def _stop_point(w: Any, params: Mapping[str, float]) -> Vec3:
    """Where the vehicle comes to rest if it brakes now at the acceleration limits."""
    n, e, d = w.pos_ned_m
    if w.landed:
        return (n, e, d)
    vn, ve, vd = w.vel_ned_m_s
    a_xy = _positive(params, "MPC_ACC_HOR")
    a_z = _positive(params, "MPC_ACC_UP_MAX" if vd > 0 else "MPC_ACC_DOWN_MAX")
    v_xy = math.hypot(vn, ve)
    k = v_xy / (2.0 * a_xy)
    return (n + vn * k, e + ve * k, min(0.0, d + vd * abs(vd) / (2.0 * a_z)))


def _enter(w: Any, mode: NavMode, params: Mapping[str, float]) -> None:
    """Switch the active navigation state and set up its targets."""
    w.mode = mode
    w.auto_speed_m_s = NAN
    if mode is NavMode.AUTO_TAKEOFF:
        n, e, d = w.pos_ned_m
        w.target_ned_m = (n, e, d - max(0.0, params["MIS_TAKEOFF_ALT"]))
        w.target_yaw_rad = w.yaw_rad
    elif mode is NavMode.AUTO_RTL:
        _enter_rtl(w, params)
    elif mode is NavMode.OFFBOARD:
        pass
    else:
        w.target_ned_m = _stop_point(w, params)
        w.target_yaw_rad = w.yaw_rad


def _enter_rtl(w: Any, params: Mapping[str, float]) -> None:
    n, e, d = w.pos_ned_m
    hn, he, hd = w.home_ned_m
    dist = math.hypot(n - hn, e - he)
    w.target_ned_m = (n, e, d)
    w.target_yaw_rad = w.yaw_rad
    if w.landed:
        w.rtl_phase = 2
        w.rtl_alt_down_m = d
        return
    if dist > params["RTL_MIN_DIST"]:
        w.rtl_alt_down_m = min(d, hd - params["RTL_RETURN_ALT"])
    else:
        w.rtl_alt_down_m = d  # close to home: return at the current height (§14)
    w.rtl_phase = 0
    w.target_ned_m = (n, e, w.rtl_alt_down_m)
    if w.armed:
        amsl = w.origin_alt_m - w.rtl_alt_down_m
        above = hd - w.rtl_alt_down_m
        _say(w, Severity.INFO, f"RTL: start return at {amsl:.0f} m ({above:.0f} m above destination)")


def _takeoff(w: Any, alt_down_m: float, params: Mapping[str, float]) -> Result:
    if w.terminated:
        return Result.TEMPORARILY_REJECTED
    n, e, d = w.pos_ned_m
    if math.isfinite(alt_down_m):
        target_d = alt_down_m
        if target_d > d:
            _say(w, Severity.WARNING, "Already higher than takeoff altitude")
            target_d = d
    else:
        alt = max(0.0, params["MIS_TAKEOFF_ALT"])
        if not (w.mode is NavMode.AUTO_TAKEOFF and not w.failsafe):
            _say(w, Severity.INFO, f"Using default takeoff altitude: {alt:.1f} m")
        target_d = d - alt
    if w.mode is NavMode.AUTO_TAKEOFF and not w.failsafe:
        if math.isfinite(alt_down_m):
            w.target_ned_m = (w.target_ned_m[0], w.target_ned_m[1], target_d)
        _user_select(w, NavMode.AUTO_TAKEOFF)
        return Result.ACCEPTED  # a resend while taking off must not climb further
    _user_select(w, NavMode.AUTO_TAKEOFF)
    w.failsafe = False
    w.mode = NavMode.AUTO_TAKEOFF
    w.auto_speed_m_s = NAN
    w.target_ned_m = (n, e, target_d)
    w.target_yaw_rad = w.yaw_rad
    return Result.ACCEPTED


def _reposition(w: Any, cmd: Reposition, params: Mapping[str, float]) -> Result:
    result = _request_mode(w, NavMode.AUTO_LOITER, params)
    if result is not Result.ACCEPTED:
        return result
    if not w.armed or w.landed:
        return Result.ACCEPTED  # PX4's navigator only flies a reposition in the air
    cur = w.pos_ned_m
    w.target_ned_m = tuple(t if math.isfinite(t) else c for t, c in zip(cmd.target_ned_m, cur))
    w.target_ned_m = (w.target_ned_m[0], w.target_ned_m[1], min(0.0, w.target_ned_m[2]))
    w.target_yaw_rad = cmd.yaw_rad if math.isfinite(cmd.yaw_rad) else w.yaw_rad
    w.auto_speed_m_s = cmd.speed_m_s if math.isfinite(cmd.speed_m_s) and cmd.speed_m_s > 0 else NAN
    return Result.ACCEPTED


# ---------------------------------------------------------------------------- time


def _positive(params: Mapping[str, float], name: str, floor: float = 1e-3) -> float:
    """A limit from the params, kept positive so a silly PARAM_SET cannot break the physics."""
    value = params[name]
    return value if value > floor else floor


def _advance(w: Any, dt: float, params: Mapping[str, float]) -> None:
    w.time_s += dt
    _failsafes(w, params)
    _mode_progress(w, params)
    _kinematics(w, dt, params)
    _land_detector(w, dt, params)
    _auto_disarm(w, params)


def _failsafes(w: Any, params: Mapping[str, float]) -> None:
    if not w.armed or w.failsafe:
        return
    t = w.time_s
    if w.mode is NavMode.OFFBOARD:
        if w.setpoint is None or t - w.setpoint_time_s > params["COM_OF_LOSS_T"]:
            _say(w, Severity.CRITICAL, "Failsafe activated")
            _failsafe_action(w, int(params["COM_OBL_RC_ACT"]), params, manual_fallback=True)
    elif w.mode.needs_manual_control:
        if w.manual is None or t - w.manual_time_s > params["COM_RC_LOSS_T"]:
            _say(w, Severity.CRITICAL, "Failsafe activated")
            # NAV_RCL_ACT: 1 Hold, 2 Return, 3 Land, 5 Terminate, 6 Disarm (PX4 numbering)
            act = {1: 5, 2: 3, 3: 4, 5: 6, 6: 7}.get(int(params["NAV_RCL_ACT"]), 3)
            _failsafe_action(w, act, params, manual_fallback=False)


def _failsafe_action(w: Any, act: int, params: Mapping[str, float], manual_fallback: bool) -> None:
    """Apply a COM_OBL_RC_ACT-numbered action (0 Pos 1 Alt 2 Stab 3 RTL 4 Land 5 Hold 6 Term 7 Disarm)."""
    if act == 7:
        _disarm(w, "Disarmed by failsafe")
        return
    if act == 6:
        w.terminated = True
        w.armed = False
        w.mode = NavMode.TERMINATION
        _say(w, Severity.CRITICAL, "Flight termination active")
        return
    target = {
        0: NavMode.POSCTL,
        1: NavMode.ALTCTL,
        2: NavMode.STABILIZED,
        3: NavMode.AUTO_RTL,
        4: NavMode.AUTO_LAND,
        5: NavMode.AUTO_LOITER,
    }.get(act, NavMode.AUTO_RTL)
    if target.needs_manual_control and not (manual_fallback and _manual_ok(w, params)):
        target = NavMode.AUTO_RTL  # PX4's mode fallback without manual control ends in Return
    w.failsafe = True
    _enter(w, target, params)


def _mode_progress(w: Any, params: Mapping[str, float]) -> None:
    if not w.armed or w.landed and w.mode is not NavMode.AUTO_TAKEOFF:
        return
    n, e, d = w.pos_ned_m
    if w.mode is NavMode.AUTO_TAKEOFF:
        if not w.landed and d <= w.target_ned_m[2] + 0.05:
            _user_select(w, NavMode.AUTO_LOITER)  # COM_TAKEOFF_ACT 0: Hold where it got to
            w.mode = NavMode.AUTO_LOITER  # keeps the takeoff point as its hold target
    elif w.mode is NavMode.AUTO_RTL:
        hn, he, _ = w.home_ned_m
        if w.rtl_phase == 0 and d <= w.rtl_alt_down_m + 0.1:
            w.rtl_phase = 1
        if w.rtl_phase == 1:
            w.target_ned_m = (hn, he, w.rtl_alt_down_m)
            if math.hypot(n - hn, e - he) < 0.2 and math.hypot(*w.vel_ned_m_s[:2]) < 0.3:
                w.rtl_phase = 2
                _say(w, Severity.INFO, "RTL: land at destination")


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _axis_to(err: float, gain: float, acc: float) -> float:
    """Speed toward a target ``err`` away: P control, capped by the braking-distance profile."""
    mag = abs(err)
    speed = min(gain * mag, math.sqrt(2.0 * acc * mag))
    return speed if err > 0 else -speed


def _land_speed(w: Any, params: Mapping[str, float]) -> float:
    height: float = -w.pos_ned_m[2]
    fast = _positive(params, "MPC_Z_V_AUTO_DN")
    slow = _positive(params, "MPC_LAND_SPEED")
    alt1, alt2 = params["MPC_LAND_ALT1"], params["MPC_LAND_ALT2"]
    if height >= alt1:
        return fast
    if height <= alt2 or alt1 <= alt2:
        return slow
    return slow + (fast - slow) * (height - alt2) / (alt1 - alt2)


def _setpoints(w: Any, dt: float, params: Mapping[str, float]) -> tuple[Vec3, float, float, bool]:
    """Velocity setpoint [m/s NED], yaw target [rad] or NaN, yaw-rate setpoint [rad/s] or NaN,
    and whether the horizontal part comes from a position target (auto steering for unicycles)."""
    n, e, d = w.pos_ned_m
    xy_p = _positive(params, "MPC_XY_P")
    z_p = _positive(params, "MPC_Z_P")
    acc_xy = _positive(params, "MPC_ACC_HOR")
    acc_z = min(_positive(params, "MPC_ACC_UP_MAX"), _positive(params, "MPC_ACC_DOWN_MAX"))
    mode = w.mode
    if mode is NavMode.OFFBOARD and w.setpoint is not None:
        sp = w.setpoint
        vel = []
        for i, cur in enumerate((n, e, d)):
            p, v, a = sp.pos_ned_m[i], sp.vel_m_s[i], sp.acc_m_s2[i]
            gain, acc = (xy_p, acc_xy) if i < 2 else (z_p, acc_z)
            if math.isfinite(p):
                vel.append(_axis_to(p - cur, gain, acc) + (v if math.isfinite(v) else 0.0))
            elif math.isfinite(v):
                vel.append(v)
            elif math.isfinite(a):
                vel.append(w.vel_ned_m_s[i] + a * dt)
            else:
                vel.append(0.0)  # a free axis brakes and holds (notes §6)
        pos_driven = math.isfinite(sp.pos_ned_m[0]) or math.isfinite(sp.pos_ned_m[1])
        return (vel[0], vel[1], vel[2]), sp.yaw_rad, sp.yaw_rate_rad_s, pos_driven
    if mode.needs_manual_control and _manual_ok(w, params):
        m = w.manual
        v_man = _positive(params, "MPC_VEL_MANUAL")
        fwd, right = _clamp(m.x, -1, 1) * v_man, _clamp(m.y, -1, 1) * v_man
        c, s = math.cos(w.yaw_rad), math.sin(w.yaw_rad)
        throttle = _clamp(m.z, 0, 1) * 2.0 - 1.0
        vz = -throttle * (params["MPC_Z_VEL_MAX_UP"] if throttle > 0 else params["MPC_Z_VEL_MAX_DN"])
        if abs(throttle) < 0.1:
            vz = 0.0
        rate = _clamp(m.r, -1, 1) * math.radians(_positive(params, "MC_YAWRATE_MAX"))
        return (c * fwd - s * right, s * fwd + c * right, vz), NAN, rate, False
    tn, te, td = w.target_ned_m
    k_auto, a_xy, a_z = AUTO_POSITION_GAIN, 0.5 * acc_xy, 0.5 * acc_z
    if mode is NavMode.AUTO_TAKEOFF:
        vz = max(-_positive(params, "MPC_TKO_SPEED"), _axis_to(td - d, k_auto, a_z))
        vx, vy = _axis_to(tn - n, k_auto, a_xy), _axis_to(te - e, k_auto, a_xy)
        return (vx, vy, vz), w.target_yaw_rad, NAN, False
    if mode is NavMode.AUTO_LAND or (mode is NavMode.AUTO_RTL and w.rtl_phase == 2):
        vx, vy = _axis_to(tn - n, k_auto, a_xy), _axis_to(te - e, k_auto, a_xy)
        if mode is NavMode.AUTO_RTL:
            hn, he, _ = w.home_ned_m
            vx, vy = _axis_to(hn - n, k_auto, a_xy), _axis_to(he - e, k_auto, a_xy)
        return (vx, vy, _land_speed(w, params)), w.target_yaw_rad, NAN, False
    # Hold / reposition / RTL climb and return / Mission stand-in: fly to the target point
    cruise = w.auto_speed_m_s if math.isfinite(w.auto_speed_m_s) else _positive(params, "MPC_XY_CRUISE")
    en, ee = tn - n, te - e
    dist = math.hypot(en, ee)
    speed = min(cruise, k_auto * dist, math.sqrt(2.0 * a_xy * dist))
    vx, vy = (en / dist * speed, ee / dist * speed) if dist > 1e-9 else (0.0, 0.0)
    vz = _axis_to(td - d, k_auto, a_z)
    if mode is NavMode.AUTO_RTL:
        vz = max(vz, -_positive(params, "MPC_Z_V_AUTO_UP"))
        if w.rtl_phase == 0:
            vx, vy = 0.0, 0.0
    return (vx, vy, vz), w.target_yaw_rad, NAN, True


def _kinematics(w: Any, dt: float, params: Mapping[str, float]) -> None:
    vn, ve, vd = w.vel_ned_m_s
    n, e, d = w.pos_ned_m
    if not w.armed:
        if w.landed:
            w.vel_ned_m_s = (0.0, 0.0, 0.0)
            w.yaw_rate_rad_s = 0.0
            return
        # motors off in the air: fall, horizontal speed decays
        acc = _positive(params, "MPC_ACC_HOR")
        v_xy = math.hypot(vn, ve)
        scale = max(0.0, v_xy - acc * dt) / v_xy if v_xy > 0 else 0.0
        new = (vn * scale, ve * scale, min(FALL_SPEED_MAX_M_S, vd + GRAVITY_M_S2 * dt))
        _integrate(w, new, dt)
        w.yaw_rate_rad_s = 0.0
        return

    (sn, se, sd), yaw_target, yaw_rate_sp, pos_driven = _setpoints(w, dt, params)
    unicycle = w.kinematics is Kinematics.UNICYCLE
    if unicycle and pos_driven and math.hypot(sn, se) > 0.2:
        yaw_target = math.atan2(se, sn)  # an auto mode steers a unicycle toward its target

    # speed limits
    v_max = _positive(params, "MPC_XY_VEL_MAX")
    s_xy = math.hypot(sn, se)
    if s_xy > v_max:
        sn, se = sn / s_xy * v_max, se / s_xy * v_max
    sd = _clamp(sd, -_positive(params, "MPC_Z_VEL_MAX_UP"), _positive(params, "MPC_Z_VEL_MAX_DN"))
    if not (math.isfinite(sn) and math.isfinite(se) and math.isfinite(sd)):
        sn = se = sd = 0.0  # cannot happen with validated inputs; never let NaN into the state

    # yaw
    yaw_limit = math.radians(_positive(params, "MOCK_UNI_YR_MAX" if unicycle else "MC_YAWRATE_MAX"))
    if w.landed:
        rate = 0.0
    elif math.isfinite(yaw_target):
        auto_limit = math.radians(_positive(params, "MPC_YAWRAUTO_MAX"))
        limit = min(auto_limit, yaw_limit) if unicycle else auto_limit
        rate = _clamp(_wrap_pi(yaw_target - w.yaw_rad) / dt, -limit, limit)
    elif math.isfinite(yaw_rate_sp):
        rate = _clamp(yaw_rate_sp, -yaw_limit, yaw_limit)
    else:
        rate = 0.0
    w.yaw_rad = _wrap_pi(w.yaw_rad + rate * dt)
    w.yaw_rate_rad_s = rate

    # vertical, with the asymmetric acceleration limits (down is positive)
    dv = sd - vd
    dv = _clamp(dv, -_positive(params, "MPC_ACC_UP_MAX") * dt, _positive(params, "MPC_ACC_DOWN_MAX") * dt)
    new_vd = vd + dv
    acc_xy = _positive(params, "MPC_ACC_HOR") * dt
    if w.landed:
        new_vn = new_ve = 0.0  # a landed multicopter does not slide; it must climb first
        new_vd = min(new_vd, 0.0)
    elif unicycle:
        c, s = math.cos(w.yaw_rad), math.sin(w.yaw_rad)
        u = vn * c + ve * s
        u_sp = sn * c + se * s  # lateral component ignored
        if pos_driven:
            u_sp = max(0.0, u_sp)  # steering to a point: turn on the spot rather than reverse
        u = _clamp(u + _clamp(u_sp - u, -acc_xy, acc_xy), -v_max, v_max)
        new_vn, new_ve = u * c, u * s
    else:
        dn, de = sn - vn, se - ve
        mag = math.hypot(dn, de)
        if mag > acc_xy:
            dn, de = dn / mag * acc_xy, de / mag * acc_xy
        new_vn, new_ve = vn + dn, ve + de
    _integrate(w, (new_vn, new_ve, new_vd), dt)
    climbing = sd < -0.05
    w.contact_s = (w.contact_s + dt) if (w.pos_ned_m[2] >= -1e-6 and not climbing) else 0.0


def _integrate(w: Any, new_vel: Vec3, dt: float) -> None:
    vn, ve, vd = w.vel_ned_m_s
    n, e, d = w.pos_ned_m
    n += 0.5 * (vn + new_vel[0]) * dt
    e += 0.5 * (ve + new_vel[1]) * dt
    d += 0.5 * (vd + new_vel[2]) * dt
    if d >= 0.0:  # the ground
        d = 0.0
        new_vel = (new_vel[0], new_vel[1], min(new_vel[2], 0.0))
    w.pos_ned_m = (n, e, d)
    w.vel_ned_m_s = new_vel
    if not w.armed:
        w.contact_s = (w.contact_s + dt) if d >= -1e-6 else 0.0


def _land_detector(w: Any, dt: float, params: Mapping[str, float]) -> None:
    d = w.pos_ned_m[2]
    if w.landed:
        if d < -LIFTOFF_HEIGHT_M:
            w.landed = False
            w.contact_s = 0.0
            if w.armed:
                w.took_off = True
                _say(w, Severity.INFO, "Takeoff detected")
        return
    if w.contact_s >= LAND_DETECT_S or (not w.armed and d >= 0.0):
        w.landed = True
        w.landed_at_s = w.time_s
        w.vel_ned_m_s = (0.0, 0.0, 0.0)
        if w.armed:
            _say(w, Severity.INFO, "Landing detected")
            w.target_ned_m = w.pos_ned_m


def _auto_disarm(w: Any, params: Mapping[str, float]) -> None:
    if not w.armed:
        return
    if w.took_off:
        limit = params["COM_DISARM_LAND"]
        if w.landed and limit > 0 and w.time_s - w.landed_at_s >= limit:
            _disarm(w, "Disarmed by landing")
    else:
        limit = params["COM_DISARM_PRFLT"]
        if limit > 0 and w.time_s - w.armed_at_s >= limit + max(0.0, params["COM_SPOOLUP_TIME"]):
            _disarm(w, "Disarmed by auto preflight disarming")
