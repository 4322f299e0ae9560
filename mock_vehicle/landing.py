"""The mock's landing glue: applying the land detector's verdict, and auto-disarm.

Owns what follows from ``mock_vehicle.land_detector``'s decision (``_land_detector``: "Takeoff
detected" / "Landing detected", ``landed``, ``liftoff_s``, ``landed_at_s``, the hold target on
touchdown, the PX4 detector's ground-contact timer) and the auto-disarm timers
(``_auto_disarm``: COM_DISARM_LAND after a landing, COM_DISARM_PRFLT plus COM_SPOOLUP_TIME
when armed and never taken off). The decision itself stays in ``land_detector``.

Rules: pure, as ``mock_vehicle.model``: no sockets, no clock, no logging; time only as ``dt``
and the working state's ``time_s``, advanced by ``model.step``. Called once per sub-step by
``model._advance``, after the physics, on the working copy ``w``. Imports run one way:
``model`` -> this module -> ``commander`` (``_say``, ``_disarm``), land_detector, kinematics.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from mock_vehicle.commander import _disarm, _say
from mock_vehicle.inputs import Severity
from mock_vehicle.kinematics import Kinematics, nav_pos
from mock_vehicle.land_detector import LAND_DETECT_S, LIFTOFF_HEIGHT_M, PX4_LAND_DETECT_S, ground_contact_px4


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
