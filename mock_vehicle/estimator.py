"""The mock's estimator error: how far PX4's position estimate (EKF2) is from the truth.

Owns: the per-vehicle error process of ``--kinematics px4`` and the telemetry noise drawn on
top of it. Pure functions on an immutable ``EkfState``; no clock, no sockets, no global random
state. It must not touch the true state: the model keeps the truth, telemetry reports
``truth + error``, and the ``--truth`` file keeps writing the truth.

The error of vehicle ``sysid`` at time t (seconds since boot) is::

    e_pos(t) = b + sigma * x(t) + c(t) + z_drift(t) e_down + n_pos,
                                                                n_pos ~ N(0, MOCK_EKF_POS_NSE^2 I)
    e_vel(t) = (R(psi(t)) - I) v + S_v y(t) + z_rate(t) e_down + n_vel,
                                                                n_vel ~ N(0, MOCK_EKF_VEL_NSE^2 I)

* ``b``, the offset at boot: horizontal magnitude uniform in [MOCK_EKF_OFS_MIN, MOCK_EKF_OFS_MAX]
  in a uniformly random direction, vertical uniform in [-MOCK_EKF_OFS_Z, +MOCK_EKF_OFS_Z].
* ``x(t)``, a slow drift: a unit first-order Gauss-Markov process per axis sampled on knots
  ``KNOT_S`` apart, ``x[k+1] = phi x[k] + sqrt(1 - phi^2) w[k]``, ``phi = exp(-KNOT_S / tau)``,
  ``tau = MOCK_EKF_DRIFT_T``, ``w[k] ~ N(0, 1)``, ``x[0] = 0``, clipped to +-``DRIFT_CLIP``
  (so the drift stays within ``DRIFT_CLIP * sigma``), linear between knots;
  ``sigma = MOCK_EKF_DRIFT`` is its standard deviation [m].
* ``psi(t)``, the heading estimate's error (in flight only, like ``y``): ``s MOCK_EKF_HDG_OFS +
  MOCK_EKF_HDG_DR h(t)`` [deg] with ``s`` = +-1 drawn at boot and ``h`` a third unit Gauss-Markov
  process (correlation time MOCK_EKF_HDG_DRT); ``R(psi)`` turns the true horizontal velocity
  ``v`` about the vertical, so a vehicle that moves reports (and its controller holds) a
  velocity turned by ``psi``: PX4 SITL's heading estimate goes 7-14 deg off once it fuses the
  magnetometer in flight.
* ``y(t)``, the velocity estimate's own slow error (in flight only: it grows in linearly over
  ``VEL_ERROR_GROWS_S`` after liftoff): a second unit Gauss-Markov process per axis
  on the same knots, correlation time MOCK_EKF_VEL_DRT, scaled by ``S_v`` = diag(MOCK_EKF_VEL_DR,
  MOCK_EKF_VEL_DR, MOCK_EKF_VEL_DRZ) [m/s]. PX4 SITL's EKF2 on SIH has it (its heading estimate
  goes 10-14 deg off once it fuses the magnetometer in flight, and GNSS velocity is weighted
  weakly), and the two are not each other's integral and derivative: GNSS keeps correcting the
  position while the controller holds the erroneous velocity, so the vehicle truly wanders by
  ``-S_v y`` while its reported position follows the truth (within ``e_pos``). Measured with
  ``bench/bench_px4_response.py`` (figures in docs/px4.md).
* ``c(t)``, what the velocity estimate's error builds up in the position estimate (horizontal):
  ``c' = G e_vel_h - c / T`` with ``G = MOCK_EKF_VPOS_G``, ``T = MOCK_EKF_VPOS_T`` (``T`` = 0: none).
  EKF2 integrates its velocity and GNSS pulls the position back, so a velocity error that lasts
  drags the position estimate ``G T e_vel`` off the truth, and the motion of the position
  estimate then lags the truth by as much: fitted on PX4 SITL SIH flight logs against the truth
  (fig3, fig5, distance-3d and crossing-3d, 19 vehicles), ``G`` 0.5-0.9 and ``T`` 0.7-1.4 s, R^2
  0.4-0.8. It is the one state the model integrates (``integrate_velocity_error``), exactly for
  an error held over each step, so it depends on the trajectory, not on how a step is cut.
* ``z_drift``: the estimate sinks at ``z_rate = MOCK_EKF_Z_DRIFT`` m/s while the vehicle is
  armed, not yet landed and truly on the ground (the model decides when; see
  ``mock_vehicle.land_detector``); accumulated until the next boot. Default 0.
* ``n_pos``, ``n_vel``: white noise, drawn once per telemetry instant (``telemetry_noise``).

Only the white noise comes from a ``random.Random``; everything else but ``c`` (which follows
the flight) is a pure function of (seed, sysid, boot count, time since that boot) through a counter-based hash (SplitMix64), so a vehicle's errors do
not depend on how the time steps were cut, nor on any other vehicle. The random draws are
stored dimensionless and scaled by the parameters when used, so a PARAM_SET of a size takes
effect at once. GPS_GLOBAL_ORIGIN and HOME_POSITION are not affected (real PX4 reports them in
agreement to millimetres; the error is in the position estimate relative to them).
"""

from __future__ import annotations

import math
import random
from collections.abc import Mapping
from dataclasses import dataclass

__all__ = [
    "DRIFT_CLIP",
    "KNOT_S",
    "VEL_ERROR_GROWS_S",
    "EkfState",
    "advance",
    "boot",
    "errors",
    "integrate_velocity_error",
    "noise_rng",
    "reboot",
    "telemetry_noise",
]

Vec3 = tuple[float, float, float]
#: Spacing of the drift process's knots [s].
KNOT_S = 1.0
#: The unit drift process is clipped to this many standard deviations (keeps it bounded).
DRIFT_CLIP = 3.0
#: The velocity estimate's own error grows in over this long after liftoff [s]: on the ground
#: PX4's EKF2 holds the velocity near zero; about 4 s after take-off it starts fusing the
#: magnetometer in flight, and its heading (and with it the velocity) goes off.
VEL_ERROR_GROWS_S = 4.0

_M64 = (1 << 64) - 1
_TWO_PI = 2.0 * math.pi


def _mix(z: int) -> int:
    """SplitMix64's finaliser: a well-mixed 64-bit hash of ``z``."""
    z = (z + 0x9E3779B97F4A7C15) & _M64
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _M64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _M64
    return z ^ (z >> 31)


def _key(*parts: int) -> int:
    k = 0
    for part in parts:
        k = _mix(k ^ (part & _M64))
    return k


def _uniform(key: int, n: int) -> float:
    """The n-th uniform number in (0, 1) of the stream ``key``."""
    return ((_mix(key ^ _mix(n)) >> 11) + 0.5) / float(1 << 53)


def _normal(key: int, n: int) -> float:
    """The n-th standard normal number of the stream ``key`` (Box-Muller)."""
    u1 = _uniform(key, 2 * n)
    u2 = _uniform(key, 2 * n + 1)
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(_TWO_PI * u2)


@dataclass(frozen=True)
class EkfState:
    """The estimator error of one vehicle, as dimensionless random draws (see module doc)."""

    seed: int
    """``--seed`` of the process."""
    sysid: int
    """The vehicle's system id."""
    boot: int
    """Boots since start (PREFLIGHT_REBOOT_SHUTDOWN starts a new estimator, a new offset)."""
    key: int
    """Hash of (seed, sysid, boot): the stream every draw comes from."""
    t0_s: float
    """Model time of this boot [s]; the knots count from here."""
    ofs_unit: Vec3
    """Boot offset draws: (u in [0, 1) for the horizontal magnitude, cos, sin of its direction)."""
    ofs_z_unit: float
    """Boot offset draw for the vertical part, in [-1, 1)."""
    hdg_sign: float = 1.0
    """Sign of the heading error's offset, drawn at boot (+1 or -1)."""
    knot: int = 0
    """Index k of the knot at or before the current time."""
    x0: Vec3 = (0.0, 0.0, 0.0)
    """Unit drift x[k]."""
    x1: Vec3 = (0.0, 0.0, 0.0)
    """Unit drift x[k+1]."""
    x1_for_tau_s: float = math.nan
    """MOCK_EKF_DRIFT_T with which x1 was drawn (a PARAM_SET redraws it)."""
    y0: Vec3 = (0.0, 0.0, 0.0)
    """Unit velocity-error drift y[k]."""
    y1: Vec3 = (0.0, 0.0, 0.0)
    """Unit velocity-error drift y[k+1]."""
    y1_for_tau_s: float = math.nan
    """MOCK_EKF_VEL_DRT with which y1 was drawn."""
    h0: float = 0.0
    """Unit heading-error drift h[k]."""
    h1: float = 0.0
    """Unit heading-error drift h[k+1]."""
    h1_for_tau_s: float = math.nan
    """MOCK_EKF_HDG_DRT with which h1 was drawn."""
    z_drift_m: float = 0.0
    """Accumulated ground-contact altitude drift of the estimate [m, down positive]."""
    z_rate_m_s: float = 0.0
    """Current rate of that drift [m/s, down positive]; 0 unless drifting."""
    vel_pos_m: tuple[float, float] = (0.0, 0.0)
    """``c``: the horizontal position error the velocity estimate's error has built up [m, N/E]."""


def boot(seed: int, sysid: int, boot_count: int = 0, t0_s: float = 0.0) -> EkfState:
    """The estimator of a vehicle that has just booted (at model time ``t0_s``)."""
    key = _key(0x4D4F434B, seed, sysid, boot_count)
    angle = _TWO_PI * _uniform(key, 1)
    return EkfState(
        seed=seed,
        sysid=sysid,
        boot=boot_count,
        key=key,
        t0_s=t0_s,
        ofs_unit=(_uniform(key, 0), math.cos(angle), math.sin(angle)),
        ofs_z_unit=2.0 * _uniform(key, 2) - 1.0,
        hdg_sign=1.0 if _uniform(key, 3) < 0.5 else -1.0,
    )


def _evolve(ekf: EkfState, **changes: object) -> EkfState:
    """``dataclasses.replace(ekf, **changes)`` without its field-by-field __init__, which was a
    quarter of a physics tick (every tick replaces ``vel_pos_m``); ``changes`` name fields."""
    new = object.__new__(EkfState)
    new.__dict__.update(ekf.__dict__)
    new.__dict__.update(changes)
    return new


def reboot(ekf: EkfState, t_s: float) -> EkfState:
    """A fresh estimator after a reboot at model time ``t_s``: the next boot's offset and drift."""
    return boot(ekf.seed, ekf.sysid, ekf.boot + 1, t_s)


def _next_knot(ekf: EkfState, k: int, x: Vec3, tau_s: float, stream: int = 0) -> Vec3:
    """x[k+1] from x[k] (``stream`` 0: the position drift x, 1: the velocity error y)."""
    phi = math.exp(-KNOT_S / tau_s) if tau_s > 1e-3 else 0.0
    q = math.sqrt(max(0.0, 1.0 - phi * phi))
    base = 1000 + 3 * (k + 1) + (1 << 40) * stream
    out = []
    for i in range(3):
        v = phi * x[i] + q * _normal(ekf.key, base + i)
        out.append(DRIFT_CLIP if v > DRIFT_CLIP else -DRIFT_CLIP if v < -DRIFT_CLIP else v)
    return (out[0], out[1], out[2])


def advance(ekf: EkfState, t_s: float, dt_s: float, ground_drift: bool,
            params: Mapping[str, float]) -> EkfState:
    """The estimator at time ``t_s``, ``dt_s`` after the previous call.

    Args:
        ekf: the state at ``t_s - dt_s``.
        t_s: model time [s] (seconds since the process started the vehicle).
        dt_s: the step [s], >= 0.
        ground_drift: the estimate sinks at MOCK_EKF_Z_DRIFT during this step (armed, truly on
            the ground, landing not yet detected).
        params: MOCK_EKF_DRIFT_T, MOCK_EKF_Z_DRIFT.

    Returns:
        ``ekf`` itself when nothing changed (the common case), else a new state.
    """
    tau_s, vtau_s = params["MOCK_EKF_DRIFT_T"], params["MOCK_EKF_VEL_DRT"]
    htau_s = params["MOCK_EKF_HDG_DRT"]
    rate = params["MOCK_EKF_Z_DRIFT"] if ground_drift else 0.0
    k = int((t_s - ekf.t0_s) // KNOT_S)
    if (k == ekf.knot and rate == 0.0 and ekf.z_rate_m_s == 0.0 and tau_s == ekf.x1_for_tau_s
            and vtau_s == ekf.y1_for_tau_s and htau_s == ekf.h1_for_tau_s):
        return ekf
    knot, x0, x1, y0, y1, h0, h1 = ekf.knot, ekf.x0, ekf.x1, ekf.y0, ekf.y1, ekf.h0, ekf.h1
    if tau_s != ekf.x1_for_tau_s:
        x1 = _next_knot(ekf, knot, x0, tau_s)
    if vtau_s != ekf.y1_for_tau_s:
        y1 = _next_knot(ekf, knot, y0, vtau_s, 1)
    if htau_s != ekf.h1_for_tau_s:
        h1 = _next_knot(ekf, knot, (h0, 0.0, 0.0), htau_s, 2)[0]
    while knot < k:
        knot += 1
        x0, y0, h0 = x1, y1, h1
        x1 = _next_knot(ekf, knot, x0, tau_s)
        y1 = _next_knot(ekf, knot, y0, vtau_s, 1)
        h1 = _next_knot(ekf, knot, (h0, 0.0, 0.0), htau_s, 2)[0]
    return _evolve(ekf, knot=knot, x0=x0, x1=x1, x1_for_tau_s=tau_s, y0=y0, y1=y1,
                   y1_for_tau_s=vtau_s, h0=h0, h1=h1, h1_for_tau_s=htau_s,
                   z_drift_m=ekf.z_drift_m + rate * dt_s, z_rate_m_s=rate)


def integrate_velocity_error(ekf: EkfState, vel_err_m_s: Vec3, dt_s: float,
                             params: Mapping[str, float]) -> EkfState:
    """``c`` after ``dt_s`` with the velocity estimate off by ``vel_err_m_s`` throughout:
    ``c' = G e - c / T`` solved exactly for a constant ``e`` (module docstring)."""
    tau_s, gain = params["MOCK_EKF_VPOS_T"], params["MOCK_EKF_VPOS_G"]
    if tau_s <= 0.0 or gain == 0.0 or dt_s <= 0.0:
        return ekf if ekf.vel_pos_m == (0.0, 0.0) or tau_s > 0.0 else _evolve(ekf, vel_pos_m=(0.0, 0.0))
    decay = math.exp(-dt_s / tau_s)
    pull = gain * tau_s * (1.0 - decay)
    cn, ce = ekf.vel_pos_m
    return _evolve(ekf, vel_pos_m=(cn * decay + pull * vel_err_m_s[0], ce * decay + pull * vel_err_m_s[1]))


def errors(ekf: EkfState, t_s: float, params: Mapping[str, float], in_air_s: float = 0.0,
           vel_ned_m_s: Vec3 = (0.0, 0.0, 0.0)) -> tuple[Vec3, Vec3]:
    """The slow part of the estimate's error at ``t_s``: (position [m], velocity [m/s]), NED.

    ``ekf`` must have been advanced to ``t_s``; white noise is not included. ``in_air_s``:
    seconds since liftoff (0 on the ground), over which the in-flight errors ``psi`` and ``y``
    grow in; ``vel_ned_m_s``: the true velocity, which the heading error turns.
    """
    u, c, s = ekf.ofs_unit
    lo, hi = params["MOCK_EKF_OFS_MIN"], params["MOCK_EKF_OFS_MAX"]
    mag = lo + u * (hi - lo) if hi > lo else lo
    sigma = params["MOCK_EKF_DRIFT"]
    f = (t_s - ekf.t0_s) / KNOT_S - ekf.knot
    f = 0.0 if f < 0.0 else 1.0 if f > 1.0 else f
    x0, x1 = ekf.x0, ekf.x1
    cn, ce = ekf.vel_pos_m
    pos = (
        mag * c + sigma * (x0[0] + f * (x1[0] - x0[0])) + cn,
        mag * s + sigma * (x0[1] + f * (x1[1] - x0[1])) + ce,
        ekf.ofs_z_unit * params["MOCK_EKF_OFS_Z"] + sigma * (x0[2] + f * (x1[2] - x0[2])) + ekf.z_drift_m,
    )
    y0, y1 = ekf.y0, ekf.y1
    grow = in_air_s / VEL_ERROR_GROWS_S
    grow = 0.0 if grow < 0.0 else 1.0 if grow > 1.0 else grow
    sv, svz = grow * params["MOCK_EKF_VEL_DR"], grow * params["MOCK_EKF_VEL_DRZ"]
    psi = grow * math.radians(ekf.hdg_sign * params["MOCK_EKF_HDG_OFS"]
                              + params["MOCK_EKF_HDG_DR"] * (ekf.h0 + f * (ekf.h1 - ekf.h0)))
    vn, ve = vel_ned_m_s[0], vel_ned_m_s[1]
    cos_1, sin = math.cos(psi) - 1.0, math.sin(psi)
    vel = (cos_1 * vn - sin * ve + sv * (y0[0] + f * (y1[0] - y0[0])),
           sin * vn + cos_1 * ve + sv * (y0[1] + f * (y1[1] - y0[1])),
           svz * (y0[2] + f * (y1[2] - y0[2])) + ekf.z_rate_m_s)
    return pos, vel


def noise_rng(seed: int, sysid: int) -> random.Random:
    """The white-noise generator of one vehicle (its own stream: other vehicles do not matter)."""
    return random.Random(_key(0x4E4F4953, seed, sysid))


def telemetry_noise(rng: random.Random, params: Mapping[str, float]) -> tuple[Vec3, Vec3]:
    """White noise of one telemetry instant: (position [m], velocity [m/s]), NED."""
    sp, sv = params["MOCK_EKF_POS_NSE"], params["MOCK_EKF_VEL_NSE"]
    u = rng.random
    # Box-Muller, two normals per pair of uniforms (random.gauss costs three times as much)
    out = []
    for _ in range(3):
        r = math.sqrt(-2.0 * math.log(1.0 - u()))
        a = _TWO_PI * u()
        out.append(r * math.cos(a))
        out.append(r * math.sin(a))
    n0, n1, n2, n3, n4, n5 = out
    return (n0 * sp, n1 * sp, n2 * sp), (n3 * sv, n4 * sv, n5 * sv)
