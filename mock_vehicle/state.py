"""The vehicle's state: one immutable ``VehicleState`` and the views derived from it.

Owns the fields of the model's state (truth, controller, estimator, modes, timers) and the
pure questions asked of it (can it arm, can a mode run, what HEARTBEAT and EXTENDED_SYS_STATE
say). It must not change a state: ``mock_vehicle.model.step`` does that.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from mock_vehicle import estimator
from mock_vehicle.estimator import EkfState
from mock_vehicle.inputs import Event, LandedState, ManualControl, OffboardSetpoint, Result
from mock_vehicle.kinematics import Kinematics, manual_ok
from mock_vehicle.modes import MavState, NavMode

__all__ = ["VehicleState", "arming_ok", "can_run", "initial_state", "offboard_ok"]

Vec3 = tuple[float, float, float]
NAN = float("nan")


@dataclass(frozen=True)
class VehicleState:
    """Everything the model knows about one vehicle. Positions: local NED about its origin."""

    time_s: float = 0.0
    """Seconds since boot (sum of the steps)."""
    kinematics: Kinematics = Kinematics.PX4
    """Motion model (``mock_vehicle.kinematics``)."""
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
    acc_ned_m_s2: Vec3 = (0.0, 0.0, 0.0)
    """True acceleration of the last step [m/s^2; local NED] (the tilt shown in ATTITUDE,
    except with PX4 kinematics; there it is the D term's input)."""
    vel_int_m_s2: Vec3 = (0.0, 0.0, 0.0)
    """PX4 velocity controller: integrator [m/s^2; local NED]."""
    vel_dot_m_s2: Vec3 = (0.0, 0.0, 0.0)
    """PX4 velocity controller: low-passed velocity derivative (MPC_VELD_LP) [m/s^2; NED]."""
    acc_lag_m_s2: Vec3 = (0.0, 0.0, 0.0)
    """PX4: thrust acceleration after the attitude/motor lag, hover removed [m/s^2; local NED]
    (the tilt shown in ATTITUDE)."""
    vel_traj_m_s: Vec3 = (NAN, NAN, NAN)
    """PX4: the auto/manual modes' acceleration-limited velocity setpoint [m/s; NED]; NaN in
    offboard (PX4 feeds offboard setpoints straight to the controller)."""
    vz_sp_m_s: float = NAN
    """Down velocity of the trajectory setpoint [m/s]; NaN without one (land detector)."""
    ekf: EkfState | None = None
    """Estimator error process (``Kinematics.PX4`` only; None: telemetry is the truth)."""
    ekf_pos_err_m: Vec3 = (0.0, 0.0, 0.0)
    """Estimate minus truth, slow part, at ``time_s`` [m; local NED]."""
    ekf_vel_err_m_s: Vec3 = (0.0, 0.0, 0.0)
    """Estimate minus truth, slow part, at ``time_s`` [m/s; local NED]."""
    armed: bool = False
    landed: bool = True
    """Land-detector output."""
    contact_s: float = 0.0
    """How long the land detector's ground-contact condition has held [s]."""
    mode: NavMode = NavMode.AUTO_LOITER
    """Active navigation state (what HEARTBEAT shows)."""
    user_mode: NavMode = NavMode.AUTO_LOITER
    """What the user asked for (CURRENT_MODE.intended_custom_mode)."""
    after_disarm_mode: NavMode = NavMode.AUTO_LOITER
    """Last user mode that allows arming: the mode after a disarm (docs/px4-facts.md §2.1)."""
    mode_ever_changed: bool = False
    failsafe: bool = False
    """A failsafe overrides the user's mode (system_status CRITICAL)."""
    offboard_lost: bool = False
    """The failsafe is the offboard-loss one, which ends when setpoints come back (``failsafe``)."""
    terminated: bool = False
    armed_at_s: float = 0.0
    took_off: bool = False
    """Airborne at some time since arming (selects COM_DISARM_LAND over COM_DISARM_PRFLT)."""
    landed_at_s: float = 0.0
    liftoff_s: float = 0.0
    """Model time of the last liftoff [s] (the velocity estimate's in-flight error grows from it)."""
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
        return offboard_ok(self, params)

    def manual_ok(self, params: Mapping[str, float]) -> bool:
        """A MANUAL_CONTROL source younger than COM_RC_LOSS_T exists."""
        return manual_ok(self, params)

    def can_run(self, mode: NavMode, params: Mapping[str, float]) -> bool:
        """Whether ``mode`` could fly now (mode_requirements.cpp, reduced to the mock's inputs)."""
        return can_run(self, mode, params)

    def arming_ok(self, params: Mapping[str, float]) -> bool:
        """Preflight checks for the current mode pass (HEARTBEAT STANDBY, SYS_STATUS PREARM)."""
        return arming_ok(self, params)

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


def offboard_ok(s: Any, params: Mapping[str, float]) -> bool:
    return s.setpoint is not None and s.time_s - s.setpoint_time_s <= params["COM_OF_LOSS_T"]


def can_run(s: Any, mode: NavMode, params: Mapping[str, float]) -> bool:
    if mode is NavMode.OFFBOARD:
        return offboard_ok(s, params)
    if mode.needs_manual_control:
        return manual_ok(s, params)
    if mode in (NavMode.AUTO_MISSION, NavMode.TERMINATION):
        return False  # the mock has no mission; termination is not a selectable mode
    return True


def arming_ok(s: Any, params: Mapping[str, float]) -> bool:
    return (
        not s.terminated
        and params["MOCK_HEALTH_FAIL"] == 0
        and not s.mode.prevents_arming
        and can_run(s, s.mode, params)
    )


def initial_state(
    kinematics: Kinematics = Kinematics.PX4,
    yaw_rad: float = 0.0,
    origin_alt_m: float = 0.0,
    seed: int = 0,
    sysid: int = 1,
) -> VehicleState:
    """A vehicle just booted on the ground at its origin, disarmed, in Hold.

    Args:
        kinematics: the motion model; ``Kinematics.PX4`` also gets an estimator error.
        yaw_rad: heading at boot [rad].
        origin_alt_m: AMSL altitude of the local origin [m].
        seed: ``--seed``; with ``sysid`` it alone decides the estimator error.
        sysid: the vehicle's system id.
    """
    return VehicleState(
        kinematics=kinematics,
        yaw_rad=yaw_rad,
        home_yaw_rad=yaw_rad,
        target_yaw_rad=yaw_rad,
        origin_alt_m=origin_alt_m,
        ekf=estimator.boot(seed, sysid) if kinematics is Kinematics.PX4 else None,
    )
