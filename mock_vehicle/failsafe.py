"""The mock's failsafes: an armed vehicle that loses offboard or manual control, and what it does.

Owns the loss checks (``_failsafes``: offboard setpoints older than COM_OF_LOSS_T in Offboard,
manual control older than COM_RC_LOSS_T in a mode that needs it) and their actions
(``_failsafe_action``, numbered as COM_OBL_RC_ACT; NAV_RCL_ACT is mapped onto that numbering),
with PX4's fallback to Return when the chosen mode needs manual control it does not have.
A failsafe acts once: it sets ``failsafe``, which a mode request, takeoff, arming or disarming
clears (``mock_vehicle.commander``). The offboard-loss one also ends when setpoints come back
while the user's mode is still Offboard: in PX4 it is a mode fallback that clears with its
condition (``failsafe.cpp`` checkModeFallback, ``framework.h`` ClearCondition::WhenConditionClears),
so the vehicle is in Offboard again at the first fresh setpoint (seen on PX4 SITL: Hold for the
2 s an agent was stopped, then Offboard).

Rules: pure, as ``mock_vehicle.model``: no sockets, no clock, no logging; time only as the
working state's ``time_s``, advanced by ``model.step`` in ``dt_s`` steps. Called once per
sub-step by ``model._advance`` on the working copy ``w``. Imports run one way: ``model`` ->
this module -> ``commander`` (``_say``, ``_disarm``, ``_enter``), kinematics, modes, inputs.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from mock_vehicle.commander import _disarm, _enter, _say
from mock_vehicle.inputs import Severity
from mock_vehicle.kinematics import manual_ok
from mock_vehicle.modes import NavMode


def _failsafes(w: Any, params: Mapping[str, float]) -> None:
    if not w.armed:
        return
    t = w.time_s
    if w.failsafe:
        if (w.offboard_lost and w.user_mode is NavMode.OFFBOARD and w.setpoint is not None
                and t - w.setpoint_time_s <= params["COM_OF_LOSS_T"]):
            w.failsafe = w.offboard_lost = False
            _enter(w, NavMode.OFFBOARD, params)
        return
    if w.mode is NavMode.OFFBOARD:
        if w.setpoint is None or t - w.setpoint_time_s > params["COM_OF_LOSS_T"]:
            _say(w, Severity.CRITICAL, "Failsafe activated")
            _failsafe_action(w, int(params["COM_OBL_RC_ACT"]), params, manual_fallback=True)
            w.offboard_lost = w.failsafe
    elif w.mode.needs_manual_control:
        if w.manual is None or t - w.manual_time_s > params["COM_RC_LOSS_T"]:
            _say(w, Severity.CRITICAL, "Failsafe activated")
            w.offboard_lost = False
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
