"""The pure vehicle model: flight modes, arming, failsafes, landed detection, auto-disarm.

Rule 1: no sockets, no clock, no logging. Time enters only as ``dt_s``; the model keeps its
own ``time_s`` (seconds since the vehicle booted) by summing the steps.
Rule 2: the state is immutable. ``step(state, command, dt_s, params)`` returns a new
``VehicleState``; what happened during the step (the command's MAV_RESULT and the STATUSTEXTs
PX4 would print) is carried in the returned state's ``result`` and ``events``.

The state and its derived views are in ``mock_vehicle.state``, the commands in
``mock_vehicle.inputs``, the physics in ``mock_vehicle.kinematics`` (and
``multicopter`` for ``Kinematics.PX4``), the estimator error in ``mock_vehicle.estimator`` and
the landing decision in ``mock_vehicle.land_detector``. Positions are local NED about the
vehicle's own origin (its spawn point, on the ground): down <= 0. ``pos_ned_m`` and
``vel_ned_m_s`` are the truth; with ``Kinematics.PX4`` the vehicle navigates (targets, holds,
position setpoints) on its estimate, the truth plus ``ekf_pos_err_m``, as PX4 does on its EKF.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from types import SimpleNamespace
from typing import Any

from mock_vehicle import estimator
from mock_vehicle.inputs import (
    Arm,
    Command,
    Disarm,
    Event,
    Land,
    LandedState,
    ManualControl,
    OffboardSetpoint,
    Reboot,
    Reposition,
    Result,
    ReturnToLaunch,
    SetHome,
    SetMode,
    Severity,
    Takeoff,
    Terminate,
)
from mock_vehicle.kinematics import Kinematics, advance_kinematics, manual_ok, nav_pos, stop_point
from mock_vehicle.land_detector import LAND_DETECT_S, LIFTOFF_HEIGHT_M, PX4_LAND_DETECT_S, ground_contact_px4
from mock_vehicle.modes import NavMode, mode_from_set_mode
from mock_vehicle.state import VehicleState, arming_ok, can_run, initial_state

__all__ = [
    "Arm",
    "Command",
    "Disarm",
    "Event",
    "Kinematics",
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
    "VehicleState",
    "initial_state",
    "step",
]

Vec3 = tuple[float, float, float]
NAN = float("nan")
FORCE_ARM_MAGIC = 21196
#: Longest physics sub-step [s] of the ideal kinematics (acceleration limits), ...
SUBSTEP_S = 0.05
#: ... and of PX4's velocity loop (PX4 runs it at ~100 Hz; the server ticks at 60 Hz).
PX4_SUBSTEP_S = 0.02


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
        if w.ekf is not None and not isinstance(command, OffboardSetpoint):
            # a command may take the estimate as a target: make it current
            w.ekf_pos_err_m, w.ekf_vel_err_m_s = estimator.errors(w.ekf, w.time_s, params,
                                                                  _in_air_s(w), w.vel_ned_m_s)
        _apply(w, command, params)
    if math.isfinite(dt_s) and dt_s > 0:
        remaining = dt_s
        substep = PX4_SUBSTEP_S if w.kinematics is Kinematics.PX4 and not (w.landed and not w.armed) else SUBSTEP_S
        while remaining > 1e-9:
            h = min(remaining, substep)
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
            # home stays in the truth's frame, as GPS_GLOBAL_ORIGIN (module estimator)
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
            ekf = w.ekf
            fresh = initial_state(w.kinematics, w.yaw_rad, w.origin_alt_m)
            for name, value in fresh.__dict__.items():
                if name not in ("pos_ned_m", "time_s"):
                    setattr(w, name, value)
            w.events = []
            if ekf is not None:
                w.ekf = estimator.reboot(ekf, w.time_s)
                w.ekf_pos_err_m, w.ekf_vel_err_m_s = estimator.errors(w.ekf, w.time_s, params)
            w.home_ned_m = w.pos_ned_m
            w.target_ned_m = nav_pos(w)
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
    if not force and not arming_ok(w, params):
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
        w.target_ned_m = nav_pos(w)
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
    w.target_ned_m = nav_pos(w)
    w.target_yaw_rad = w.yaw_rad
    _say(w, Severity.INFO, text)


def _request_mode(w: Any, mode: NavMode, params: Mapping[str, float]) -> Result:
    """A user mode change (DO_SET_MODE, NAV_LAND, NAV_RTL, ...), with PX4's acceptance rules."""
    if w.terminated:
        return Result.TEMPORARILY_REJECTED
    if w.armed and mode is not NavMode.AUTO_LAND:
        if not can_run(w, mode, params):
            _say(w, Severity.CRITICAL, f"Switching to {mode.label} is currently not available")
            return Result.TEMPORARILY_REJECTED
    same = mode is w.mode and not w.failsafe
    _user_select(w, mode)
    w.failsafe = False
    if not same:  # a resend of the active mode must not re-target (idempotence)
        _enter(w, mode, params)
    return Result.ACCEPTED


def _enter(w: Any, mode: NavMode, params: Mapping[str, float]) -> None:
    """Switch the active navigation state and set up its targets."""
    w.mode = mode
    w.auto_speed_m_s = NAN
    if mode is NavMode.AUTO_TAKEOFF:
        n, e, d = nav_pos(w)
        w.target_ned_m = (n, e, d - max(0.0, params["MIS_TAKEOFF_ALT"]))
        w.target_yaw_rad = w.yaw_rad
    elif mode is NavMode.AUTO_RTL:
        _enter_rtl(w, params)
    elif mode is NavMode.OFFBOARD:
        pass
    else:
        w.target_ned_m = stop_point(w, params)
        w.target_yaw_rad = w.yaw_rad


def _enter_rtl(w: Any, params: Mapping[str, float]) -> None:
    n, e, d = nav_pos(w)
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
    n, e, d = nav_pos(w)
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
    cur = nav_pos(w)
    w.target_ned_m = tuple(t if math.isfinite(t) else c for t, c in zip(cmd.target_ned_m, cur))
    w.target_ned_m = (w.target_ned_m[0], w.target_ned_m[1], min(0.0, w.target_ned_m[2]))
    w.target_yaw_rad = cmd.yaw_rad if math.isfinite(cmd.yaw_rad) else w.yaw_rad
    w.auto_speed_m_s = cmd.speed_m_s if math.isfinite(cmd.speed_m_s) and cmd.speed_m_s > 0 else NAN
    return Result.ACCEPTED


# ---------------------------------------------------------------------------- time


def _in_air_s(w: Any) -> float:
    """Seconds since liftoff; 0 while landed or touching the ground."""
    return 0.0 if w.landed or w.pos_ned_m[2] >= -1e-6 else w.time_s - w.liftoff_s


def _advance(w: Any, dt: float, params: Mapping[str, float]) -> None:
    w.time_s += dt
    if w.ekf is not None:
        drifting = w.armed and not w.landed and w.pos_ned_m[2] >= -1e-6
        # The velocity error of the step just flown builds up in the position estimate.
        w.ekf = estimator.integrate_velocity_error(w.ekf, w.ekf_vel_err_m_s, dt, params)
        w.ekf = estimator.advance(w.ekf, w.time_s, dt, drifting, params)
        w.ekf_pos_err_m, w.ekf_vel_err_m_s = estimator.errors(w.ekf, w.time_s, params,
                                                              _in_air_s(w), w.vel_ned_m_s)
    _failsafes(w, params)
    _mode_progress(w, params)
    advance_kinematics(w, dt, params)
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
    if target.needs_manual_control and not (manual_fallback and manual_ok(w, params)):
        target = NavMode.AUTO_RTL  # PX4's mode fallback without manual control ends in Return
    w.failsafe = True
    _enter(w, target, params)


def _mode_progress(w: Any, params: Mapping[str, float]) -> None:
    if not w.armed or w.landed and w.mode is not NavMode.AUTO_TAKEOFF:
        return
    n, e, d = nav_pos(w)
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


def _land_detector(w: Any, dt: float, params: Mapping[str, float]) -> None:
    """Apply ``mock_vehicle.land_detector``'s verdict."""
    d = w.pos_ned_m[2]
    if w.landed:
        if d < -LIFTOFF_HEIGHT_M:
            w.landed = False
            w.contact_s = 0.0
            w.liftoff_s = w.time_s
            if w.armed:
                w.took_off = True
                _say(w, Severity.INFO, "Takeoff detected")
        return
    if w.kinematics is Kinematics.PX4:
        if w.armed:
            w.contact_s = w.contact_s + dt if ground_contact_px4(w, params) else 0.0
        detected = w.contact_s >= PX4_LAND_DETECT_S - 1e-9
    else:
        detected = w.contact_s >= LAND_DETECT_S
    if detected or (not w.armed and d >= 0.0):
        w.landed = True
        w.landed_at_s = w.time_s
        w.vel_ned_m_s = (0.0, 0.0, 0.0)
        if w.armed:
            _say(w, Severity.INFO, "Landing detected")
            w.target_ned_m = nav_pos(w)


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
