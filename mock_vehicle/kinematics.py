"""The mock's physics: how velocity, position and heading follow the active setpoint.

Pure functions on the model's working state (the attribute names of ``VehicleState``), called
by ``model.step`` once per sub-step; no sockets, no clock. ``_setpoints`` turns the active mode
into a velocity setpoint v_sp (offboard setpoints, the auto modes' braking profile, Position
mode sticks), limited as PX4's ``PositionControl::_positionControl`` does::

    |v_sp,xy| <= MPC_XY_VEL_MAX,   -MPC_Z_VEL_MAX_UP <= v_sp,z <= MPC_Z_VEL_MAX_DN

Positions used for navigation (position errors, targets, the hold point) are the vehicle's
*estimated* position ``nav_pos`` (the truth plus ``mock_vehicle.estimator``'s slow error with
``Kinematics.PX4``; the truth otherwise), as PX4 navigates on its EKF; the ground is the truth's
(down <= 0 in the local frame).

How the vehicle follows v_sp depends on ``Kinematics``:

* ``PX4`` (default): PX4's velocity controller, the attitude/thrust lag and SIH's drag
  (``mock_vehicle.multicopter``); offboard position setpoints go through PX4's P gains
  (v_sp = MPC_XY_P / MPC_Z_P times the error, plus the velocity feed-forward) with no
  acceleration limit, and an acceleration setpoint is a feed-forward into the controller.
  Touching the ground stops the vehicle (SIH's ground), a landed vehicle does not slide.
* ``IDEAL`` (= ``SINGLE_INTEGRATOR``, its old name): a single integrator with PX4's limits::

      p' = v,   v' = clamp_acc(v_sp - v)

  where clamp_acc limits the horizontal change to MPC_ACC_HOR and the vertical one to
  MPC_ACC_UP_MAX (upwards) / MPC_ACC_DOWN_MAX (downwards); offboard position setpoints use the
  P gains capped by the braking-distance profile sqrt(2 MPC_ACC_HOR |err|).
* ``UNICYCLE``: the ideal integrator, but horizontal motion only along the heading (the lateral
  part of a setpoint is ignored) with the yaw rate limited to MOCK_UNI_YR_MAX.

The auto modes use a braking profile with every kinematics (see ``AUTO_POSITION_GAIN``). With
``PX4``, the auto and Position modes' setpoint is then ramped at MPC_ACC_HOR / MPC_ACC_UP_MAX /
MPC_ACC_DOWN_MAX and its acceleration fed forward (``_trajectory``): that is where those limits
apply with ``PX4``, as PX4 uses them only in its flight tasks' trajectories, never for offboard
setpoints.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from typing import Any

from mock_vehicle.modes import NavMode
from mock_vehicle.multicopter import GRAVITY_M_S2 as PX4_GRAVITY_M_S2
from mock_vehicle.multicopter import velocity_control

__all__ = [
    "AUTO_POSITION_GAIN",
    "Kinematics",
    "advance_kinematics",
    "manual_ok",
    "nav_pos",
    "positive",
    "stop_point",
]

Vec3 = tuple[float, float, float]
NAN = float("nan")
NAN3: Vec3 = (NAN, NAN, NAN)
GRAVITY_M_S2 = 9.81
#: Terminal speed of a vehicle with its motors off [m/s].
FALL_SPEED_MAX_M_S = 30.0
#: Position gain of the auto modes [1/s]. PX4 flies them along a jerk-limited trajectory; the
#: mock approximates that with a braking profile at half the acceleration limit and this gain
#: for the last metre, so an auto target is reached without PX4's slow exponential tail.
AUTO_POSITION_GAIN = 2.0


class Kinematics(enum.Enum):
    """How the vehicle follows the velocity setpoint (see the module docstring)."""

    PX4 = "px4"
    """PX4's velocity controller on SIH's dynamics, with estimator errors (the default)."""
    IDEAL = "ideal"
    """Exact single integrator with PX4's speed and acceleration limits; telemetry is the truth."""
    SINGLE_INTEGRATOR = "single_integrator"
    """The old name of IDEAL: the same behaviour."""
    UNICYCLE = "unicycle"
    """IDEAL, but horizontal motion only along the heading."""


def positive(params: Mapping[str, float], name: str, floor: float = 1e-3) -> float:
    """A limit from the params, kept positive so a silly PARAM_SET cannot break the physics."""
    value = params[name]
    return value if value > floor else floor


def manual_ok(s: Any, params: Mapping[str, float]) -> bool:
    """A MANUAL_CONTROL source younger than COM_RC_LOSS_T exists."""
    return s.manual is not None and s.time_s - s.manual_time_s <= params["COM_RC_LOSS_T"]


def nav_pos(w: Any) -> Vec3:
    """The position the vehicle navigates on [m; local NED]: its estimate (truth + slow EKF
    error) with an estimator, else the truth."""
    if w.ekf is None:
        pos: Vec3 = w.pos_ned_m
        return pos
    n, e, d = w.pos_ned_m
    en, ee, ed = w.ekf_pos_err_m
    return (n + en, e + ee, d + ed)


def stop_point(w: Any, params: Mapping[str, float]) -> Vec3:
    """Where the vehicle comes to rest if it brakes now at the acceleration limits."""
    n, e, d = nav_pos(w)
    if w.landed:
        return (n, e, d)
    vn, ve, vd = w.vel_ned_m_s
    a_xy = positive(params, "MPC_ACC_HOR")
    a_z = positive(params, "MPC_ACC_UP_MAX" if vd > 0 else "MPC_ACC_DOWN_MAX")
    v_xy = math.hypot(vn, ve)
    k = v_xy / (2.0 * a_xy)
    return (n + vn * k, e + ve * k, min(0.0, d + vd * abs(vd) / (2.0 * a_z)))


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
    height: float = -nav_pos(w)[2]
    fast = positive(params, "MPC_Z_V_AUTO_DN")
    slow = positive(params, "MPC_LAND_SPEED")
    alt1, alt2 = params["MPC_LAND_ALT1"], params["MPC_LAND_ALT2"]
    if height >= alt1:
        return fast
    if height <= alt2 or alt1 <= alt2:
        return slow
    return slow + (fast - slow) * (height - alt2) / (alt1 - alt2)


def _setpoints(w: Any, dt: float, params: Mapping[str, float]) -> tuple[Vec3, float, float, bool]:
    """Velocity setpoint [m/s NED], yaw target [rad] or NaN, yaw-rate setpoint [rad/s] or NaN,
    and whether the horizontal part comes from a position target (auto steering for unicycles)."""
    n, e, d = nav_pos(w)
    xy_p = positive(params, "MPC_XY_P")
    z_p = positive(params, "MPC_Z_P")
    acc_xy = positive(params, "MPC_ACC_HOR")
    acc_z = min(positive(params, "MPC_ACC_UP_MAX"), positive(params, "MPC_ACC_DOWN_MAX"))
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
                vel.append(0.0)  # a free axis brakes and holds (docs/px4-facts.md §6)
        pos_driven = math.isfinite(sp.pos_ned_m[0]) or math.isfinite(sp.pos_ned_m[1])
        return (vel[0], vel[1], vel[2]), sp.yaw_rad, sp.yaw_rate_rad_s, pos_driven
    if mode.needs_manual_control and manual_ok(w, params):
        m = w.manual
        v_man = positive(params, "MPC_VEL_MANUAL")
        fwd, right = _clamp(m.x, -1, 1) * v_man, _clamp(m.y, -1, 1) * v_man
        c, s = math.cos(w.yaw_rad), math.sin(w.yaw_rad)
        throttle = _clamp(m.z, 0, 1) * 2.0 - 1.0
        vz = -throttle * (params["MPC_Z_VEL_MAX_UP"] if throttle > 0 else params["MPC_Z_VEL_MAX_DN"])
        if abs(throttle) < 0.1:
            vz = 0.0
        rate = _clamp(m.r, -1, 1) * math.radians(positive(params, "MC_YAWRATE_MAX"))
        return (c * fwd - s * right, s * fwd + c * right, vz), NAN, rate, False
    tn, te, td = w.target_ned_m
    k_auto, a_xy, a_z = AUTO_POSITION_GAIN, 0.5 * acc_xy, 0.5 * acc_z
    if mode is NavMode.AUTO_TAKEOFF:
        vz = max(-positive(params, "MPC_TKO_SPEED"), _axis_to(td - d, k_auto, a_z))
        vx, vy = _axis_to(tn - n, k_auto, a_xy), _axis_to(te - e, k_auto, a_xy)
        return (vx, vy, vz), w.target_yaw_rad, NAN, False
    if mode is NavMode.AUTO_LAND or (mode is NavMode.AUTO_RTL and w.rtl_phase == 2):
        vx, vy = _axis_to(tn - n, k_auto, a_xy), _axis_to(te - e, k_auto, a_xy)
        if mode is NavMode.AUTO_RTL:
            hn, he, _ = w.home_ned_m
            vx, vy = _axis_to(hn - n, k_auto, a_xy), _axis_to(he - e, k_auto, a_xy)
        return (vx, vy, _land_speed(w, params)), w.target_yaw_rad, NAN, False
    # Hold / reposition / RTL climb and return / Mission stand-in: fly to the target point
    cruise = w.auto_speed_m_s if math.isfinite(w.auto_speed_m_s) else positive(params, "MPC_XY_CRUISE")
    en, ee = tn - n, te - e
    dist = math.hypot(en, ee)
    speed = min(cruise, k_auto * dist, math.sqrt(2.0 * a_xy * dist))
    vx, vy = (en / dist * speed, ee / dist * speed) if dist > 1e-9 else (0.0, 0.0)
    vz = _axis_to(td - d, k_auto, a_z)
    if mode is NavMode.AUTO_RTL:
        vz = max(vz, -positive(params, "MPC_Z_V_AUTO_UP"))
        if w.rtl_phase == 0:
            vx, vy = 0.0, 0.0
    return (vx, vy, vz), w.target_yaw_rad, NAN, True


def _offboard_px4(w: Any, pos: Vec3, params: Mapping[str, float]) -> tuple[Vec3, Vec3, float]:
    """PX4's offboard setpoint: velocity setpoint (NaN on an acceleration-only axis),
    acceleration feed-forward, and the trajectory's down velocity (NaN without one).

    ``PositionControl::_positionControl``: v_sp = P (p_sp - p) + v_ff; ``_velocityControl``
    adds a_ff; an axis with neither position nor velocity nor acceleration brakes and holds
    (PX4's failsafe setpoint).
    """
    sp = w.setpoint
    (pn, pe, pd), (vn, ve, vd), (an, ae, ad) = sp.pos_ned_m, sp.vel_m_s, sp.acc_m_s2
    if pn != pn and pe != pe and pd != pd and an != an and ae != ae and ad != ad:
        # velocity only (the common swarm setpoint): an unused axis holds
        return ((vn if vn == vn else 0.0, ve if ve == ve else 0.0, vd if vd == vd else 0.0),
                (0.0, 0.0, 0.0), vd if vd == vd else NAN)
    gains = (params["MPC_XY_P"], params["MPC_XY_P"], params["MPC_Z_P"])
    vel = [0.0, 0.0, 0.0]
    acc = [0.0, 0.0, 0.0]
    for i in range(3):
        p, v, a = sp.pos_ned_m[i], sp.vel_m_s[i], sp.acc_m_s2[i]
        v_ok, a_ok = v == v, a == a  # not NaN (setpoints are validated finite or NaN)
        if p == p:
            vel[i] = gains[i] * (p - pos[i]) + (v if v_ok else 0.0)
        elif v_ok:
            vel[i] = v
        elif a_ok:
            vel[i] = NAN
        acc[i] = a if a_ok else 0.0
    return (vel[0], vel[1], vel[2]), (acc[0], acc[1], acc[2]), vd if vd == vd else NAN


def _limit_velocity(sn: float, se: float, sd: float, params: Mapping[str, float]) -> Vec3:
    """MPC_XY_VEL_MAX on the horizontal norm, MPC_Z_VEL_MAX_UP/DN vertically (NaN passes)."""
    v_max = max(params["MPC_XY_VEL_MAX"], 1e-3)
    if sn * sn + se * se > v_max * v_max:
        s_xy = math.hypot(sn, se)
        sn, se = sn / s_xy * v_max, se / s_xy * v_max
    if sd == sd:
        sd = _clamp(sd, -max(params["MPC_Z_VEL_MAX_UP"], 1e-3), max(params["MPC_Z_VEL_MAX_DN"], 1e-3))
    return sn, se, sd


def _advance_yaw(w: Any, dt: float, yaw_target: float, yaw_rate_sp: float, yaw_limit: float,
                 auto_limit: float) -> None:
    if w.landed:
        rate = 0.0
    elif math.isfinite(yaw_target):
        rate = _clamp(_wrap_pi(yaw_target - w.yaw_rad) / dt, -auto_limit, auto_limit)
    elif math.isfinite(yaw_rate_sp):
        rate = _clamp(yaw_rate_sp, -yaw_limit, yaw_limit)
    else:
        w.yaw_rate_rad_s = 0.0
        return
    w.yaw_rad = _wrap_pi(w.yaw_rad + rate * dt)
    w.yaw_rate_rad_s = rate


def _reset_controller(w: Any) -> None:
    w.vel_int_m_s2 = w.vel_dot_m_s2 = w.acc_lag_m_s2 = (0.0, 0.0, 0.0)
    w.vel_traj_m_s = NAN3


def _trajectory(w: Any, target: Vec3, vel: Vec3, dt: float, params: Mapping[str, float]) -> tuple[Vec3, Vec3]:
    """The auto and manual modes' trajectory (``Kinematics.PX4``): PX4's flight tasks hand the
    position controller an acceleration-limited velocity with its acceleration as feed-forward;
    the mock ramps the mode's velocity setpoint ``target`` at MPC_ACC_HOR (horizontal) and
    MPC_ACC_UP_MAX / MPC_ACC_DOWN_MAX (vertical), starting from the velocity ``vel``.

    Returns:
        (trajectory velocity [m/s; NED], its acceleration [m/s^2; NED]).
    """
    tn, te, td = w.vel_traj_m_s
    if tn != tn:  # just entered (or left offboard): start where the vehicle is
        tn, te, td = vel
    sn, se, sd = target
    acc_xy = positive(params, "MPC_ACC_HOR") * dt
    dn, de = sn - tn, se - te
    mag = math.hypot(dn, de)
    if mag > acc_xy:
        dn, de = dn / mag * acc_xy, de / mag * acc_xy
    dd = _clamp(sd - td, -positive(params, "MPC_ACC_UP_MAX") * dt, positive(params, "MPC_ACC_DOWN_MAX") * dt)
    traj = (tn + dn, te + de, td + dd)
    w.vel_traj_m_s = traj
    return traj, (dn / dt, de / dt, dd / dt)


def _advance_px4(w: Any, dt: float, params: Mapping[str, float]) -> None:
    """``Kinematics.PX4``: PX4's velocity controller flying SIH's point mass (multicopter.py)."""
    vn, ve, vd = w.vel_ned_m_s
    kv = max(0.0, params["SIH_KDV"]) / positive(params, "SIH_MASS")
    decay = math.exp(-kv * dt)
    gain = (1.0 - decay) / kv if kv > 1e-9 else dt  # v <- v decay + a gain: exact for v' = a - kv v
    if not w.armed:
        _reset_controller(w)
        w.yaw_rate_rad_s = 0.0
        w.vz_sp_m_s = NAN
        if w.landed:
            w.vel_ned_m_s = (0.0, 0.0, 0.0)
            return
        g = PX4_GRAVITY_M_S2  # motors off in the air: gravity and SIH's drag
        _integrate_px4(w, (vn * decay, ve * decay, vd * decay + g * gain), dt, g)
        return

    en, ee, ed = w.ekf_vel_err_m_s
    est = (vn + en, ve + ee, vd + ed)
    if w.mode is NavMode.OFFBOARD and w.setpoint is not None:
        (sn, se, sd), acc_ff, vz_traj = _offboard_px4(w, nav_pos(w), params)
        sp = w.setpoint
        yaw_target, yaw_rate_sp = sp.yaw_rad, sp.yaw_rate_rad_s
        sn, se, sd = _limit_velocity(sn, se, sd, params)
        w.vel_traj_m_s = NAN3
    else:
        (sn, se, sd), yaw_target, yaw_rate_sp, _ = _setpoints(w, dt, params)
        (sn, se, sd), acc_ff = _trajectory(w, _limit_velocity(sn, se, sd, params), est, dt, params)
        vz_traj = sd
    if math.isinf(sn) or math.isinf(se) or math.isinf(sd):
        sn = se = sd = 0.0  # cannot happen with validated inputs; never let inf into the state
    w.vz_sp_m_s = vz_traj
    _advance_yaw(w, dt, yaw_target, yaw_rate_sp, math.radians(positive(params, "MC_YAWRATE_MAX")),
                 math.radians(positive(params, "MPC_YAWRAUTO_MAX")))

    wants_climb = sd < -0.05 or (sd != sd and acc_ff[2] < 0.0)
    if w.mode not in _MAY_TAKE_OFF and not w.mode.needs_manual_control:
        # PX4's auto flight tasks ask for a takeoff only in Takeoff (FlightTaskAuto); Hold on
        # the ground stays there however its (estimated) target drifts
        wants_climb = False
    if w.landed and not wants_climb:
        # on the ground without a climb command: PX4 holds the thrust at zero and resets the
        # integrators until takeoff (MulticopterPositionControl.cpp, not_taken_off)
        _reset_controller(w)
        w.vel_ned_m_s = w.acc_ned_m_s2 = (0.0, 0.0, 0.0)
        return
    (an, ae, ad), w.vel_int_m_s2, w.vel_dot_m_s2 = velocity_control(
        (sn, se, sd), acc_ff, est, w.acc_ned_m_s2, w.vel_int_m_s2, w.vel_dot_m_s2, dt, params)
    tau, tau_z = params["MOCK_ATT_TAU"], params["MOCK_THR_TAU"]
    lag = 1.0 - math.exp(-dt / tau) if tau > 1e-4 else 1.0
    lag_z = 1.0 - math.exp(-dt / tau_z) if tau_z > 1e-4 else 1.0
    ln, le, ld = w.acc_lag_m_s2
    ln += lag * (an - ln)
    le += lag * (ae - le)
    ld += lag_z * (ad - ld)
    if w.landed:  # a landed multicopter does not slide; it must climb first
        ln = le = 0.0
        w.vel_int_m_s2 = (0.0, 0.0, w.vel_int_m_s2[2])
    w.acc_lag_m_s2 = (ln, le, ld)
    _integrate_px4(w, (vn * decay + ln * gain, ve * decay + le * gain, vd * decay + ld * gain), dt, ld - kv * vd)


_MAY_TAKE_OFF = frozenset({NavMode.OFFBOARD, NavMode.AUTO_TAKEOFF})


def _integrate_px4(w: Any, new_vel: Vec3, dt: float, acc_down: float) -> None:
    """Trapezoidal position update; SIH's ground: contact while pushing down stops the vehicle."""
    vn, ve, vd = w.vel_ned_m_s
    n, e, d = w.pos_ned_m
    n += 0.5 * (vn + new_vel[0]) * dt
    e += 0.5 * (ve + new_vel[1]) * dt
    d += 0.5 * (vd + new_vel[2]) * dt
    if d >= 0.0 and (new_vel[2] >= 0.0 or acc_down >= 0.0):
        d = 0.0
        new_vel = (0.0, 0.0, 0.0)
    w.pos_ned_m = (n, e, d)
    w.acc_ned_m_s2 = ((new_vel[0] - vn) / dt, (new_vel[1] - ve) / dt, (new_vel[2] - vd) / dt)
    w.vel_ned_m_s = new_vel


def advance_kinematics(w: Any, dt: float, params: Mapping[str, float]) -> None:
    """Advance velocity, position and heading of the working state ``w`` by ``dt`` [s]."""
    if w.kinematics is Kinematics.PX4:
        _advance_px4(w, dt, params)
        return
    vn, ve, vd = w.vel_ned_m_s
    n, e, d = w.pos_ned_m
    if not w.armed:
        if w.landed:
            w.vel_ned_m_s = (0.0, 0.0, 0.0)
            w.yaw_rate_rad_s = 0.0
            return
        # motors off in the air: fall, horizontal speed decays
        acc = positive(params, "MPC_ACC_HOR")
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
    v_max = positive(params, "MPC_XY_VEL_MAX")
    s_xy = math.hypot(sn, se)
    if s_xy > v_max:
        sn, se = sn / s_xy * v_max, se / s_xy * v_max
    sd = _clamp(sd, -positive(params, "MPC_Z_VEL_MAX_UP"), positive(params, "MPC_Z_VEL_MAX_DN"))
    if not (math.isfinite(sn) and math.isfinite(se) and math.isfinite(sd)):
        sn = se = sd = 0.0  # cannot happen with validated inputs; never let NaN into the state

    # yaw
    yaw_limit = math.radians(positive(params, "MOCK_UNI_YR_MAX" if unicycle else "MC_YAWRATE_MAX"))
    auto_limit = math.radians(positive(params, "MPC_YAWRAUTO_MAX"))
    _advance_yaw(w, dt, yaw_target, yaw_rate_sp, yaw_limit, min(auto_limit, yaw_limit) if unicycle else auto_limit)

    # vertical, with the asymmetric acceleration limits (down is positive)
    dv = sd - vd
    dv = _clamp(dv, -positive(params, "MPC_ACC_UP_MAX") * dt, positive(params, "MPC_ACC_DOWN_MAX") * dt)
    new_vd = vd + dv
    acc_xy = positive(params, "MPC_ACC_HOR") * dt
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
    w.acc_ned_m_s2 = ((new_vel[0] - vn) / dt, (new_vel[1] - ve) / dt, (new_vel[2] - vd) / dt)
    w.vel_ned_m_s = new_vel
    if not w.armed:
        w.contact_s = (w.contact_s + dt) if d >= -1e-6 else 0.0
