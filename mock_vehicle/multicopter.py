"""PX4's multicopter velocity control and SIH's translational dynamics, as ``--kinematics px4``.

Owns: one control-and-physics step of the velocity loop, as pure functions of floats; no
sockets, no clock, no flight modes (``mock_vehicle.kinematics`` chooses the setpoint and handles
the ground). It models what a user sees of PX4 v1.16 SITL with SIH, from PX4's source:

Velocity PID (``src/modules/mc_pos_control/PositionControl/PositionControl.cpp``,
``_velocityControl``), per axis i, velocity setpoint v_sp, estimated velocity v::

    e = v_sp - v
    a_sp = a_ff + P_i e + I_state - D_i vdot          (axes without a velocity setpoint: a_sp = a_ff)
    vdot <- vdot + alpha (dv/dt - vdot),  alpha = h / (h + 1 / (2 pi MPC_VELD_LP))

with P, I, D = MPC_XY_VEL_{P,I,D}_ACC horizontally and MPC_Z_VEL_{P,I,D}_ACC vertically
(``multicopter_position_control_gain_params.c``), ``vdot`` the low-passed derivative of the
velocity (``MulticopterPositionControl.cpp``, ``set_vehicle_states``; PX4's ``AlphaFilter``).

Acceleration to thrust (``_accelerationControl``, MPC_ACC_DECOUPLE = 1, PX4's default), with
g = 9.80665, T_h = MPC_THR_HOVER::

    tilt = min(atan(|a_sp,xy| / g), MPC_TILTMAX_AIR)
    c = min((a_sp,z T_h / g - T_h) / cos(tilt), -MPC_THR_MIN)          (collective, < 0 is up)
    thr_xy = -c sin(tilt) a_sp,xy / |a_sp,xy|,   thr_z = c cos(tilt)

then ``_velocityControl``'s limits: vertical priority within MPC_THR_MAX keeping a horizontal
margin MPC_THR_XY_MARG, and the produced acceleration a = thr g / T_h + g e_down. Anti-windup:
no vertical integration while the thrust is at its minimum (and e_z >= 0) or maximum (and
e_z <= 0); horizontally the tracking anti-windup ``e_xy -= 2 / P_xy (a_sp,xy - a_xy)`` while
the request exceeds what is produced. Then ``I_state += I e h``, the vertical part clipped to
+-g.

Attitude and motors (mock only; PX4's attitude/rate loops and SIH's motor lag SIH_T_TAU)::

    a_lag <- a_lag + (1 - exp(-h / tau)) (a - a_lag),   tau = MOCK_ATT_TAU horizontally (the
                                                        attitude loop must tilt the vehicle),
                                                        MOCK_THR_TAU vertically (thrust only)

Translational dynamics (``src/modules/simulation/simulator_sih/sih.cpp``,
``generate_force_and_torques``: ``_Fa_E = -_KDV * _v_E``), k = SIH_KDV / SIH_MASS::

    v' = a_lag - k v        (exact over the step: v <- v e^{-kh} + a_lag (1 - e^{-kh}) / k)

With PX4's defaults (P 1.8, I 0.4, D 0.2, drag 1/s) a 1 m/s step reaches half its value after
~0.6 s and ~0.85 m/s after 5 s: the integrator slowly takes over the drag, as on SIH.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

__all__ = ["GRAVITY_M_S2", "ControlOutput", "velocity_control"]

Vec3 = tuple[float, float, float]
#: PX4's CONSTANTS_ONE_G [m/s^2].
GRAVITY_M_S2 = 9.80665
_TWO_PI = 2.0 * math.pi

#: (produced acceleration a [m/s^2; NED, relative to hover], new integrator [m/s^2],
#: new filtered velocity derivative [m/s^2]).
ControlOutput = tuple[Vec3, Vec3, Vec3]


def velocity_control(
    vel_sp: Vec3,
    acc_ff: Vec3,
    vel: Vec3,
    acc_meas: Vec3,
    vel_int: Vec3,
    vel_dot: Vec3,
    h: float,
    params: Mapping[str, float],
) -> ControlOutput:
    """One step of PX4's velocity controller (see the module docstring for the formulas).

    Args:
        vel_sp: velocity setpoint [m/s; NED]; NaN on an axis without one (then only acc_ff).
        acc_ff: acceleration feed-forward [m/s^2; NED]; 0 where there is none.
        vel: estimated velocity [m/s; NED].
        acc_meas: its derivative over the last step [m/s^2; NED] (input of the D term).
        vel_int: the integrator before the step [m/s^2; NED].
        vel_dot: the filtered derivative before the step [m/s^2; NED].
        h: the step [s], > 0.
        params: the MPC_* parameters named in the module docstring.

    Returns:
        (produced acceleration, new integrator, new filtered derivative).
    """
    g = GRAVITY_M_S2
    p_xy, p_z = params["MPC_XY_VEL_P_ACC"], params["MPC_Z_VEL_P_ACC"]
    i_xy, i_z = params["MPC_XY_VEL_I_ACC"], params["MPC_Z_VEL_I_ACC"]
    d_xy, d_z = params["MPC_XY_VEL_D_ACC"], params["MPC_Z_VEL_D_ACC"]
    lp_hz = params["MPC_VELD_LP"]
    alpha = h / (h + 1.0 / (_TWO_PI * lp_hz)) if lp_hz > 0.0 else 1.0
    fx = vel_dot[0] + alpha * (acc_meas[0] - vel_dot[0])
    fy = vel_dot[1] + alpha * (acc_meas[1] - vel_dot[1])
    fz = vel_dot[2] + alpha * (acc_meas[2] - vel_dot[2])

    ix, iy, iz = vel_int
    iz = g if iz > g else -g if iz < -g else iz
    sx, sy, sz = vel_sp
    if sx == sx and sy == sy:  # not NaN
        ex, ey = sx - vel[0], sy - vel[1]
        ax = acc_ff[0] + p_xy * ex + ix - d_xy * fx
        ay = acc_ff[1] + p_xy * ey + iy - d_xy * fy
    else:
        ex = ey = 0.0
        ax, ay = acc_ff[0], acc_ff[1]
    if sz == sz:
        ez = sz - vel[2]
        az = acc_ff[2] + p_z * ez + iz - d_z * fz
    else:
        ez = 0.0
        az = acc_ff[2]

    # _accelerationControl (decoupled): tilt-limited body z, collective thrust
    hover = params["MPC_THR_HOVER"]
    hover = 0.1 if hover < 0.1 else hover
    thr_min = max(params["MPC_THR_MIN"], 1e-3)
    thr_max = params["MPC_THR_MAX"]
    a_xy = math.hypot(ax, ay)
    tilt_max = math.radians(min(max(params["MPC_TILTMAX_AIR"], 0.0), 89.0))
    n = math.hypot(a_xy, g)
    cos_t, sin_t = g / n, a_xy / n
    if sin_t > math.sin(tilt_max):
        cos_t, sin_t = math.cos(tilt_max), math.sin(tilt_max)
    collective = min((az * hover / g - hover) / cos_t, -thr_min)
    thr_xy = -collective * sin_t
    thr_z = collective * cos_t
    if (thr_z >= -thr_min and ez >= 0.0) or (thr_z <= -thr_max and ez <= 0.0):
        ez = 0.0  # vertical anti-windup
    # vertical priority, keeping a horizontal margin
    margin = min(thr_xy, params["MPC_THR_XY_MARG"])
    thr_z = max(thr_z, -math.sqrt(max(0.0, thr_max * thr_max - margin * margin)))
    thr_xy_max = math.sqrt(max(0.0, thr_max * thr_max - thr_z * thr_z))
    if thr_xy > thr_xy_max:
        thr_xy = thr_xy_max
    scale = g / hover
    if a_xy > 1e-12:
        k = thr_xy * scale / a_xy
        px, py = ax * k, ay * k
    else:
        px = py = 0.0
    pz = thr_z * scale + g
    if a_xy * a_xy > px * px + py * py and p_xy > 1e-6:
        arw = 2.0 / p_xy  # tracking anti-windup (Rundqwist 1990), as PositionControl.cpp
        ex -= arw * (ax - px)
        ey -= arw * (ay - py)
    iz += i_z * ez * h
    iz = g if iz > g else -g if iz < -g else iz
    return (px, py, pz), (ix + i_xy * ex * h, iy + i_xy * ey * h, iz), (fx, fy, fz)
