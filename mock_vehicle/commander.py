"""The mock's commander: applying a command to the working state, and entering a flight mode.

Owns what a command does (``_apply``: offboard setpoints, manual control, arm and disarm, mode
requests with PX4's acceptance rules, takeoff, land, return, reposition, set home, terminate,
reboot), how a mode is entered and targeted (``_enter``, ``_enter_rtl``, ``_user_select``), and
the small transitions the failsafes and the landing glue share with it: ``_say`` (a
STATUSTEXT into the step's events) and ``_disarm``.

Rules: pure, as ``mock_vehicle.model``: no sockets, no clock, no logging; time only as the
working state's ``time_s`` (the sum of ``model.step``'s ``dt_s``), which stamps what a command
sets (setpoint, manual control, arming times). Functions act on ``model.step``'s working copy ``w`` (a SimpleNamespace with
``VehicleState``'s fields), never on a frozen state. Imports run one way:
``model`` -> ``failsafe``, ``landing`` -> this module -> state, inputs, kinematics, modes,
estimator, land_detector; nothing here imports ``model``, ``failsafe`` or ``landing``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

from mock_vehicle import estimator
from mock_vehicle.inputs import (
    Arm,
    Command,
    Disarm,
    Event,
    Land,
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
from mock_vehicle.kinematics import nav_pos, stop_point
from mock_vehicle.land_detector import LIFTOFF_HEIGHT_M
from mock_vehicle.modes import NavMode, mode_from_set_mode
from mock_vehicle.state import arming_ok, can_run, initial_state

NAN = float("nan")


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
