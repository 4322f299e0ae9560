"""When the mock says "landed": its two land detectors, as pure predicates on the working state.

Owns the decision only; ``mock_vehicle.landing`` applies it (STATUSTEXTs, targets,
auto-disarm). No sockets, no clock.

* ``Kinematics.PX4``: PX4's multicopter land detector
  (``src/modules/land_detector/MulticopterLandDetector.cpp``, ``LandDetector.cpp``), judged on
  the vehicle's *estimated* velocity. Ground contact (``_get_ground_contact_state``) holds while

      low thrust                      (the mock: the true vehicle rests on the ground)
      and |v_z,est| < LNDMC_Z_VEL_MAX (x 2.5 once landed)         no vertical movement
      and |v_xy,est| <= LNDMC_XY_VEL_MAX                          no horizontal movement
      and v_sp,z >= 1.1 LNDMC_Z_VEL_MAX until "maybe landed"      commanded descent

  and "landed" follows after three hysteresis stages of ``PX4_LAND_DETECT_S / 3`` each (ground
  contact, maybe landed, landed; PX4's ``land_detection_time`` is 1 s without a distance
  sensor; this PX4 build has no LNDMC_TRIG_TIME). v_sp,z is the trajectory setpoint's down
  velocity: NaN for offboard position-only setpoints, which therefore never land, as on PX4.
  An estimate that keeps sinking faster than LNDMC_Z_VEL_MAX (MOCK_EKF_Z_DRIFT) blocks the
  detection for ever: the vehicle stays armed in its landing mode, as once seen on real PX4.
* the other kinematics: ``LAND_DETECT_S`` of continuous true ground contact without a climb
  command (the mock's original detector).

With either, a disarmed vehicle that touches the ground is landed at once, and a landed one
takes off when the truth is ``LIFTOFF_HEIGHT_M`` above the ground.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

__all__ = ["LAND_DETECT_S", "LIFTOFF_HEIGHT_M", "PX4_LAND_DETECT_S", "ground_contact_px4"]

#: Continuous ground contact before the non-PX4 kinematics say "landed" [s].
LAND_DETECT_S = 0.5
#: PX4's land detection time: three hysteresis stages of a third each [s].
PX4_LAND_DETECT_S = 1.0
#: Height above the ground at which a climbing vehicle counts as airborne [m].
LIFTOFF_HEIGHT_M = 0.05
#: PX4 widens the vertical threshold by this factor once landed.
_LANDED_WIDENING = 2.5


def ground_contact_px4(w: Any, params: Mapping[str, float]) -> bool:
    """PX4's ground-contact condition for the armed working state ``w`` (module docstring).

    ``w.contact_s`` (how long it has held) decides whether commanded descent is still needed:
    PX4 requires it until the "maybe landed" stage, two thirds of ``PX4_LAND_DETECT_S``.
    """
    if w.pos_ned_m[2] < -1e-6:
        return False  # in the air: the thrust is not low
    z_max = params["LNDMC_Z_VEL_MAX"]
    vn, ve, vd = w.vel_ned_m_s
    en, ee, ed = w.ekf_vel_err_m_s
    vz = vd + ed
    if abs(vz) >= (z_max * _LANDED_WIDENING if w.landed else z_max):
        return False  # vertical movement (PX4 also accepts the z derivative; same here)
    xy_max = params["LNDMC_XY_VEL_MAX"]
    if (vn + en) ** 2 + (ve + ee) ** 2 > xy_max * xy_max:
        return False  # horizontal movement
    if w.contact_s < PX4_LAND_DETECT_S * 2.0 / 3.0:
        vz_sp: float = w.vz_sp_m_s
        return vz_sp >= 1.1 * z_max  # NaN (no velocity setpoint) compares False
    return True
