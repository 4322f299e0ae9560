"""``--kinematics px4``: PX4's velocity controller on SIH's dynamics, the estimator error and the
land detector on the estimate (issue 10, item 3).

Pure model tests drive ``model.step`` with time passing only through dt; a few tests go through
the in-thread server (telemetry) and the command line. The bands come from real PX4 SITL with
SIH: a velocity step lags ~0.6 s (0.2-0.9 s measured), 1 m/s north reads 0.77-0.88 m/s after
5 s, commanding zero settles to ~0.1 m/s within 3 s, the EKF is 0.1-0.5 m off at boot.
"""

from __future__ import annotations

import json
from dataclasses import replace
import math
import statistics
import time

import pytest
from _mavclient import wait_until
from _wire import FAST, OFFBOARD, mode_is, start_offboard, take_off
from pymavlink.dialects.v20 import development as M

from mock_vehicle import estimator
from mock_vehicle.__main__ import build_parser, config_from_args, main
from mock_vehicle.geo import GeoOrigin
from mock_vehicle.model import (
    Arm,
    Kinematics,
    Land,
    LandedState,
    OffboardSetpoint,
    Reposition,
    ReturnToLaunch,
    SetMode,
    Takeoff,
    VehicleState,
    initial_state,
    step,
)
from mock_vehicle.modes import NavMode
from mock_vehicle.multicopter import GRAVITY_M_S2
from mock_vehicle.params import ParamStore
from mock_vehicle.streams import Snapshot, TelemetryBuilder

OFFBOARD_MODE = SetMode(1, 6, 0)
DT = 1.0 / 60.0  # the server's physics tick
#: Estimator off: the pure dynamics (the estimator's own tests switch it back on).
NO_EKF = {"MOCK_EKF_OFS_MIN": 0.0, "MOCK_EKF_OFS_MAX": 0.0, "MOCK_EKF_OFS_Z": 0.0, "MOCK_EKF_DRIFT": 0.0,
          "MOCK_EKF_VEL_DR": 0.0, "MOCK_EKF_VEL_DRZ": 0.0, "MOCK_EKF_HDG_OFS": 0.0, "MOCK_EKF_HDG_DR": 0.0,
          "MOCK_EKF_VPOS_G": 0.0}


def params(**overrides: float) -> ParamStore:
    return ParamStore(1, overrides)


def hovering(p: ParamStore, kinematics: Kinematics = Kinematics.PX4, alt_m: float = 10.0,
             seed: int = 0, sysid: int = 1) -> VehicleState:
    """Armed in OFFBOARD, settled at rest ``alt_m`` up (zero-velocity setpoint)."""
    s = initial_state(kinematics, seed=seed, sysid=sysid)
    hold = OffboardSetpoint(vel_m_s=(0.0, 0.0, 0.0))
    s = step(s, hold, 0, p)
    s = step(step(s, OFFBOARD_MODE, 0, p), Arm(), 0, p)
    up = OffboardSetpoint(vel_m_s=(0.0, 0.0, -2.0))
    while -s.pos_ned_m[2] < alt_m:
        s = step(s, up, DT, p)
    for _ in range(int(10.0 / DT)):
        s = step(s, hold, DT, p)
    assert s.mode is NavMode.OFFBOARD and s.armed and not s.landed
    return s


def fly(s: VehicleState, p: ParamStore, sp: OffboardSetpoint, seconds: float) -> list[VehicleState]:
    """Stream ``sp`` at every physics tick for ``seconds``; every state after each tick."""
    out = []
    for _ in range(int(round(seconds / DT))):
        s = step(s, sp, DT, p)
        out.append(s)
    return out


def first_time(states: list[VehicleState], t0: float, predicate) -> float:
    for s in states:
        if predicate(s):
            return s.time_s - t0
    raise AssertionError("never happened")


# ---------------------------------------------------------------- velocity steps (PX4 shape)


@pytest.mark.parametrize("speed", [0.5, 1.0, 2.0])
def test_px4_velocity_step_lags_and_reads_below_the_setpoint_after_5_s(speed):
    p = params(**NO_EKF)
    s = hovering(p)
    t0, z0 = s.time_s, s.pos_ned_m[2]
    states = fly(s, p, OffboardSetpoint(vel_m_s=(speed, 0.0, 0.0)), 6.0)
    t50 = first_time(states, t0, lambda x: x.vel_ned_m_s[0] >= 0.5 * speed)
    t63 = first_time(states, t0, lambda x: x.vel_ned_m_s[0] >= 0.63 * speed)
    v5 = states[int(round(5.0 / DT)) - 1].vel_ned_m_s[0]
    # PX4 SITL lags a step by ~0.6 s (0.2-0.9 s); the 63 % point comes later, where the
    # integrator starts to fight SIH's drag
    assert 0.4 <= t50 <= 0.9, f"50 % after {t50:.2f} s"
    assert 0.7 <= t63 <= 1.3, f"63 % after {t63:.2f} s"
    # SIH reads 0.77-0.88 m/s after 5 s at 1 m/s: the drag is only slowly integrated away
    assert 0.77 * speed <= v5 <= 0.88 * speed, f"{v5:.3f} m/s after 5 s of {speed} m/s"
    assert max(x.vel_ned_m_s[0] for x in states) < speed, "no overshoot in 6 s"
    assert all(abs(x.vel_ned_m_s[1]) < 1e-9 and abs(x.pos_ned_m[2] - z0) < 0.02 for x in states)


def test_px4_returns_toward_zero_when_commanded_zero():
    p = params(**NO_EKF)
    s = fly(hovering(p), p, OffboardSetpoint(vel_m_s=(1.0, 0.0, 0.0)), 5.0)[-1]
    x0, v0 = s.pos_ned_m[0], s.vel_ned_m_s[0]
    states = fly(s, p, OffboardSetpoint(vel_m_s=(0.0, 0.0, 0.0)), 15.0)
    v = [x.vel_ned_m_s[0] for x in states]
    at = lambda sec: v[int(round(sec / DT)) - 1]  # noqa: E731
    # SIH: ~0.1 m/s left after 3 s (the integrator still holds the drag it had learnt)
    assert 0.05 <= at(3.0) <= 0.2, f"{at(3.0):.3f} m/s 3 s after commanding zero (from {v0:.3f})"
    assert at(1.0) < 0.5 * v0 and at(15.0) < 0.03
    assert all(b <= a + 1e-9 for a, b in zip(v, v[1:])), "slows down monotonically, no reversal"
    assert 0.5 <= states[-1].pos_ned_m[0] - x0 <= 2.0


def test_px4_large_step_is_tilt_limited():
    for tilt_deg in (45.0, 20.0):
        p = params(**NO_EKF, MPC_TILTMAX_AIR=tilt_deg)
        states = fly(hovering(p), p, OffboardSetpoint(vel_m_s=(10.0, 0.0, 0.0)), 3.0)
        # decoupled tilt (MPC_ACC_DECOUPLE 1): a_xy <= (g - a_z) tan(tilt); a_z ~ 0 here
        limit = GRAVITY_M_S2 * math.tan(math.radians(tilt_deg))
        peak = max(x.acc_lag_m_s2[0] for x in states)
        assert 0.97 * limit <= peak <= 1.005 * limit, f"tilt {tilt_deg}: peak {peak:.3f} m/s^2, limit {limit:.3f}"
        true_peak = max(x.acc_ned_m_s2[0] for x in states)
        assert true_peak <= 1.005 * limit  # drag only takes away
        # ATTITUDE shows the tilt of the thrust, at most the limit
        snap = Snapshot(states[20], p, GeoOrigin(47.0, 8.0, 500.0), 0, states[20].pos_ned_m,
                        states[20].vel_ned_m_s, 0.0)
        att = TelemetryBuilder(1, snap.origin).build(M.MAVLINK_MSG_ID_ATTITUDE, snap)
        assert -math.radians(tilt_deg) - 1e-6 <= att.pitch < -0.5 * math.radians(tilt_deg)


def test_px4_climb_step_uses_the_stiffer_vertical_loop():
    p = params(**NO_EKF)
    s = hovering(p)
    t0 = s.time_s
    states = fly(s, p, OffboardSetpoint(vel_m_s=(0.0, 0.0, -0.5)), 5.0)
    t63 = first_time(states, t0, lambda x: -x.vel_ned_m_s[2] >= 0.63 * 0.5)
    climb = [-x.vel_ned_m_s[2] for x in states]
    assert 0.15 <= t63 <= 0.5, f"63 % of a 0.5 m/s climb after {t63:.2f} s"
    # 90 % within a second, then the integrator takes over the drag (SIH_KDV acts vertically too)
    assert climb[int(1.0 / DT) - 1] >= 0.45 and 0.485 <= climb[-1] <= 0.5 and max(climb) <= 0.5


def test_px4_gains_and_drag_are_read_live_from_the_parameters():
    def v_at_1s(**overrides: float) -> float:
        p = params(**NO_EKF, **overrides)
        return fly(hovering(p), p, OffboardSetpoint(vel_m_s=(1.0, 0.0, 0.0)), 1.0)[-1].vel_ned_m_s[0]

    base = v_at_1s()
    assert v_at_1s(MPC_XY_VEL_P_ACC=4.0) > base + 0.1  # stiffer P: faster
    assert v_at_1s(MOCK_ATT_TAU=0.5) < base - 0.02  # slower attitude: slower
    p = params(**NO_EKF, SIH_KDV=0.0)
    states = fly(hovering(p), p, OffboardSetpoint(vel_m_s=(1.0, 0.0, 0.0)), 5.0)
    assert states[-1].vel_ned_m_s[0] > 0.97, "without SIH's drag the P term alone reaches the setpoint"


def test_px4_offboard_position_setpoint_flies_the_estimate_there():
    # With the estimator's position error, held still (a moving one the position loop follows
    # error rate / MPC_XY_P behind; its velocity error, which the loop turns into a standing
    # offset of error / MPC_XY_P, off): PX4 navigates on its estimate.
    p = params(MOCK_EKF_VEL_DR=0.0, MOCK_EKF_VEL_DRZ=0.0, MOCK_EKF_DRIFT_T=1e6)
    s = hovering(p)
    target = (5.0, -3.0, -8.0)
    states = fly(s, p, OffboardSetpoint(pos_ned_m=target), 25.0)
    last = states[-1]
    est = tuple(a + b for a, b in zip(last.pos_ned_m, last.ekf_pos_err_m))
    assert est == pytest.approx(target, abs=0.05)
    offset = math.dist(last.pos_ned_m, target)
    assert offset == pytest.approx(math.hypot(*last.ekf_pos_err_m), abs=0.05) and offset > 0.05
    # no acceleration limit on offboard position setpoints (PX4 has none): tilt-limited start
    assert max(math.hypot(*x.acc_lag_m_s2[:2]) for x in states) > 4.0


def test_px4_auto_modes_fly_an_acceleration_limited_trajectory_then_return_and_land():
    p = params()
    s = step(step(initial_state(), Arm(), 0, p), Takeoff(), 0, p)
    for _ in range(int(8.0 / DT)):
        s = step(s, None, DT, p)
    assert s.mode is NavMode.AUTO_LOITER and -s.pos_ned_m[2] > 2.0
    s = step(s, Reposition((30.0, 0.0, -5.0), math.nan, math.nan), 0, p)
    arrived = None
    for _ in range(int(25.0 / DT)):
        prev = s.vel_traj_m_s
        s = step(s, None, DT, p)
        # PX4's auto trajectories respect MPC_ACC_HOR (offboard setpoints do not)
        assert math.hypot(s.vel_traj_m_s[0] - prev[0], s.vel_traj_m_s[1] - prev[1]) <= p["MPC_ACC_HOR"] * DT + 1e-9
        est = tuple(a + b for a, b in zip(s.pos_ned_m, s.ekf_pos_err_m))
        if arrived is None and math.dist(est, (30.0, 0.0, -5.0)) < 0.3 and math.hypot(*s.vel_ned_m_s) < 0.2:
            arrived = s.time_s
    assert arrived is not None, f"reposition not reached: truth {s.pos_ned_m}, estimate error {s.ekf_pos_err_m}"
    s = step(s, ReturnToLaunch(), 0, p)
    for _ in range(int(60.0 / DT)):
        s = step(s, None, DT, p)
        if not s.armed:
            break
    assert not s.armed and s.landed
    # home is the spawn (0, 0); the vehicle lands where its estimate says home is
    est_n, est_e = s.pos_ned_m[0] + s.ekf_pos_err_m[0], s.pos_ned_m[1] + s.ekf_pos_err_m[1]
    assert math.hypot(est_n, est_e) < 0.3, (est_n, est_e)


# ---------------------------------------------------------------- ideal is today's behaviour


def test_ideal_tracks_exactly_and_single_integrator_is_the_same():
    p = params()
    runs = {}
    for kin in (Kinematics.IDEAL, Kinematics.SINGLE_INTEGRATOR):
        s = hovering(p, kin)
        assert s.ekf is None and s.ekf_pos_err_m == (0.0, 0.0, 0.0)
        x0 = s.pos_ned_m[0]
        states = fly(s, p, OffboardSetpoint(vel_m_s=(1.0, 0.0, 0.0)), 2.0)
        # MPC_ACC_HOR 3 m/s^2: 1 m/s after 1/3 s, then exactly the setpoint
        assert all(x.vel_ned_m_s == (1.0, 0.0, 0.0) for x in states[int(0.34 / DT):])
        assert states[-1].pos_ned_m[0] - x0 == pytest.approx(2.0 - 1.0 / 6.0, abs=1e-9)
        runs[kin] = [(x.pos_ned_m, x.vel_ned_m_s) for x in states]
    assert runs[Kinematics.IDEAL] == runs[Kinematics.SINGLE_INTEGRATOR]


# ---------------------------------------------------------------- the estimator error


def boot_offset(seed: int, sysid: int, p: ParamStore) -> tuple[float, float, float]:
    return estimator.errors(estimator.boot(seed, sysid), 0.0, p)[0]


def test_estimator_offset_at_boot_is_within_its_bounds_and_spread():
    p = params()
    offsets = [boot_offset(seed, sysid, p) for seed in range(5) for sysid in range(1, 41)]
    lo, hi, z = p["MOCK_EKF_OFS_MIN"], p["MOCK_EKF_OFS_MAX"], p["MOCK_EKF_OFS_Z"]
    assert 0 < lo < hi and z > 0
    for n, e, d in offsets:
        assert lo - 1e-12 <= math.hypot(n, e) <= hi + 1e-12
        assert abs(d) <= z + 1e-12
    mags = [math.hypot(n, e) for n, e, _ in offsets]
    band = hi - lo
    assert min(mags) < lo + 0.1 * band and max(mags) > hi - 0.1 * band  # uniform, not a constant
    quadrants = {(n > 0, e > 0) for n, e, _ in offsets}
    assert len(quadrants) == 4 and min(d for *_, d in offsets) < -0.7 * z
    assert max(d for *_, d in offsets) > 0.7 * z
    # the sizes are parameters, applied to the same draws
    big = params(MOCK_EKF_OFS_MIN=1.0, MOCK_EKF_OFS_MAX=1.0, MOCK_EKF_OFS_Z=0.0)
    n, e, d = boot_offset(0, 1, big)
    assert math.hypot(n, e) == pytest.approx(1.0) and d == 0.0


def test_estimator_error_is_reproducible_per_seed_and_differs_between_seeds_and_vehicles():
    p = params()
    assert boot_offset(7, 3, p) == boot_offset(7, 3, p)
    assert boot_offset(7, 3, p) != boot_offset(8, 3, p)
    per_vehicle = {boot_offset(0, sysid, p) for sysid in range(1, 51)}
    assert len(per_vehicle) == 50
    a = initial_state(seed=7, sysid=3)
    b = initial_state(seed=7, sysid=3)
    assert a.ekf == b.ekf and a.ekf != initial_state(seed=7, sysid=4).ekf


def test_estimator_error_does_not_depend_on_how_time_was_stepped():
    p = params()

    def error_at(t_end: float, dt: float) -> tuple:
        ekf = estimator.boot(3, 9)
        t = 0.0
        for _ in range(int(round(t_end / dt))):
            t += dt
            ekf = estimator.advance(ekf, t, dt, False, p)
        return estimator.errors(ekf, t_end, p)

    fine, coarse, one = error_at(60.5, 0.01), error_at(60.5, 0.5), error_at(60.5, 60.5)
    for other in (coarse, one):
        assert other[0] == pytest.approx(fine[0], abs=1e-9) and other[1] == pytest.approx(fine[1], abs=1e-9)


def test_estimator_drift_moves_slowly_and_stays_bounded():
    p = params()
    ekf = estimator.boot(1, 1)
    base = estimator.errors(ekf, 0.0, p)[0]
    drifts, rates = [], []
    for k in range(1, 3001):  # 10 minutes at 5 Hz
        t = 0.2 * k
        ekf = estimator.advance(ekf, t, 0.2, False, p)
        pos, vel = estimator.errors(ekf, t, p)
        drifts.append(tuple(a - b for a, b in zip(pos, base)))
        rates.append(vel)
    bound = estimator.DRIFT_CLIP * p["MOCK_EKF_DRIFT"]
    assert all(abs(x) <= bound + 1e-12 for d in drifts for x in d)
    assert max(abs(x) for d in drifts for x in d) > 0.5 * p["MOCK_EKF_DRIFT"], "it does drift"
    assert all(abs(x) < 0.1 for v in rates for x in v), "slowly: cm/s, not a jump"
    assert statistics.pstdev([d[0] for d in drifts]) == pytest.approx(p["MOCK_EKF_DRIFT"], rel=0.6)


def test_telemetry_noise_has_the_parameter_sizes():
    rng = estimator.noise_rng(0, 1)
    p = params()
    samples = [estimator.telemetry_noise(rng, p) for _ in range(3000)]
    assert statistics.pstdev(s[0][0] for s in samples) == pytest.approx(p["MOCK_EKF_POS_NSE"], rel=0.1)
    assert statistics.pstdev(s[1][2] for s in samples) == pytest.approx(p["MOCK_EKF_VEL_NSE"], rel=0.1)
    quiet = params(MOCK_EKF_POS_NSE=0.0, MOCK_EKF_VEL_NSE=0.0)
    assert estimator.telemetry_noise(rng, quiet) == ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    again = estimator.noise_rng(0, 1)
    assert [estimator.telemetry_noise(again, params()) for _ in range(3)] == samples[:3]


def test_estimator_is_absent_from_ideal_and_unicycle():
    for kin in (Kinematics.IDEAL, Kinematics.SINGLE_INTEGRATOR, Kinematics.UNICYCLE):
        s = hovering(params(), kin)
        assert s.ekf is None and s.ekf_pos_err_m == (0.0, 0.0, 0.0) and s.ekf_vel_err_m_s == (0.0, 0.0, 0.0)


# ---------------------------------------------------------------- land detector on the estimate


def land_from(p: ParamStore, seconds: float) -> tuple[list[VehicleState], VehicleState]:
    s = hovering(p, alt_m=2.0)
    s = step(s, Land(), 0, p)
    states = [s]
    for _ in range(int(round(seconds / DT))):
        s = step(s, None, DT, p)
        states.append(s)
    return states, s


def test_px4_landing_is_detected_about_a_second_after_touchdown_then_auto_disarm():
    p = params()
    states, last = land_from(p, 12.0)
    touchdown = next(s.time_s for s in states if s.pos_ned_m[2] >= 0.0)
    detected = next(s.time_s for s in states if s.landed)
    disarmed = next(s.time_s for s in states if not s.armed)
    assert 0.5 <= detected - touchdown <= 1.5, f"landing detected {detected - touchdown:.2f} s after touchdown"
    assert disarmed - detected == pytest.approx(p["COM_DISARM_LAND"], abs=2 * DT)
    assert not last.armed and last.landed and last.landed_state is LandedState.ON_GROUND


def test_px4_landing_never_detected_while_the_estimate_keeps_sinking():
    # Real PX4 once: on the ground (truth) while its estimate was up and descending; the land
    # detector never fired and it stayed armed in AUTO.LAND.
    p = params(MOCK_EKF_Z_DRIFT=0.5)
    states, last = land_from(p, 30.0)
    touchdown = next(s.time_s for s in states if s.pos_ned_m[2] >= 0.0)
    assert last.time_s - touchdown > 20.0
    assert last.armed and not last.landed and last.mode is NavMode.AUTO_LAND
    assert last.landed_state is LandedState.LANDING
    assert last.pos_ned_m[2] == 0.0 and last.vel_ned_m_s == (0.0, 0.0, 0.0)  # the truth rests
    assert last.vel_ned_m_s[2] + last.ekf_vel_err_m_s[2] == pytest.approx(0.5, abs=0.05)  # the estimate sinks
    # below LNDMC_Z_VEL_MAX the same drift does not block it
    _, ok = land_from(params(MOCK_EKF_Z_DRIFT=0.15), 12.0)
    assert ok.landed and not ok.armed
    _, raised = land_from(params(MOCK_EKF_Z_DRIFT=0.5, LNDMC_Z_VEL_MAX=0.6), 12.0)
    assert raised.landed and not raised.armed


def test_px4_offboard_landing_needs_a_commanded_descent():
    # PX4's ground contact needs a descent setpoint >= 1.1 LNDMC_Z_VEL_MAX until "maybe landed":
    # position-only setpoints into the ground never land, a 0.5 m/s descent does.
    p = params()
    s = hovering(p, alt_m=2.0)
    by_position = fly(s, p, OffboardSetpoint(pos_ned_m=(s.pos_ned_m[0], s.pos_ned_m[1], 1.0)), 15.0)
    assert by_position[-1].pos_ned_m[2] == 0.0 and not by_position[-1].landed and by_position[-1].armed
    by_velocity = fly(s, p, OffboardSetpoint(vel_m_s=(0.0, 0.0, 0.5)), 10.0)
    assert by_velocity[-1].landed


def test_ideal_landing_detector_keeps_its_timing():
    p = params()
    s = hovering(p, Kinematics.IDEAL, alt_m=2.0)
    s = step(s, Land(), 0, p)
    states = []
    for _ in range(int(8.0 / DT)):
        s = step(s, None, DT, p)
        states.append(s)
    touchdown = next(x.time_s for x in states if x.pos_ned_m[2] >= 0.0)
    detected = next(x.time_s for x in states if x.landed)
    assert detected - touchdown == pytest.approx(0.5, abs=2 * DT)


# ---------------------------------------------------------------- through the server and CLI


def test_cli_defaults_to_px4_and_takes_a_seed(capsys):
    cfg = config_from_args(build_parser().parse_args([]))
    assert cfg.kinematics is Kinematics.PX4 and cfg.seed == 0
    cfg = config_from_args(build_parser().parse_args(["--kinematics", "ideal", "--seed", "42"]))
    assert cfg.kinematics is Kinematics.IDEAL and cfg.seed == 42
    for name in ("single_integrator", "unicycle"):
        assert config_from_args(build_parser().parse_args(["--kinematics", name])).kinematics is Kinematics(name)
    assert main(["--seed", "x"]) == 2
    assert "--seed" in capsys.readouterr().err


def mean_local_position(c, sysid: int, n: int = 20) -> tuple[float, float, float]:
    mark = c.mark()
    msgs = wait_until(lambda: len(c.messages("LOCAL_POSITION_NED", mark, sysid)) >= n
                      and c.messages("LOCAL_POSITION_NED", mark, sysid), 5.0, f"{n} LOCAL_POSITION_NED",
                      pump=c.pump)
    return tuple(statistics.fmean(getattr(m, k) for m in msgs[:n]) for k in ("x", "y", "z"))


def test_px4_telemetry_reports_the_estimate_and_the_truth_file_the_truth(mock_env, tmp_path):
    truth = tmp_path / "truth.jsonl"
    env = mock_env(count=2, seed=5, truth_path=str(truth))
    c = env.client
    origin = c.wait_for("GPS_GLOBAL_ORIGIN")
    home = c.wait_for("HOME_POSITION", 3.0)
    # origin and home agree exactly (as on real PX4); the estimate is off relative to them
    assert (origin.latitude, origin.longitude, origin.altitude) == (home.latitude, home.longitude, home.altitude)
    assert (home.x, home.y, home.z) == (0.0, 0.0, 0.0)
    n, e, d = mean_local_position(c, 1)
    expected = env.vehicle.state.ekf_pos_err_m  # (its bounds: the pure estimator tests)
    # 20 samples of 2 cm noise; the slow drift moves a few cm/s at most
    assert (n, e, d) == pytest.approx(expected, abs=0.05)
    assert math.hypot(n, e) > 0.05, "the estimate is off the truth (the spawn point, 0 0 0)"
    gpi = c.wait_for("GLOBAL_POSITION_INT", 1.0, c.mark())
    assert gpi.relative_alt / 1000.0 == pytest.approx(-expected[2], abs=0.1)  # the same estimate
    # a second vehicle of the same process has its own offset
    other = env.server.vehicle(1).state.ekf_pos_err_m
    assert math.dist(other, expected) > 1e-3
    # the truth file: the exact state, no estimator error
    wait_until(lambda: truth.exists() and len(truth.read_text().splitlines()) >= 4, 3.0, "truth records")
    records = [json.loads(line) for line in truth.read_text().splitlines()[:4]]
    assert {(r["north"], r["east"], r["down"]) for r in records if r["sysid"] == 1} == {(0.0, 0.0, 0.0)}
    assert {(r["north"], r["east"], r["down"]) for r in records if r["sysid"] == 2} == {(0.0, 5.0, 0.0)}


def test_px4_offsets_repeat_with_the_seed_and_change_with_another(mock_env):
    seen = []
    for seed in (11, 11, 12):
        env = mock_env(seed=seed)
        seen.append(mean_local_position(env.client, 1))
        env.server.close()
    assert seen[0] == pytest.approx(seen[1], abs=0.03)
    assert math.dist(seen[0], seen[2]) > 0.05 or abs(math.hypot(*seen[0][:2]) - math.hypot(*seen[2][:2])) > 0.05


def test_px4_offboard_leg_on_the_wire_lags_like_px4(mock_env, tmp_path):
    truth = tmp_path / "truth.jsonl"
    env = mock_env(params={**FAST, **NO_EKF}, truth_path=str(truth))
    c = env.client
    take_off(env)
    start_offboard(env, (0.0, 0.0, 0.0))
    mode_is(c, OFFBOARD)
    leg_start = time.monotonic()
    vx: list[tuple[float, float]] = []
    mark = c.mark()
    while time.monotonic() - leg_start < 5.0:  # 20 Hz, like MAVSDK
        c.velocity_ned(1.0, 0.0, 0.0)
        sent = time.monotonic()
        wait_until(lambda: time.monotonic() - sent >= 0.05, 0.2, "50 ms", pump=c.pump)
    for r in c.timed("LOCAL_POSITION_NED", mark):
        vx.append((r.t - leg_start, r.msg.vx))
    after_0_3 = [v for t, v in vx if 0.25 <= t <= 0.35]
    after_4_5 = [v for t, v in vx if 4.4 <= t <= 4.9]
    assert after_0_3 and max(after_0_3) < 0.5, f"PX4 lags: {after_0_3} m/s 0.3 s into a 1 m/s step"
    assert after_4_5 and 0.72 <= statistics.fmean(after_4_5) <= 0.92, after_4_5
    records = [json.loads(line) for line in truth.read_text().splitlines() if line.strip()]
    assert max(r["v_north"] for r in records) < 1.0


def test_the_heading_error_turns_a_moving_vehicles_velocity_estimate_and_grows_in_after_liftoff():
    # PX4 SITL's heading estimate goes 7-14 deg off in flight: the velocity it reports (and
    # holds) is the true one turned by that error, so the error grows with speed.
    p = params(MOCK_EKF_VEL_DR=0.0, MOCK_EKF_VEL_DRZ=0.0, MOCK_EKF_HDG_DR=0.0, MOCK_EKF_HDG_OFS=10.0)
    ekf = estimator.boot(0, 1)
    v = (1.0, 0.0, 0.0)
    _, on_ground = estimator.errors(ekf, 1.0, p, 0.0, v)
    assert on_ground == (0.0, 0.0, 0.0)
    _, half = estimator.errors(ekf, 1.0, p, estimator.VEL_ERROR_GROWS_S / 2, v)
    _, full = estimator.errors(ekf, 1.0, p, 60.0, v)
    turned = (v[0] + full[0], v[1] + full[1])
    assert math.degrees(abs(math.atan2(turned[1], turned[0]))) == pytest.approx(10.0, abs=1e-9)
    assert math.hypot(*turned) == pytest.approx(1.0, abs=1e-12)  # turned, not scaled
    assert math.hypot(*half[:2]) == pytest.approx(0.5 * math.hypot(*full[:2]), rel=0.02)
    _, hovering_err = estimator.errors(ekf, 1.0, p, 60.0, (0.0, 0.0, 0.0))
    assert hovering_err == (0.0, 0.0, 0.0)
    signs = {math.copysign(1.0, estimator.errors(estimator.boot(seed, 1), 1.0, p, 60.0, v)[1][1])
             for seed in range(20)}
    assert signs == {-1.0, 1.0}, "the error's sign differs between vehicles"


def test_a_lasting_velocity_error_drags_the_position_estimate_off_and_gnss_pulls_it_back():
    p = params()
    gain, tau = p["MOCK_EKF_VPOS_G"], p["MOCK_EKF_VPOS_T"]
    err = (0.5, -0.2, 0.3)

    def held(ekf: estimator.EkfState, e: tuple, seconds: float, dt: float) -> estimator.EkfState:
        for _ in range(int(round(seconds / dt))):
            ekf = estimator.integrate_velocity_error(ekf, e, dt, p)
        return ekf

    fine, coarse = held(estimator.boot(1, 1), err, 2.0, 0.001), held(estimator.boot(1, 1), err, 2.0, 0.5)
    # Exact for an error held over each step: the steps' size does not matter.
    assert coarse.vel_pos_m == pytest.approx(fine.vel_pos_m, abs=1e-9)
    grown = gain * tau * (1.0 - math.exp(-2.0 / tau))
    assert fine.vel_pos_m == pytest.approx((grown * 0.5, grown * -0.2), rel=1e-9)  # no vertical part
    steady = held(fine, err, 30.0, DT)
    assert steady.vel_pos_m == pytest.approx((gain * tau * 0.5, gain * tau * -0.2), rel=1e-6)
    # The error gone, GNSS pulls the estimate back within T.
    back = held(steady, (0.0, 0.0, 0.0), tau, DT)
    assert back.vel_pos_m[0] == pytest.approx(gain * tau * 0.5 * math.exp(-1.0), rel=1e-6)
    # It is part of the position error; T = 0 switches it off.
    base = estimator.errors(estimator.boot(1, 1), 0.0, p)[0]
    pos = estimator.errors(replace(estimator.boot(1, 1), vel_pos_m=steady.vel_pos_m), 0.0, p)[0]
    assert (pos[0] - base[0], pos[1] - base[1], pos[2] - base[2]) == pytest.approx(
        (*steady.vel_pos_m, 0.0), abs=1e-12)
    assert held(steady, err, 1.0, DT).vel_pos_m != (0.0, 0.0)
    assert estimator.integrate_velocity_error(steady, err, DT, params(MOCK_EKF_VPOS_T=0.0)).vel_pos_m == (0.0, 0.0)


def test_in_flight_the_position_estimate_integrates_the_velocity_error_as_px4_sitls_does():
    # The fit that gives G 0.5-0.9, T 0.7-1.4 s (R^2 0.4-0.8) on PX4 SITL SIH's flight logs
    # against the truth (docs/mock-vehicle.md, Behaviour) finds the mock's own parameters in its flight.
    def fitted(p: ParamStore) -> tuple[float, float, float]:
        states = fly(hovering(p), p, OffboardSetpoint(vel_m_s=(0.0, 0.0, 0.0)), 60.0)[::6]  # 10 Hz
        ep = [s.ekf_pos_err_m[:2] for s in states]
        ev = [s.ekf_vel_err_m_s[:2] for s in states]
        rows, ys = [], []
        for k in range(1, len(states) - 1):
            for i in range(2):
                rows.append((ev[k][i], ep[k][i]))
                ys.append((ep[k + 1][i] - ep[k - 1][i]) / (states[k + 1].time_s - states[k - 1].time_s))
        # least squares y = a ev + b ep, by the normal equations
        sxx = sum(r[0] * r[0] for r in rows); sxy = sum(r[0] * r[1] for r in rows)
        syy = sum(r[1] * r[1] for r in rows)
        bx = sum(r[0] * y for r, y in zip(rows, ys)); by = sum(r[1] * y for r, y in zip(rows, ys))
        det = sxx * syy - sxy * sxy
        a, b = (bx * syy - by * sxy) / det, (by * sxx - bx * sxy) / det
        mean = statistics.fmean(ys)
        r2 = 1.0 - sum((a * r[0] + b * r[1] - y) ** 2 for r, y in zip(rows, ys)) / sum((y - mean) ** 2 for y in ys)
        return a, -1.0 / b if b < 0 else math.inf, r2

    # Only the velocity error's slow part and the coupling on: the rest would be noise to the fit.
    quiet = {**NO_EKF, "MOCK_EKF_VEL_DR": 0.25, "MOCK_EKF_VEL_NSE": 0.0, "MOCK_EKF_POS_NSE": 0.0}
    a, t, r2 = fitted(params(**{**quiet, "MOCK_EKF_VPOS_G": 0.7, "MOCK_EKF_VPOS_T": 1.2}))
    assert a == pytest.approx(0.7, abs=0.1) and t == pytest.approx(1.2, abs=0.25) and r2 > 0.9
    # Without it (NO_EKF has MOCK_EKF_VPOS_G 0) the same velocity error leaves the position alone.
    p = params(**quiet)
    states = fly(hovering(p), p, OffboardSetpoint(vel_m_s=(0.0, 0.0, 0.0)), 20.0)
    assert max(abs(x) for s in states for x in s.ekf_vel_err_m_s[:2]) > 0.1
    assert all(s.ekf_pos_err_m[:2] == (0.0, 0.0) for s in states)


def test_px4_vehicle_in_flight_truly_wanders_as_its_velocity_estimate_errs():
    # The controller holds the estimate: with a velocity error the vehicle truly drifts while
    # the zero it was asked for is what it reports.
    p = params(**{**NO_EKF, "MOCK_EKF_VEL_DR": 0.25})
    s = hovering(p)
    states = fly(s, p, OffboardSetpoint(vel_m_s=(0.0, 0.0, 0.0)), 20.0)
    true_speed = [math.hypot(*x.vel_ned_m_s[:2]) for x in states]
    estimated = [math.hypot(x.vel_ned_m_s[0] + x.ekf_vel_err_m_s[0],
                            x.vel_ned_m_s[1] + x.ekf_vel_err_m_s[1]) for x in states]
    assert max(true_speed) > 0.1
    assert statistics.fmean(estimated[-300:]) < 0.6 * statistics.fmean(true_speed[-300:])
