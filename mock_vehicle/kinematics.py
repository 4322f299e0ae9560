"""The mock's physics: how velocity, position and heading follow the active setpoint.

Pure functions on the model's working state (the attribute names of ``VehicleState``), called
by ``model.step`` once per sub-step; no sockets, no clock. Single integrator with PX4's limits::

    p' = v,   v' = clamp_acc(v_sp - v),   |v_sp,xy| <= MPC_XY_VEL_MAX,
    -MPC_Z_VEL_MAX_UP <= v_sp,z <= MPC_Z_VEL_MAX_DN,   down <= 0 (the ground)

clamp_acc limits the horizontal change to MPC_ACC_HOR and the vertical one to MPC_ACC_UP_MAX
(upwards) / MPC_ACC_DOWN_MAX (downwards). ``Kinematics.UNICYCLE`` keeps horizontal motion along
the heading (the lateral part of a setpoint is ignored) with the yaw rate limited to
MOCK_UNI_YR_MAX. Offboard position setpoints use PX4's P gains (MPC_XY_P, MPC_Z_P); the auto
modes use a braking profile (see ``AUTO_POSITION_GAIN``).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from typing import Any

from mock_vehicle.modes import NavMode

__all__ = ["AUTO_POSITION_GAIN", "Kinematics", "advance_kinematics", "manual_ok", "positive", "stop_point"]

Vec3 = tuple[float, float, float]
NAN = float("nan")
GRAVITY_M_S2 = 9.81
#: Terminal speed of a vehicle with its motors off [m/s].
FALL_SPEED_MAX_M_S = 30.0
#: Position gain of the auto modes [1/s]. PX4 flies them along a jerk-limited trajectory; the
#: mock approximates that with a braking profile at half the acceleration limit and this gain
#: for the last metre, so an auto target is reached without PX4's slow exponential tail.
AUTO_POSITION_GAIN = 2.0


class Kinematics(enum.Enum):
    """How horizontal motion follows the velocity setpoint."""

    SINGLE_INTEGRATOR = "single_integrator"
    UNICYCLE = "unicycle"


def positive(params: Mapping[str, float], name: str, floor: float = 1e-3) -> float:
    """A limit from the params, kept positive so a silly PARAM_SET cannot break the physics."""
    value = params[name]
    return value if value > floor else floor


def manual_ok(s: Any, params: Mapping[str, float]) -> bool:
    """A MANUAL_CONTROL source younger than COM_RC_LOSS_T exists."""
    return s.manual is not None and s.time_s - s.manual_time_s <= params["COM_RC_LOSS_T"]


def stop_point(w: Any, params: Mapping[str, float]) -> Vec3:
    """Where the vehicle comes to rest if it brakes now at the acceleration limits."""
    n, e, d = w.pos_ned_m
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
    height: float = -w.pos_ned_m[2]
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
    n, e, d = w.pos_ned_m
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
                vel.append(0.0)  # a free axis brakes and holds (notes §6)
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


def advance_kinematics(w: Any, dt: float, params: Mapping[str, float]) -> None:
    """Advance velocity, position and heading of the working state ``w`` by ``dt`` [s]."""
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
    if w.landed:
        rate = 0.0
    elif math.isfinite(yaw_target):
        auto_limit = math.radians(positive(params, "MPC_YAWRAUTO_MAX"))
        limit = min(auto_limit, yaw_limit) if unicycle else auto_limit
        rate = _clamp(_wrap_pi(yaw_target - w.yaw_rad) / dt, -limit, limit)
    elif math.isfinite(yaw_rate_sp):
        rate = _clamp(yaw_rate_sp, -yaw_limit, yaw_limit)
    else:
        rate = 0.0
    w.yaw_rad = _wrap_pi(w.yaw_rad + rate * dt)
    w.yaw_rate_rad_s = rate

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
