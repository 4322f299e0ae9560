"""The pure vehicle model: one step of flight modes, arming, failsafes, landing, auto-disarm.

Rule 1: no sockets, no clock, no logging. Time enters only as ``dt_s``; the model keeps its
own ``time_s`` (seconds since the vehicle booted) by summing the steps.
Rule 2: the state is immutable. ``step(state, command, dt_s, params)`` returns a new
``VehicleState``; what happened during the step (the command's MAV_RESULT and the STATUSTEXTs
PX4 would print) is carried in the returned state's ``result`` and ``events``.

This module owns the step itself (thaw the state into a working copy, apply the command,
advance in sub-steps, freeze) and the per-sub-step order in ``_advance``: estimator, failsafes,
the flight modes' progress (``_mode_progress``: takeoff reached, RTL's phases), physics, land
detector, auto-disarm. Its parts: the commands and mode entry in ``mock_vehicle.commander``,
the failsafes in ``mock_vehicle.failsafe``, the landing glue and auto-disarm in
``mock_vehicle.landing``; imports run one way (model -> failsafe, landing -> commander).
The state and its derived views are in ``mock_vehicle.state``, the commands in
``mock_vehicle.inputs``, the physics in ``mock_vehicle.kinematics`` (and
``multicopter`` for ``Kinematics.PX4``), the estimator error in ``mock_vehicle.estimator`` and
the landing decision in ``mock_vehicle.land_detector``. Positions are local NED about the
vehicle's own origin (its spawn point, on the ground): down <= 0. ``pos_ned_m`` and
``vel_ned_m_s`` are the truth; with ``Kinematics.PX4`` the vehicle navigates (targets, holds,
position setpoints) on its estimate, the truth plus ``ekf_pos_err_m``, as PX4 does on its EKF.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from types import SimpleNamespace
from typing import Any

from mock_vehicle import estimator, inputs
from mock_vehicle.commander import _apply, _say, _user_select
from mock_vehicle.failsafe import _failsafes
from mock_vehicle.inputs import *  # noqa: F403 - the model's commands and events, re-exported
from mock_vehicle.inputs import Command, OffboardSetpoint, Severity
from mock_vehicle.kinematics import Kinematics, advance_kinematics, nav_pos
from mock_vehicle.landing import _auto_disarm, _land_detector
from mock_vehicle.modes import NavMode
from mock_vehicle.state import VehicleState, initial_state

__all__ = [*inputs.__all__, "Kinematics", "VehicleState", "initial_state", "step"]

Vec3 = tuple[float, float, float]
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
