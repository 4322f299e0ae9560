"""Unit tests of the pure mock-vehicle model: no sockets, no clock; time passes only through dt."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mock_vehicle import model
from mock_vehicle.geo import GeoOrigin
from mock_vehicle.model import (
    Arm,
    Disarm,
    Kinematics,
    Land,
    LandedState,
    ManualControl,
    OffboardSetpoint,
    Reposition,
    Result,
    ReturnToLaunch,
    SetMode,
    Takeoff,
    Terminate,
    initial_state,
    step,
)
from mock_vehicle.modes import MavState, NavMode, base_mode_for, custom_mode_for, mode_from_set_mode
from mock_vehicle.offboard import SetpointRejected, decode_local_ned, type_mask_for
from mock_vehicle.params import (
    MAV_PARAM_TYPE_INT32,
    MAV_PARAM_TYPE_REAL32,
    ParamStore,
    decode_param_value,
    encode_param_value,
    parse_param_assignment,
)

NAN = float("nan")
HOLD = SetMode(1, 4, 3)
OFFBOARD = SetMode(1, 6, 0)
POSCTL = SetMode(1, 3, 0)


def params(**overrides: float) -> ParamStore:
    return ParamStore(1, overrides)


def run(state: model.VehicleState, p: ParamStore, seconds: float, dt: float = 0.02,
        setpoint: OffboardSetpoint | None = None) -> tuple[model.VehicleState, list[str]]:
    """Advance ``seconds``, re-sending ``setpoint`` every step if given; collect event texts."""
    texts: list[str] = []
    for _ in range(int(round(seconds / dt))):
        state = step(state, setpoint, dt, p)
        texts += [e.text for e in state.events]
    return state, texts


def texts_of(state: model.VehicleState) -> list[str]:
    return [e.text for e in state.events]


def airborne(p: ParamStore, kinematics: Kinematics = Kinematics.SINGLE_INTEGRATOR) -> model.VehicleState:
    s = step(initial_state(kinematics), Arm(), 0, p)
    s = step(s, Takeoff(), 0, p)
    s, _ = run(s, p, 6.0)
    assert s.mode is NavMode.AUTO_LOITER and not s.landed, s
    return s


# ---------------------------------------------------------------- encodings (§2, §14 tables)


@pytest.mark.parametrize(
    ("mode", "armed", "offboard_ok", "custom", "base"),
    [
        (NavMode.AUTO_LOITER, False, False, 50593792, 29),
        (NavMode.AUTO_LOITER, True, False, 50593792, 157),
        (NavMode.AUTO_TAKEOFF, False, False, 33816576, 29),
        (NavMode.AUTO_MISSION, False, False, 67371008, 29),
        (NavMode.AUTO_RTL, True, False, 84148224, 157),
        (NavMode.AUTO_LAND, False, False, 100925440, 29),
        (NavMode.POSCTL, False, False, 196608, 81),
        (NavMode.ALTCTL, False, False, 131072, 81),
        (NavMode.MANUAL, False, False, 65536, 81),
        (NavMode.STABILIZED, False, False, 458752, 81),
        (NavMode.ACRO, False, False, 327680, 65),
        (NavMode.OFFBOARD, False, False, 393216, 1),
        (NavMode.OFFBOARD, False, True, 393216, 17),
        (NavMode.OFFBOARD, True, True, 393216, 145),
    ],
)
def test_heartbeat_mode_encoding_matches_px4_sitl_table(mode, armed, offboard_ok, custom, base):
    assert custom_mode_for(mode) == custom
    assert base_mode_for(mode, armed, offboard_ok) == base


def test_do_set_mode_decoding_follows_px4_rules():
    assert mode_from_set_mode(1, 4, 0) is NavMode.AUTO_MISSION  # AUTO without sub mode
    assert mode_from_set_mode(1, 4, 99) is None  # unsupported auto mode
    assert mode_from_set_mode(156, NAN, NAN) is NavMode.AUTO_MISSION  # AUTO flag, no CUSTOM flag
    assert mode_from_set_mode(64 | 8, 0, 0) is NavMode.POSCTL
    assert mode_from_set_mode(64 | 16, 0, 0) is NavMode.STABILIZED
    assert mode_from_set_mode(64, 0, 0) is NavMode.MANUAL
    assert mode_from_set_mode(NAN, NAN, NAN) is None
    assert mode_from_set_mode(129, 6, NAN) is NavMode.OFFBOARD  # armed flag + NaN sub from MAVSDK


def test_system_status_rules():
    p = params()
    s = initial_state()
    assert s.system_status(p) is MavState.STANDBY
    s = step(s, POSCTL, 0, p)
    assert s.result is Result.ACCEPTED and s.system_status(p) is MavState.UNINIT  # no manual control
    s = step(s, HOLD, 0, p)
    s = step(s, Arm(), 0, p)
    assert s.system_status(p) is MavState.ACTIVE


def test_int32_params_travel_bytewise():
    wire = encode_param_value(MAV_PARAM_TYPE_INT32, 10040)
    assert wire != 10040.0
    assert decode_param_value(MAV_PARAM_TYPE_INT32, wire) == 10040
    assert decode_param_value(MAV_PARAM_TYPE_REAL32, encode_param_value(MAV_PARAM_TYPE_REAL32, 2.5)) == 2.5


def test_param_store_refuses_what_px4_does_not_answer():
    p = params()
    assert not p.set("NO_SUCH_PARAM", MAV_PARAM_TYPE_REAL32, 1.0)
    assert not p.set("MIS_TAKEOFF_ALT", MAV_PARAM_TYPE_INT32, 1.0)  # type mismatch
    assert not p.set("MIS_TAKEOFF_ALT", MAV_PARAM_TYPE_REAL32, NAN)
    assert p.set("MIS_TAKEOFF_ALT", MAV_PARAM_TYPE_REAL32, 4.0) and p["MIS_TAKEOFF_ALT"] == 4.0
    assert p.set("COM_OBL_RC_ACT", MAV_PARAM_TYPE_INT32, encode_param_value(MAV_PARAM_TYPE_INT32, 4))
    assert p["COM_OBL_RC_ACT"] == 4


@pytest.mark.parametrize(
    ("text", "message"),
    [("FOO=1", r"FOO: unknown parameter"), ("MIS_TAKEOFF_ALT", r"NAME=VALUE"),
     ("MIS_TAKEOFF_ALT=abc", r"must be a number"), ("COM_OBL_RC_ACT=1.5", r"INT32"),
     ("MIS_TAKEOFF_ALT=nan", r"finite")],
)
def test_param_assignment_errors_name_the_parameter(text, message):
    with pytest.raises(ValueError, match=message):
        parse_param_assignment(text)


def test_geo_projection_round_trips_to_below_a_millimetre():
    origin = GeoOrigin(47.397742, 8.545594, 488.0)
    for n, e in [(0, 0), (5, -3), (1000, 2000), (-250.5, 12.25)]:
        lat, lon = origin.reproject(n, e)
        n2, e2 = origin.project(lat, lon)
        assert abs(n2 - n) < 1e-3 and abs(e2 - e) < 1e-3


# ---------------------------------------------------------------- setpoint decoding (§6)


def test_type_mask_helper_builds_mavsdk_masks():
    assert type_mask_for(velocity=True, yaw=True) == 0x9C7
    assert type_mask_for(velocity=True) == 0xDC7
    assert type_mask_for(velocity=True, yaw_rate=True) == 0x5C7
    assert type_mask_for(position=True, yaw=True) == 0x9F8


def test_setpoint_decoding_rejections():
    z3 = (0.0, 0.0, 0.0)
    assert decode_local_ned(7, 0x9C7, z3, (1, 0, 0), z3, 0, 0).reason == "frame"
    assert decode_local_ned(1, 0x9C7 | 512, z3, (1, 0, 0), z3, 0, 0).reason == "force"
    assert decode_local_ned(1, 0x9C7, z3, (NAN, 0, 0), z3, 0, 0).reason == "non_finite"
    assert decode_local_ned(1, 0x9C7, z3, (math.inf, 0, 0), z3, 0, 0).reason == "non_finite"
    assert decode_local_ned(1, 0xFFF & ~0x200 & ~0x400, z3, z3, z3, 1.0, 0).reason == "empty"
    # NaN in an *ignored* field is fine
    ok = decode_local_ned(1, 0xDC7, (NAN, NAN, NAN), (1, 0, 0), (NAN, NAN, NAN), NAN, NAN)
    assert isinstance(ok, OffboardSetpoint) and math.isnan(ok.yaw_rad)
    # body frame: position unsupported; a partial velocity is dropped entirely
    body = decode_local_ned(8, 0x9F8, (1, 2, 3), z3, z3, 0, 0)
    assert isinstance(body, SetpointRejected) and body.reason == "empty"


# ---------------------------------------------------------------- arming (§5.2)


def test_arm_sets_home_and_is_idempotent():
    p = params()
    s = step(initial_state(), Arm(), 0, p)
    assert s.armed and s.result is Result.ACCEPTED and texts_of(s) == ["Armed by external command"]
    s = step(s, Arm(), 0, p)
    assert s.result is Result.ACCEPTED and s.events == ()


@pytest.mark.parametrize("mode_cmd", [POSCTL, SetMode(1, 4, 4), SetMode(1, 4, 6), SetMode(1, 4, 5), OFFBOARD])
def test_arming_denied_in_modes_that_cannot_run(mode_cmd):
    p = params()
    s = step(initial_state(), mode_cmd, 0, p)
    assert s.result is Result.ACCEPTED  # mode changes while disarmed are always accepted
    s = step(s, Arm(), 0, p)
    assert s.result is Result.TEMPORARILY_REJECTED and not s.armed
    assert texts_of(s) == ["Arming denied: Resolve system health failures first"]


def test_arming_denied_on_health_failure_but_force_arm_works():
    p = params(MOCK_HEALTH_FAIL=1)
    s = step(initial_state(), Arm(), 0, p)
    assert s.result is Result.TEMPORARILY_REJECTED and s.system_status(p) is MavState.UNINIT
    s = step(s, Arm(force=True), 0, p)
    assert s.armed and s.result is Result.ACCEPTED


def test_offboard_arming_needs_a_fresh_setpoint():
    p = params()
    s = step(initial_state(), OFFBOARD, 0, p)
    s = step(s, OffboardSetpoint(vel_m_s=(0, 0, 0)), 0, p)
    s = step(s, Arm(), 0, p)
    assert s.armed
    s2 = step(step(initial_state(), OFFBOARD, 0, p), OffboardSetpoint(vel_m_s=(0, 0, 0)), 1.1, p)
    assert step(s2, Arm(), 0, p).result is Result.TEMPORARILY_REJECTED


def test_disarm_in_air_denied_unless_forced_then_vehicle_falls():
    p = params()
    s = airborne(p)
    s = step(s, Disarm(), 0, p)
    assert s.result is Result.TEMPORARILY_REJECTED and s.armed
    assert texts_of(s) == ["Disarming denied: not landed"]
    s = step(s, Disarm(force=True), 0, p)
    assert not s.armed
    s, _ = run(s, p, 2.0)
    assert s.landed and s.pos_ned_m[2] == 0.0


# ---------------------------------------------------------------- takeoff, land, auto-disarm


def test_takeoff_nan_altitude_climbs_mis_takeoff_alt_then_holds():
    p = params(MIS_TAKEOFF_ALT=3.0)
    s = step(initial_state(), Arm(), 0, p)
    s = step(s, Takeoff(), 0, p)
    assert texts_of(s) == ["Using default takeoff altitude: 3.0 m"] and s.mode is NavMode.AUTO_TAKEOFF
    s, texts = run(s, p, 1.0)
    assert s.landed_state is LandedState.TAKEOFF and "Takeoff detected" in texts
    assert s.vel_ned_m_s[2] >= -p["MPC_TKO_SPEED"] - 1e-9
    s = step(s, Takeoff(), 0, p)  # a resend must not add another 3 m
    s, _ = run(s, p, 6.0)
    assert s.mode is NavMode.AUTO_LOITER and s.user_mode is NavMode.AUTO_LOITER
    assert s.landed_state is LandedState.IN_AIR
    assert s.pos_ned_m[2] == pytest.approx(-3.0, abs=0.06)


def test_takeoff_below_current_altitude_stays():
    p = params()
    s = airborne(p)
    s = step(s, Takeoff(alt_down_m=5.0), 0, p)
    assert "Already higher than takeoff altitude" in texts_of(s)


def test_takeoff_and_land_while_disarmed_only_change_mode():
    p = params()
    s = step(initial_state(), Takeoff(), 0, p)
    assert s.result is Result.ACCEPTED and s.mode is NavMode.AUTO_TAKEOFF
    s, _ = run(s, p, 1.0)
    assert s.landed and s.pos_ned_m == (0.0, 0.0, 0.0)
    s = step(s, Arm(), 0, p)  # arming in Takeoff starts the climb
    s, _ = run(s, p, 1.0)
    assert not s.landed
    s2 = step(initial_state(), Land(), 0, p)
    assert s2.result is Result.ACCEPTED and s2.mode is NavMode.AUTO_LAND
    assert s2.system_status(p) is MavState.UNINIT


def test_land_descends_at_land_speed_detects_landing_and_auto_disarms():
    p = params()
    s = airborne(p)
    s = step(s, Land(), 0, p)
    assert texts_of(s) == ["Landing at current position"]
    s, _ = run(s, p, 1.5)
    assert s.landed_state is LandedState.LANDING
    assert s.vel_ned_m_s[2] == pytest.approx(p["MPC_LAND_SPEED"], abs=1e-6)
    t_landed = None
    for _ in range(1000):
        s = step(s, None, 0.02, p)
        texts = texts_of(s)
        if "Landing detected" in texts:
            t_landed = s.time_s
        if "Disarmed by landing" in texts:
            break
    assert t_landed is not None and not s.armed
    assert s.time_s - t_landed == pytest.approx(p["COM_DISARM_LAND"], abs=0.03)
    assert s.mode is NavMode.AUTO_LOITER  # back to the last user mode that allows arming
    assert s.landed_state is LandedState.ON_GROUND


def test_preflight_auto_disarm_after_prflt_plus_spoolup():
    p = params()
    s = step(initial_state(), Arm(), 0, p)
    s, texts = run(s, p, 10.9)
    assert s.armed and not texts[1:]
    s, texts = run(s, p, 0.2)
    assert not s.armed and texts == ["Disarmed by auto preflight disarming"]


def test_auto_disarm_disabled_by_zero_params():
    p = params(COM_DISARM_PRFLT=0)
    s, _ = run(step(initial_state(), Arm(), 0, p), p, 15.0)
    assert s.armed


# ---------------------------------------------------------------- offboard (§6)


def test_offboard_switch_while_armed_needs_recent_setpoint():
    p = params()
    s = airborne(p)
    s = step(s, OFFBOARD, 0, p)
    assert s.result is Result.TEMPORARILY_REJECTED and s.mode is NavMode.AUTO_LOITER
    assert texts_of(s) == ["Switching to Offboard is currently not available"]
    s = step(s, OffboardSetpoint(vel_m_s=(1.0, 0.0, 0.0)), 0, p)
    s = step(s, OFFBOARD, 0, p)  # one setpoint is enough (MAVSDK's pattern)
    assert s.result is Result.ACCEPTED and s.mode is NavMode.OFFBOARD


def test_setpoint_outside_offboard_is_proof_of_life_but_does_not_move():
    p = params()
    s = airborne(p)
    start = s.pos_ned_m
    s, _ = run(s, p, 1.0, setpoint=OffboardSetpoint(vel_m_s=(2.0, 0.0, 0.0)))
    assert s.offboard_ok(p)
    assert math.dist(s.pos_ned_m, start) < 0.05


def offboard_flying(p: ParamStore, kinematics: Kinematics = Kinematics.SINGLE_INTEGRATOR,
                    sp: OffboardSetpoint | None = None) -> model.VehicleState:
    s = airborne(p, kinematics)
    sp = sp or OffboardSetpoint(vel_m_s=(1.0, 0.0, 0.0))
    s = step(s, sp, 0, p)
    s = step(s, OFFBOARD, 0, p)
    assert s.mode is NavMode.OFFBOARD
    s, _ = run(s, p, 2.0, setpoint=sp)
    return s


def test_offboard_loss_triggers_failsafe_exactly_after_com_of_loss_t():
    p = params(COM_OF_LOSS_T=0.7)
    s = offboard_flying(p)
    last_sp = s.setpoint_time_s
    dt = 0.01
    while s.mode is NavMode.OFFBOARD:
        s = step(s, None, dt, p)
    assert s.time_s - last_sp == pytest.approx(0.7, abs=dt + 1e-9)
    assert texts_of(s)[0] == "Failsafe activated"
    assert s.mode is NavMode.AUTO_RTL and s.user_mode is NavMode.OFFBOARD
    assert s.failsafe and s.system_status(p) is MavState.CRITICAL
    # ... RTL lands it, and after the auto-disarm the mode goes back to OFFBOARD (§14)
    for _ in range(6000):
        s = step(s, None, 0.02, p)
        if not s.armed:
            break
    assert not s.armed and s.landed and s.mode is NavMode.OFFBOARD
    assert s.system_status(p) is MavState.UNINIT
    assert math.hypot(s.pos_ned_m[0], s.pos_ned_m[1]) < 0.3  # landed at home


@pytest.mark.parametrize(
    ("action", "mode"),
    [(3, NavMode.AUTO_RTL), (4, NavMode.AUTO_LAND), (5, NavMode.AUTO_LOITER),
     (0, NavMode.AUTO_RTL), (1, NavMode.AUTO_RTL), (2, NavMode.AUTO_RTL)],
)
def test_offboard_loss_actions(action, mode):
    p = params(COM_OBL_RC_ACT=action)
    s = offboard_flying(p)
    s, texts = run(s, p, 1.2)
    assert s.mode is mode and s.failsafe and "Failsafe activated" in texts


@pytest.mark.parametrize("action", [3, 4, 5])
def test_offboard_loss_ends_when_the_setpoints_come_back(action):
    # PX4: the offboard loss is a mode fallback that clears with its condition (failsafe.cpp
    # checkModeFallback): the first fresh setpoint puts the vehicle back in Offboard, flying it.
    p = params(COM_OBL_RC_ACT=action)
    s, _ = run(offboard_flying(p), p, 1.2)
    assert s.failsafe and s.mode is not NavMode.OFFBOARD and s.user_mode is NavMode.OFFBOARD
    sp = OffboardSetpoint(vel_m_s=(0.0, 1.0, 0.0))
    s = step(s, sp, 0.02, p)
    assert s.mode is NavMode.OFFBOARD and not s.failsafe
    assert s.system_status(p) is MavState.ACTIVE
    s, _ = run(s, p, 2.0, setpoint=sp)
    assert s.mode is NavMode.OFFBOARD and s.vel_ned_m_s[1] == pytest.approx(1.0, abs=0.05)


def test_a_mode_chosen_during_the_offboard_loss_stays_when_the_setpoints_come_back():
    p = params(COM_OBL_RC_ACT=5)
    s, _ = run(offboard_flying(p), p, 1.2)
    s = step(s, SetMode(1, 4, 6), 0, p)  # a ground station asks for Land
    s, _ = run(s, p, 0.5, setpoint=OffboardSetpoint(vel_m_s=(1.0, 0.0, 0.0)))
    assert s.mode is NavMode.AUTO_LAND and s.user_mode is NavMode.AUTO_LAND


def test_offboard_loss_disarm_and_terminate_actions():
    p = params(COM_OBL_RC_ACT=7)
    s, _ = run(offboard_flying(p), p, 1.2)
    assert not s.armed and s.mode is NavMode.OFFBOARD
    p = params(COM_OBL_RC_ACT=6)
    s, _ = run(offboard_flying(p), p, 1.2)
    assert s.terminated and s.mode is NavMode.TERMINATION and not s.armed
    assert s.system_status(p) is MavState.FLIGHT_TERMINATION
    assert step(s, Arm(), 0, p).result is Result.TEMPORARILY_REJECTED


def test_offboard_loss_position_fallback_with_manual_control():
    p = params(COM_OBL_RC_ACT=0)
    s = offboard_flying(p)
    stick = ManualControl(0.0, 0.0, 0.5, 0.0)
    for _ in range(70):
        s = step(s, stick, 0.02, p)
    assert s.mode is NavMode.POSCTL and s.failsafe


def test_velocity_setpoint_is_tracked_under_acceleration_limit():
    p = params()
    s = airborne(p)
    sp = OffboardSetpoint(vel_m_s=(2.0, 0.0, 0.0))
    s = step(step(s, sp, 0, p), OFFBOARD, 0, p)
    prev = s.vel_ned_m_s
    for _ in range(100):
        s = step(s, sp, 0.02, p)
        dv = math.dist(s.vel_ned_m_s[:2], prev[:2])
        assert dv <= p["MPC_ACC_HOR"] * 0.02 + 1e-9
        prev = s.vel_ned_m_s
    np.testing.assert_allclose(s.vel_ned_m_s, (2.0, 0.0, 0.0), atol=1e-6)


@pytest.mark.parametrize(
    ("vel", "expect"),
    [((30.0, 0.0, 0.0), (12.0, 0.0, 0.0)), ((0.0, 0.0, -10.0), (0.0, 0.0, -3.0)),
     ((0.0, 0.0, 10.0), (0.0, 0.0, 1.5))],
)
def test_speed_limits_from_params(vel, expect):
    p = params()
    s = airborne(p)
    s = step(s, Reposition((NAN, NAN, -60.0)), 0, p)
    s, _ = run(s, p, 25.0)  # climb high enough for the descent case
    sp = OffboardSetpoint(vel_m_s=vel)
    s = step(step(s, sp, 0, p), OFFBOARD, 0, p)
    s, _ = run(s, p, 5.0, setpoint=sp)
    np.testing.assert_allclose(s.vel_ned_m_s, expect, atol=1e-6)


def test_vertical_acceleration_limits_are_asymmetric():
    p = params(MPC_ACC_UP_MAX=2.0, MPC_ACC_DOWN_MAX=1.0)
    s = airborne(p)
    for vz, limit in ((-3.0, 2.0), (1.5, 1.0)):
        sp = OffboardSetpoint(vel_m_s=(0.0, 0.0, vz))
        s = step(step(s, sp, 0, p), OFFBOARD, 0, p)
        before = s.vel_ned_m_s[2]
        s = step(s, sp, 0.1, p)
        assert abs(s.vel_ned_m_s[2] - before) == pytest.approx(limit * 0.1, abs=1e-9)


def test_never_below_ground():
    p = params()
    s = step(step(initial_state(), OffboardSetpoint(vel_m_s=(0, 0, 1.0)), 0, p), OFFBOARD, 0, p)
    s = step(s, Arm(), 0, p)
    s, _ = run(s, p, 2.0, setpoint=OffboardSetpoint(vel_m_s=(1.0, 0, 1.0)))
    assert s.pos_ned_m == (0.0, 0.0, 0.0) and s.landed  # no sliding on the ground either


def test_position_setpoint_and_yaw_are_reached():
    p = params()
    sp = OffboardSetpoint(pos_ned_m=(4.0, -3.0, -5.0), yaw_rad=math.pi / 2)
    s = offboard_flying(p, sp=sp)
    s, _ = run(s, p, 12.0, setpoint=sp)
    np.testing.assert_allclose(s.pos_ned_m, (4.0, -3.0, -5.0), atol=0.05)
    assert s.yaw_rad == pytest.approx(math.pi / 2, abs=1e-6)


def test_yaw_tracks_at_yawrauto_max_and_yaw_rate_is_clamped():
    p = params(MPC_YAWRAUTO_MAX=45.0, MC_YAWRATE_MAX=90.0)
    sp = OffboardSetpoint(vel_m_s=(0, 0, 0), yaw_rad=math.pi / 2)
    s = offboard_flying(p, sp=OffboardSetpoint(vel_m_s=(0, 0, 0)))
    s, _ = run(s, p, 1.0, setpoint=sp)
    assert s.yaw_rad == pytest.approx(math.radians(45.0), abs=1e-6)
    sp = OffboardSetpoint(vel_m_s=(0, 0, 0), yaw_rate_rad_s=10.0)
    s = step(s, sp, 0.1, p)
    assert s.yaw_rate_rad_s == pytest.approx(math.radians(90.0))


def test_body_frame_velocity_is_rotated_by_heading():
    p = params()
    s = offboard_flying(p, sp=OffboardSetpoint(vel_m_s=(0, 0, 0), yaw_rad=math.pi / 2))
    s, _ = run(s, p, 3.0, setpoint=OffboardSetpoint(vel_m_s=(0, 0, 0), yaw_rad=math.pi / 2))
    body = OffboardSetpoint(vel_m_s=(1.0, 0.0, 0.0), body_frame=True)
    s, _ = run(s, p, 3.0, setpoint=body)
    np.testing.assert_allclose(s.vel_ned_m_s, (0.0, 1.0, 0.0), atol=1e-6)  # forward = east


def test_unicycle_ignores_lateral_components_and_limits_yaw_rate():
    p = params(MOCK_UNI_YR_MAX=30.0)
    s = offboard_flying(p, Kinematics.UNICYCLE, sp=OffboardSetpoint(vel_m_s=(0, 0, 0)))
    s, _ = run(s, p, 2.0, setpoint=OffboardSetpoint(vel_m_s=(0.0, 2.0, 0.0)))  # east, heading north
    assert math.hypot(*s.vel_ned_m_s[:2]) < 1e-9  # purely lateral: no motion
    body = OffboardSetpoint(vel_m_s=(1.0, 0.0, 0.0), yaw_rate_rad_s=2.0, body_frame=True)
    for _ in range(200):
        s = step(s, body, 0.02, p)
        vn, ve, _ = s.vel_ned_m_s
        lateral = -math.sin(s.yaw_rad) * vn + math.cos(s.yaw_rad) * ve
        assert abs(lateral) < 1e-9  # motion only along the heading
        assert abs(s.yaw_rate_rad_s) <= math.radians(30.0) + 1e-9


def test_unicycle_takes_off_vertically_and_reaches_a_reposition_target():
    p = params()
    s = airborne(p, Kinematics.UNICYCLE)
    s = step(s, Reposition((10.0, 10.0, -2.5)), 0, p)
    s, _ = run(s, p, 25.0)
    assert math.hypot(s.pos_ned_m[0] - 10.0, s.pos_ned_m[1] - 10.0) < 0.3


# ---------------------------------------------------------------- RTL, reposition, misc


def test_rtl_far_from_home_climbs_to_return_alt_then_lands_at_home():
    p = params(RTL_RETURN_ALT=8.0, MPC_XY_CRUISE=8.0)
    s = airborne(p)
    s = step(s, Reposition((30.0, 0.0, -2.5)), 0, p)
    s, _ = run(s, p, 12.0)
    s = step(s, ReturnToLaunch(), 0, p)
    assert texts_of(s) == ["RTL: start return at 8 m (8 m above destination)"]  # origin at 0 m AMSL
    max_height = 0.0
    for _ in range(5000):
        s = step(s, None, 0.02, p)
        max_height = max(max_height, -s.pos_ned_m[2])
        if not s.armed:
            break
    assert max_height == pytest.approx(8.0, abs=0.15)
    assert not s.armed and math.hypot(*s.pos_ned_m[:2]) < 0.3
    assert not s.failsafe and s.mode is NavMode.AUTO_LOITER


def test_rtl_near_home_does_not_climb():
    p = params()
    s = airborne(p)
    s = step(s, ReturnToLaunch(), 0, p)
    s, _ = run(s, p, 1.0)
    assert s.pos_ned_m[2] >= -2.6


def test_reposition_flies_at_cruise_and_holds():
    p = params(MPC_XY_CRUISE=4.0)
    s = airborne(p)
    s = step(s, Reposition((20.0, 0.0, NAN), yaw_rad=1.0), 0, p)
    s, _ = run(s, p, 3.0)
    assert s.vel_ned_m_s[0] == pytest.approx(4.0, abs=1e-6)
    s, _ = run(s, p, 15.0)
    np.testing.assert_allclose(s.pos_ned_m[:2], (20.0, 0.0), atol=0.05)
    assert s.yaw_rad == pytest.approx(1.0, abs=1e-6)


def test_terminate_denied_when_disarmed():
    p = params()
    assert step(initial_state(), Terminate(), 0, p).result is Result.DENIED


def test_first_manual_control_switches_to_position_mode():
    p = params()
    s = step(initial_state(), ManualControl(0, 0, 0.5, 0), 0, p)
    assert s.mode is NavMode.POSCTL and s.system_status(p) is MavState.STANDBY


# ---------------------------------------------------------------- properties


_commands = st.one_of(
    st.none(),
    st.builds(Arm, st.booleans()),
    st.builds(Disarm, st.booleans()),
    st.builds(SetMode, st.sampled_from([1.0, 0.0, NAN, 129.0]), st.floats(allow_nan=True),
              st.floats(allow_nan=True)),
    st.builds(Takeoff, st.floats(allow_nan=True, allow_infinity=True)),
    st.builds(Land),
    st.builds(ReturnToLaunch),
    st.builds(OffboardSetpoint,
              st.tuples(*[st.floats(-50, 50) | st.just(NAN)] * 3),
              st.tuples(*[st.floats(-30, 30) | st.just(NAN)] * 3),
              st.tuples(*[st.floats(-10, 10) | st.just(NAN)] * 3),
              st.floats(-7, 7) | st.just(NAN), st.floats(-5, 5) | st.just(NAN), st.booleans()),
    st.builds(Reposition, st.tuples(*[st.floats(-100, 100) | st.just(NAN)] * 3),
              st.floats(-7, 7) | st.just(NAN), st.floats(-5, 20) | st.just(NAN)),
    st.builds(ManualControl, st.floats(-1, 1), st.floats(-1, 1), st.floats(0, 1), st.floats(-1, 1)),
)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(_commands, st.floats(0.0, 0.5)), min_size=1, max_size=60),
    st.sampled_from(list(Kinematics)),
)
def test_any_command_sequence_keeps_the_state_finite_and_within_limits(seq, kinematics):
    p = params()
    s = initial_state(kinematics)
    for command, dt in seq:
        s = step(s, command, dt, p)
        values = [*s.pos_ned_m, *s.vel_ned_m_s, s.yaw_rad, s.yaw_rate_rad_s]
        assert all(math.isfinite(v) for v in values), s
        assert s.pos_ned_m[2] <= 0.0
        if s.armed:
            assert math.hypot(*s.vel_ned_m_s[:2]) <= p["MPC_XY_VEL_MAX"] + 1e-6
            assert -p["MPC_Z_VEL_MAX_UP"] - 1e-6 <= s.vel_ned_m_s[2] <= p["MPC_Z_VEL_MAX_DN"] + 1e-6


def test_reboot_only_while_disarmed_and_resets_the_modes():
    p = params()
    s = airborne(p)
    assert step(s, model.Reboot(), 0, p).result is Result.DENIED
    s = step(initial_state(), POSCTL, 0, p)
    s = step(s, model.Reboot(), 0, p)
    assert s.result is Result.ACCEPTED and s.mode is NavMode.AUTO_LOITER and s.landed


def test_set_home_moves_the_rtl_destination():
    p = params()
    s = step(airborne(p), model.SetHome((6.0, 0.0, 0.0)), 0, p)
    assert s.result is Result.ACCEPTED and s.home_ned_m == (6.0, 0.0, 0.0)
    s = step(s, ReturnToLaunch(), 0, p)
    for _ in range(3000):
        s = step(s, None, 0.02, p)
        if not s.armed:
            break
    assert not s.armed and abs(s.pos_ned_m[0] - 6.0) < 0.3
    assert step(initial_state(), model.SetHome(None), 0, params(COM_HOME_EN=0)).result is Result.DENIED


def test_attitude_shows_the_tilt_of_the_acceleration():
    import dataclasses

    from pymavlink.dialects.v20 import development as M

    from mock_vehicle.streams import Snapshot, TelemetryBuilder

    origin = GeoOrigin(47.0, 8.0, 500.0)
    # ideal kinematics: the tilt of the true acceleration (PX4's: test_mock_px4_dynamics.py)
    s = dataclasses.replace(initial_state(Kinematics.IDEAL), armed=True, landed=False,
                            acc_ned_m_s2=(3.0, 0.0, 0.0), yaw_rad=math.pi / 2)
    snap = Snapshot(s, params(), origin, 0, (0.0, 0.0, -5.0), (0.0, 0.0, 0.0), math.pi / 2)
    att = TelemetryBuilder(1, origin).build(M.MAVLINK_MSG_ID_ATTITUDE, snap)
    # heading east and accelerating north: the acceleration points left, so it rolls left
    assert att.roll == pytest.approx(-math.atan2(3.0, 9.81)) and att.pitch == pytest.approx(0.0, abs=1e-12)
    q = TelemetryBuilder(1, origin).build(M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, snap)
    assert q.q1**2 + q.q2**2 + q.q3**2 + q.q4**2 == pytest.approx(1.0)
