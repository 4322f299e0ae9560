r"""The control law: saturated projected gradient with obstacle bearing blending, and unicycles.

Owns the map from an agent's gradient flow f_i (``tasks.py``) to the velocity it flies:

Single integrator (paper eqs. 2, 4, 5, 6)::

    p_i' = h_i sat(h_i^T f_i),      sat(x) = min(x, nu_max)   (x >= 0 by construction)
    h_i  = f_i / |f_i|                                   nothing ahead
    h_i  = normalize(c_i f_i/|f_i| + (1 - c_i) h^d_i)    a sphere ahead; h^d_i its rim bearing
    c_i' = -k c_i while a sphere is ahead,  c_i' = k (1 - c_i) otherwise    (k = blend_rate)

so c_i = exp(-k (t - t_o)) after the trigger time t_o, and p_i' = f_i whenever |f_i| <= nu_max
with nothing ahead, p_i' = 0 when f_i = 0. Theorem 1 holds: kappa_i = sat(h^T f)/(h^T f) is in
(nu_max/gamma, 1] (Theorem 2) and angle(h_i, f_i) < angle(h^d_i, f_i) < 90 deg (obstacles.py),
hence V' = -sum_i kappa_i |f_i|^2 cos^2(phi_i) <= 0 (eq. 3).

Hard guard (beyond the paper): an agent already inside an inflated sphere (within the margin)
sets c_i = 0 at once for the sphere it avoids, and for *every* sphere it is inside the inward
component of its velocity is removed (the velocity is zeroed if the projections conflict or if
they would turn it against f_i). Inside the margin no vehicle then moves toward any centre, so
the distance to a fixed obstacle never shrinks, and neither does the distance between two
vehicles inside each other's spheres (d/dt |p_i - p_j|^2 = 2 (p_i - p_j)^T (v_i - v_j) >= 0, also
exactly over a sampled step). With margin > nu_max / rate_hz no sampled step from outside can
reach a true sphere. Every velocity still has f_i^T p_i' >= 0, so V' <= 0 is kept.

Approach cap (beyond the paper: vehicles that lag). A real multicopter follows a velocity
setpoint like a first-order lag of time constant tau (PX4: about 0.6 s, docs/px4.md "How PX4
follows a velocity setpoint") and knows its position only to within an error e. The
law alone lets a vehicle arrive at the inflated surface at full speed; PX4 then carries it
about nu_max tau further, past the margin. So every velocity is also scaled by a factor
s_i in [0, 1] chosen so that, for every sphere within reach, the speed toward its centre is at
most the room left over the time it takes to shed it::

    u_hat^T p_i' <= room / (4 (tau + dt)),   room = |c - p_i| - r_true - e        (a fixed sphere)
                                             room = (|c - p_i| - r_true - 2 e) / 2  (a vehicle)

Why 4 tau: a first-order lag tau v' = v_cmd - v closing a distance d with v_cmd = d / T obeys
tau d'' + d' + d / T = 0, which is critically damped at T = 4 tau: d then decays to zero
without ever crossing it, from any state on the cap (d' = -d / T). The control period dt is
added to the lag because the command is held that long. Two vehicles approaching each other
each take half the room and each may be off by e. The error need not be the same in every
direction (GNSS and barometers err more in height than across the ground): with estimates
within the ellipsoid diag(e_h, e_h, e_v) of the truth, e above is the ellipsoid's support
function along u_hat, e(u) = sqrt(e_h^2 (u_n^2 + u_e^2) + e_v^2 u_d^2), and the truth keeps
what the cap keeps: |c - p_true| >= u_hat^T (c - p_true) = |c - p| + u_hat^T (p - p_true)
>= |c - p| - e(u_hat) (Cauchy-Schwarz, then the support function's definition). Scaling by s_i >= 0 keeps the direction h_i,
so f_i^T p_i' >= 0 and V' <= 0 hold as before (s_i is one more admissible kappa_i factor;
s_i = 0 only stops the agent, V' = 0 for it). tau = 0 (an ideal integrator) turns the cap off.
The room also loses tau times the vehicle's present inward speed (what it will still cover
before it responds), and the bound is applied by projection: each violated sphere's inward
component is cut to the bound (several passes over the most violated one per agent).

Push-back (beyond the paper). A lagging vehicle, or one that flies its setpoint turned (PX4's
heading error), may move inward faster than the bound while its command does not: the bound
on the command is then lowered by that surplus (TRACKING_PUSHBACK times it), which can make it
negative, i.e. outward. The vehicle's motion comes from its positions (``motion.py``), not
its reported velocity. On an ideal integrator the motion is the last command, which met the
bound, so the push-back is zero up to the bound's change over one period. V' <= 0 still
holds: whatever the projections give is kept only if f_i^T p_i' > 0, else the agent stops;
where the projections leave a bound broken, the velocity is scaled by a factor in [0, 1]
that meets them all (the sign of f_i^T p_i' is kept), and the final rescale to nu_max is a
factor in (0, 1]. One exception puts the clearance before V: a vehicle that moves toward a
sphere faster than allowed *and* faster than it was last told to (by more than
TRACKING_TOLERANCE_M_S; the caller passes the last command) does not follow its setpoint, and
telling it to stop does not stop it (PX4 SITL: two vehicles pressed together by consensus,
told to stop, kept closing at 0.5 m/s for 3 s on velocity estimates off by as much). Its
projected velocity, outward against its flow if need be, then stands. On a vehicle that flies
its command (the simulator's, whose motion is the last command) this never happens, so
V' <= 0 holds there as proved above. Such a vehicle left over several outward bounds after the
passes (pushed out of the notch between two neighbours, where alternating projections converge
slowly) takes the velocity nearest its own that meets them all (``_nearest_within``), and stops
only where none does (bounds from opposite sides).

Unicycle (paper eqs. 8-11, plus the saturation the paper leaves open)::

    h_i = (cos th_i, sin th_i),  h_i^perp = (-sin th_i, cos th_i)      north/east
    v_i = sat_v(h_i^T f_i)       in [-nu_max, nu_max]
    w_i = sat_w(h_i^perp^T f_i)  in [-w_max, w_max]

Why this converges (Theorem 3 with saturation). The closed loop p_i' = h_i v_i,
h_i' = h_i^perp w_i is autonomous (v, w depend on the state only), and
V' = -sum_i (h_i^T f_i) sat_v(h_i^T f_i) <= 0 because sat_v is odd, monotone and
x sat_v(x) >= 0 with equality iff x = 0. Level sets of V are compact and invariant, so by
LaSalle's invariance principle trajectories approach the largest invariant set in
E = {V' = 0} = {h_i^T f_i = 0 for all i}. Suppose a trajectory stays in E with f_i != 0 for some
i. Then h_i is perpendicular to f_i, so |h_i^perp^T f_i| = |f_i| > 0 and
w_i = sat_w(h_i^perp^T f_i) != 0: the heading turns, and h_i^T f_i becomes nonzero an instant
later (its derivative is w_i h_i^perp^T f_i = sat_w(x) x > 0 with x = h_i^perp^T f_i, while
p_i' = 0 keeps f_i fixed to first order). So the trajectory leaves E, a contradiction: the
invariant set has f_i = 0 for all i, which is e = 0 by Assumption 1(c). Saturating w does not
break the argument because only the sign of w matters there; saturating v does not because
only x sat_v(x) >= 0 (with equality iff x = 0) matters for V'.

Vertical motion of a unicycle is a saturated single integrator of the vertical flow; the total
speed of every kind of vehicle is capped at nu_max by scaling the horizontal part (a factor in
(0, 1], i.e. another admissible kappa_i).

Planar missions: the flow is horizontal (the task is evaluated on north/east) and the vertical
channel holds the formation's altitude: v_down = clip(k_alt (d_plane - d_i), +-nu_max).

Obstacles for unicycles (beyond the paper): the heading is steered toward the blended h_i
(w_i = sat_w(h_i^perp^T |f_i| h_i)) and forward motion is withheld (v_i = 0) while the way the
vehicle would move points into a sphere ahead. Each term of V' is then still
-(h_i^T f_i) v_i <= 0, and no sampled step heads into a sphere.

Rules: pure numpy, no I/O, no clock, no logging.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .obstacles import RimHits, SphereSet, rim_hits, sphere_offsets

__all__ = [
    "ALTITUDE_HOLD_GAIN_PER_S",
    "APPROACH_DAMPING",
    "TRACKING_PUSHBACK",
    "TRACKING_TOLERANCE_M_S",
    "approach_reach_m",
    "approach_speed_cap",
    "largest_position_error_m",
    "position_error_toward_m",
    "LawParams",
    "Command",
    "compute_command",
    "initial_blend",
]

FloatArray = npt.NDArray[np.float64]
Offsets = tuple[FloatArray, FloatArray]
"""Per sphere row, u = centre - p_i and |u| (``obstacles.sphere_offsets``)."""
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

ALTITUDE_HOLD_GAIN_PER_S = 1.0
"""Proportional gain [1/s] of the planar altitude hold (vertical error in m -> m/s)."""

APPROACH_DAMPING = 4.0
"""T = APPROACH_DAMPING * (tau + dt) in the approach cap: 4 is critical damping of a first-order
lag (the module docstring)."""

_UNICYCLE_AIM_WIDE = 1.15
_CAP_SHAVE = 1.0 - 1e-12
_EPS = 1e-12


@dataclass(frozen=True)
class LawParams:
    """The constants of the law, from the mission."""

    max_speed_m_s: float
    """nu_max > 0: cap on |p_i'| (and on |v_i| for unicycles)."""
    trigger_distance_m: float
    """A sphere closer than this (to its inflated surface) can be ahead."""
    blend_rate_per_s: float
    """k > 0 in c_i = exp(-k (t - t_o))."""
    unicycle: bool = False
    """Fly eqs. 9-10 with heading as state instead of eq. 5."""
    max_yaw_rate_rad_s: float = 1.0
    """Cap on |w_i| for unicycles."""
    plane_down_m: float | None = None
    """Planar missions: the down coordinate every vehicle holds; None for 3-D missions."""
    response_time_s: float = 0.0
    """tau >= 0 of the approach cap: the vehicle's velocity lag; 0 turns the cap off."""
    position_error_m: float = 0.0
    """e_h >= 0 of the approach cap: how far a vehicle's position may be off the truth
    horizontally (north/east)."""
    vertical_position_error_m: float | None = None
    """e_v >= 0: the same for down; None: e_h (one bound in every direction)."""
    period_s: float = 0.05
    """dt > 0: how long each command is held (1 / rate_hz)."""


def approach_speed_cap(room_m: npt.ArrayLike, params: LawParams) -> FloatArray:
    """The fastest a vehicle may close ``room_m`` of room (module docstring: approach cap)."""
    horizon_s = APPROACH_DAMPING * (params.response_time_s + params.period_s)
    return np.maximum(np.asarray(room_m, dtype=np.float64), 0.0) / horizon_s


def largest_position_error_m(params: LawParams) -> float:
    """max(e_h, e_v): the error in the worst direction."""
    vertical = params.vertical_position_error_m
    return params.position_error_m if vertical is None else max(params.position_error_m, vertical)


def position_error_toward_m(u_hat: FloatArray, params: LawParams) -> FloatArray:
    """Per unit vector u (rows of ``u_hat``, NED), the most an estimate within the error
    ellipsoid diag(e_h, e_h, e_v) can overstate a distance measured along u: the ellipsoid's
    support function sqrt(e_h^2 (u_n^2 + u_e^2) + e_v^2 u_d^2) (module docstring: approach cap)."""
    e_h = params.position_error_m
    e_v = e_h if params.vertical_position_error_m is None else params.vertical_position_error_m
    if e_v == e_h:
        return np.full(len(u_hat), e_h)
    down2 = np.square(u_hat[:, 2])
    return np.sqrt(e_h * e_h * (1.0 - down2) + e_v * e_v * down2)


def approach_reach_m(params: LawParams, *, moving: bool) -> float:
    """Distance from a sphere's true surface beyond which the approach cap never binds at
    max_speed (0 when the cap is off): spheres farther than this need not be listed."""
    if params.response_time_s <= 0.0:
        return 0.0
    horizon_s = APPROACH_DAMPING * (params.response_time_s + params.period_s)
    e = largest_position_error_m(params)
    if moving:
        return 2.0 * horizon_s * params.max_speed_m_s + 2.0 * e
    return horizon_s * params.max_speed_m_s + e


@dataclass(frozen=True)
class Command:
    """What the law asks of each agent for the next control period."""

    vel_ned_m_s: FloatArray
    """(n, 3) float64 [m/s; NED] velocity to fly."""
    yaw_rate_rad_s: FloatArray
    """(n,) float64 [rad/s] heading rate w_i (unicycles; zeros otherwise)."""
    forward_speed_m_s: FloatArray
    """(n,) float64 [m/s] v_i along the heading (unicycles; horizontal speed otherwise)."""
    blend: FloatArray
    """(n,) float64 c_i after this period, to pass back next time."""
    avoiding: BoolArray
    """(n,) a sphere is ahead of the agent (its h_i is bent toward a rim)."""


def initial_blend(n_agents: int) -> FloatArray:
    """c_i = 1 for every agent: nothing has been avoided yet."""
    return np.ones(n_agents)


def _clip(x: FloatArray, limit: float) -> FloatArray:
    """x clipped to [-limit, limit] (np.clip's result; two ufuncs instead of its Python layers,
    which matters on the agent's per-step path)."""
    return np.minimum(np.maximum(x, -limit), limit)


def _unit(v: FloatArray) -> tuple[FloatArray, FloatArray]:
    norm = np.sqrt(np.einsum("ij,ij->i", v, v))
    safe = np.where(norm > 0.0, norm, 1.0)
    return v / safe[:, None], norm


def _nearest_ahead(n: int, spheres: SphereSet, hits: RimHits) -> IntArray:
    """Per agent, the row of the nearest sphere ahead (by surface distance), or -1."""
    chosen = np.full(n, -1, dtype=np.int64)
    rows = hits.ahead.nonzero()[0]
    if rows.size == 0:
        return chosen
    agents = spheres.agent[rows]
    surface = hits.surface_distance_m[rows]
    nearest = np.full(n, np.inf)
    np.minimum.at(nearest, agents, surface)
    winners = surface == nearest[agents]
    # Ties (equal distances) go to the lowest row, so the choice never depends on ordering luck.
    first = np.full(n, np.iinfo(np.int64).max)
    np.minimum.at(first, agents[winners], rows[winners])
    has = first != np.iinfo(np.int64).max
    chosen[has] = first[has]
    return chosen


def _blended_direction(
    f_hat: FloatArray,
    pos: FloatArray,
    blend: FloatArray,
    spheres: SphereSet,
    params: LawParams,
    dt_s: float,
    offsets: Offsets | None = None,
) -> tuple[FloatArray, FloatArray, BoolArray, RimHits | None]:
    """h_i of eq. 6 for every agent, the new c_i, which agents have a sphere ahead, the hits."""
    n = len(f_hat)
    decay = math.exp(-params.blend_rate_per_s * dt_s)
    if not len(spheres):
        return f_hat, 1.0 - (1.0 - blend) * decay, np.zeros(n, dtype=bool), None
    hits = rim_hits(pos, f_hat, spheres, params.trigger_distance_m, offsets=offsets)
    chosen = _nearest_ahead(n, spheres, hits)
    ahead = chosen >= 0
    new_blend = np.where(ahead, blend * decay, 1.0 - (1.0 - blend) * decay)
    h = f_hat.copy()
    if ahead.any():
        rows = chosen[ahead]
        c = np.where(hits.inside[rows], 0.0, new_blend[ahead])
        new_blend[ahead] = c
        mixed = c[:, None] * np.compress(ahead, f_hat, axis=0) + (1.0 - c)[:, None] * np.take(
            hits.rim_bearing, rows, axis=0)
        h[ahead] = _unit(mixed)[0]
    return h, new_blend, ahead, hits


_PROJECTION_PASSES = 4

TRACKING_PUSHBACK = 1.0
"""How hard the guard and the cap push back against an inward speed the vehicle has but was
not allowed (a lagging vehicle's): that surplus, times this, is commanded outward."""

TRACKING_TOLERANCE_M_S = 0.1
"""[m/s] A vehicle whose motion toward a sphere exceeds what it was last commanded by more than
this (PX4 SITL's position-motion noise is a few cm/s) is not following its setpoint: its
push-back then stands even against its flow."""


def _toward(vel: FloatArray, agents: IntArray, u_cols: FloatArray) -> FloatArray:
    """Per row, vel[agent] . u_hat with u_hat given by columns (``u_cols``: (3, k), or (2, k)
    when every row is level: north and east only, see ``_room_m``).

    Summed as (n n + d d) + e e, the order in which numpy's einsum("ij,ij->i") adds three
    columns on x86-64 (SSE2 lane pairs), so this gives that einsum's bits at half its cost;
    with any other order it would differ by an ulp's rounding at most. Level rows drop the
    d d term, which is a zero there (finite velocities): the same number, at most the sign of
    a zero result differs, which no comparison or division below can see.
    """
    if len(u_cols) == 2:
        return vel[:, 0].take(agents) * u_cols[0] + vel[:, 1].take(agents) * u_cols[1]
    return ((vel[:, 0].take(agents) * u_cols[0] + vel[:, 2].take(agents) * u_cols[2])
            + vel[:, 1].take(agents) * u_cols[1])


def _room_m(pos: FloatArray, spheres: SphereSet, params: LawParams,
            offsets: Offsets | None = None) -> tuple[FloatArray, FloatArray]:
    """Per sphere row: the unit vector toward its centre, by columns ((3, k): north, east and
    down of every row; (2, k) when every row is level, as in planar flight, whose spheres sit
    at the agent's own altitude), and the room the approach cap leaves."""
    u, dist = sphere_offsets(pos, spheres) if offsets is None else offsets
    u_cols = np.divide(u.T, np.maximum(dist, _EPS), out=np.empty((3, len(dist))))
    e_h = params.position_error_m
    if params.vertical_position_error_m in (None, e_h):
        e: FloatArray | float = e_h  # (position_error_toward_m: the same in every direction)
    else:
        e = position_error_toward_m(u_cols.T, params)
    if not u_cols[2].any():
        u_cols = u_cols[:2]
    clear = dist - spheres.keep_out()
    if spheres.moving is None:
        return u_cols, clear - e
    room = np.where(spheres.moving, 0.5 * (clear - 2.0 * e), clear - e)
    return u_cols, room


def _limit_inward(
    vel: FloatArray, flow: FloatArray, pos: FloatArray, spheres: SphereSet, hits: RimHits | None,
    params: LawParams, *, cap: bool, actual: FloatArray | None = None,
    commanded: FloatArray | None = None, offsets: Offsets | None = None,
) -> FloatArray:
    """The guard (and with ``cap`` the approach cap): bound each speed toward a sphere's centre.

    Inside an inflated sphere the bound is 0 (the hard guard); elsewhere it is the approach
    cap (module docstring), lowered by the push-back (possibly below 0: outward) when
    ``actual`` says the vehicle already moves inward faster. Each pass removes, per agent, the
    excess inward component of its most violated sphere (a projection onto that half-space); an
    agent still violating one after the passes is slowed by the largest factor in [0, 1] that
    meets every bound (it stops where none does: an outward bound it breaks), and one whose
    velocity the projections turned to 90 deg or more from its flow (Theorem 1(b) needs less)
    stops, so f_i^T p_i' >= 0 always.

    Only an agent projected in a pass can break a bound in the next (the others' velocities
    and so their excesses are unchanged), so each pass re-tests only the rows of the agents
    the previous pass moved, and the final scaling reads only the rows of those the last pass
    moved (the agents it can scale): the same result as re-testing every row, for less work.
    """
    k = len(spheres)
    if not k or (hits is None or not hits.inside.any()) and not (cap and params.response_time_s > 0):
        return vel
    allowed = np.full(k, np.inf)
    if hits is not None:
        allowed[hits.inside] = 0.0
    u_cols, room = _room_m(pos, spheres, params, offsets)
    coming = None
    if cap and params.response_time_s > 0.0:
        if actual is not None:
            # What the vehicle's present inward speed will still cover before it responds.
            coming = _toward(actual, spheres.agent, u_cols)
            room = room - params.response_time_s * np.maximum(coming, 0.0)
        allowed = np.minimum(allowed, approach_speed_cap(room, params))
    agents = spheres.agent
    finite = np.isfinite(allowed)
    if not finite.all():  # (with the cap on every row is bounded: nothing to select)
        rows = finite.nonzero()[0]
        if not rows.size:
            return vel
        agents = agents[rows]
        u_cols = u_cols.take(rows, axis=1)
        allowed = allowed[rows]
        if coming is not None:
            coming = coming[rows]
    n = len(vel)
    not_following = None
    if actual is not None:
        # A vehicle already moving inward faster than allowed (it lags its setpoint) is told
        # to move out by as much: it then reaches the allowed speed instead of settling on it.
        if coming is None:
            coming = _toward(actual, agents, u_cols)
        surplus = coming - allowed
        allowed = allowed - TRACKING_PUSHBACK * np.maximum(surplus, 0.0)
        if commanded is not None:
            # One that also moves inward faster than it was told is pushed out even against
            # its flow: told to stop, PX4 SITL kept two vehicles closing at 0.5 m/s for 3 s
            # (their velocity estimates off by as much) from 2.9 to 1.45 m apart.
            drift = coming - _toward(commanded, agents, u_cols)
            drifting = (surplus > 0.0) & (drift > TRACKING_TOLERANCE_M_S)
        else:
            drifting = np.zeros(0, dtype=bool)
        if drifting.any():
            not_following = np.zeros(n, dtype=bool)
            not_following[agents[drifting]] = True
    inward = _toward(vel, agents, u_cols)
    excess = inward - allowed
    if not (excess > 0.0).any():
        return vel  # the usual case: nothing near, or moving away
    out = vel.copy()
    touched = np.zeros(n, dtype=bool)
    live = n  # agents with rows still listed (an upper bound)
    no_row = np.iinfo(np.int64).max
    for _ in range(_PROJECTION_PASSES):
        bad = (excess > 1e-12).nonzero()[0]
        if not bad.size:
            break
        bad_agents = agents[bad]
        bad_excess = excess[bad]
        worst = np.full(n, -np.inf)
        np.maximum.at(worst, bad_agents, bad_excess)
        pick = bad[bad_excess >= worst[bad_agents]]
        # One row per agent (ties: the first), so each agent takes one projection per pass.
        first = np.full(n, no_row)
        np.minimum.at(first, agents[pick], pick)
        moved_now = (first != no_row).nonzero()[0]
        pick = first[moved_now]
        step = excess.take(pick)
        if moved_now.size > 64:
            # (by 1-D columns: cheaper than a fancy update of many rows; level rows leave
            # the down column as it is, as subtracting their zero would)
            for axis in range(len(u_cols)):
                column = out[:, axis]
                column[moved_now] = column.take(moved_now) - step * u_cols[axis].take(pick)
        else:
            out[moved_now, : len(u_cols)] -= (step * u_cols.take(pick, axis=1)).T
        touched[moved_now] = True
        if moved_now.size < 0.75 * live:
            # The agents this pass left alone cannot break a bound again: drop their rows.
            this_pass = np.zeros(n, dtype=bool)
            this_pass[moved_now] = True
            keep = this_pass.take(agents).nonzero()[0]
            agents = agents.take(keep)
            u_cols = u_cols.take(keep, axis=1)
            allowed = allowed.take(keep)
            live = moved_now.size
        inward = _toward(out, agents, u_cols)
        excess = inward - allowed
    moved = touched.nonzero()[0]
    out_m = out.take(moved, axis=0)
    flow_m = flow.take(moved, axis=0)
    power = np.einsum("ij,ij->i", out_m, flow_m)
    size = np.sqrt(np.einsum("ij,ij->i", out_m, out_m) * np.einsum("ij,ij->i", flow_m, flow_m))
    stop = np.zeros(n, dtype=bool)
    stop[moved[(power <= 1e-9 * size) & (size > 0.0)]] = True
    if not_following is not None:
        stop &= ~not_following  # (the clearance before V' <= 0 for a vehicle that drifts)
    # Still over a bound after the passes: alternating projections between two spheres that
    # both bind converge slowly (a vehicle between two neighbours: on PX4 SITL crossing-3d one
    # stopped for two minutes with room to move). Scale the velocity down until every bound
    # holds instead; a factor s in [0, 1] keeps f_i^T p_i' >= 0. A bound over 0 caps s from
    # above; a bound below 0 (a push-back outward) that the velocity meets floors it (less
    # speed would break it), and one it breaks cannot be met by scaling: that agent stops, as
    # does one whose floor is above its cap. (``inward`` is current: ``out`` has not changed
    # since it was taken, and every agent still over a bound has all its rows listed.)
    left = excess > 1e-9
    if not_following is not None and left.any():
        # A vehicle that does not follow its setpoint, left over bounds (pushed out of two
        # spheres at once: the projections alternate), takes the velocity nearest to its own
        # that meets them all, outward against its flow if need be, rather than stopping:
        # stopped, it drifts on.
        for agent in np.unique(agents[left & not_following[agents]]):
            rows = (agents == agent).nonzero()[0]
            dims = len(u_cols)
            out[agent, :dims] = _nearest_within(out[agent, :dims], u_cols[:, rows].T,
                                                allowed[rows])
        inward = _toward(out, agents, u_cols)
        excess = inward - allowed
        left = excess > 1e-9
    if left.any():
        cap_rows = left & (allowed > 0.0)
        floor_rows = ~left & (allowed < 0.0) & (inward < 0.0)
        upper = np.ones(n)
        np.minimum.at(upper, agents[cap_rows], allowed[cap_rows] / inward[cap_rows])
        lower = np.zeros(n)
        np.maximum.at(lower, agents[floor_rows], allowed[floor_rows] / inward[floor_rows])
        scaled = np.zeros(n, dtype=bool)
        scaled[agents[left]] = True
        stop[agents[left & (allowed <= 0.0)]] = True
        stop |= scaled & (upper < lower)
        out[scaled] *= upper[scaled, None]
    out[stop] = 0.0
    # A push-back on top of a full-speed tangential velocity may exceed nu_max: scale it back
    # (a factor in (0, 1], which keeps every sign above).
    speed = np.sqrt(np.einsum("ij,ij->i", out, out))
    over = speed > params.max_speed_m_s * _CAP_SHAVE
    if over.any():
        out[over] *= (params.max_speed_m_s * _CAP_SHAVE / speed[over])[:, None]
    return out


def _nearest_within(v0: FloatArray, normals: FloatArray, bounds: FloatArray) -> FloatArray:
    """The velocity nearest ``v0`` with ``normals @ v <= bounds`` (an active-set solve over one
    agent's few rows); where none is found (opposite bounds that cannot both hold) ``v0``."""
    active = np.zeros(len(bounds), dtype=bool)
    v = v0
    for _ in range(2 * len(bounds) + 1):
        active |= normals @ v - bounds > 1e-12
        a = normals[active]
        multipliers = np.linalg.lstsq(a @ a.T, a @ v0 - bounds[active], rcond=None)[0]
        if (multipliers < 0.0).any():
            active[active.nonzero()[0][multipliers < 0.0]] = False
            continue
        v = v0 - a.T @ multipliers
        if (normals @ v - bounds <= 1e-9).all():
            return v
    return v0


def _approach_scale(vel: FloatArray, pos: FloatArray, spheres: SphereSet,
                    params: LawParams, offsets: Offsets | None = None) -> FloatArray:
    """Per agent, the largest factor in [0, 1] that brings every inward speed within the cap
    (for unicycles, which cannot slide sideways the way a projection would have them)."""
    scale = np.ones(len(vel))
    if params.response_time_s <= 0.0 or not len(spheres):
        return scale
    u_cols, room = _room_m(pos, spheres, params, offsets)
    inward = _toward(vel, spheres.agent, u_cols)
    cap = approach_speed_cap(room, params)
    over = (inward > cap).nonzero()[0]
    if over.size:
        np.minimum.at(scale, spheres.agent[over], cap[over] / inward[over])
    return scale


def _vertical_and_budget(
    horizontal: FloatArray, vertical: FloatArray, max_speed: float
) -> tuple[FloatArray, FloatArray]:
    """Cap the total speed at max_speed: the vertical part first, the horizontal scaled to fit."""
    vz = _clip(vertical, max_speed)
    budget = np.sqrt(np.maximum(max_speed * max_speed - vz * vz, 0.0))
    h_speed = np.sqrt(np.einsum("ij,ij->i", horizontal, horizontal))
    over = h_speed > budget
    if not np.count_nonzero(over):
        return horizontal, vz  # every scale would be 1 (the usual case: skip the arithmetic)
    scale = np.where(over, budget / np.where(h_speed > 0, h_speed, 1.0), 1.0)
    return horizontal * scale[:, None], vz


def compute_command(
    flow_ned: FloatArray,
    pos_ned_m: FloatArray,
    yaw_rad: FloatArray,
    blend: FloatArray,
    spheres: SphereSet,
    params: LawParams,
    dt_s: float,
    vel_actual_ned: FloatArray | None = None,
    *,
    offsets: Offsets | None = None,
    vel_commanded_ned: FloatArray | None = None,
) -> Command:
    """Turn every agent's gradient flow into the velocity (and yaw rate) it should fly.

    Args:
        flow_ned: (n, 3) float64 [m/s; NED] k f_i from ``tasks.formation_gradient`` (the
            vertical component zero in planar missions).
        pos_ned_m: (n, 3) float64 [m; NED] agent positions.
        yaw_rad: (n,) float64 [rad from north] headings (used by unicycles only).
        blend: (n,) float64 c_i from the previous call (``initial_blend`` at start).
        spheres: spheres to avoid, each row tied to one agent (``obstacles.py``).
        params: the law's constants.
        dt_s: > 0 the control period the command will be held for (drives c_i).
        vel_actual_ned: (n, 3) float64 [m/s; NED] how each vehicle is moving now (its
            telemetry; the simulator: the last command). Near a sphere the guard and the
            approach cap push back against the part of it they would not allow (module
            docstring); None takes every vehicle to fly its command exactly.
        offsets: ``obstacles.sphere_offsets(pos_ned_m, spheres)`` when the caller already has
            it (the simulator derives it from its pair list); None computes it here.
        vel_commanded_ned: (n, 3) float64 [m/s; NED] the velocity each vehicle was last told
            to fly, beside ``vel_actual_ned``: one moving toward a sphere faster than that and
            than allowed is pushed out even against its flow (module docstring: push-back).
            None: every vehicle is taken to follow its command (the guarantee of V first).

    Returns:
        the ``Command`` for every agent.
    """
    f = np.asarray(flow_ned, dtype=np.float64)
    pos = np.asarray(pos_ned_m, dtype=np.float64)
    if vel_actual_ned is not None:
        vel_actual_ned = np.asarray(vel_actual_ned, dtype=np.float64)
    n = len(f)
    vmax = params.max_speed_m_s
    planar = params.plane_down_m is not None
    if planar:
        plane_down_m = float(params.plane_down_m)  # type: ignore[arg-type]
        vertical = _clip(ALTITUDE_HOLD_GAIN_PER_S * (plane_down_m - pos[:, 2]), vmax)
        f = f.copy()
        f[:, 2] = 0.0
    zeros = np.zeros(n)
    # Each row's offset from its agent, shared by every per-row test below.
    if offsets is None and len(spheres):
        offsets = sphere_offsets(pos, spheres)

    if not params.unicycle:
        f_hat, f_norm = _unit(f)
        h, new_blend, ahead, hits = _blended_direction(f_hat, pos, blend, spheres, params, dt_s,
                                                       offsets)
        along = np.maximum(np.einsum("ij,ij->i", h, f), 0.0)
        # |h| is 1 only to a few ulps; the cap is shaved by 1e-12 relative so that |p'| <=
        # nu_max holds exactly in floating point, as a user reading the figures expects.
        vel = h * np.minimum(along, vmax * _CAP_SHAVE)[:, None]
        if planar and np.count_nonzero(vertical):
            # (at the plane's altitude the flow is horizontal and already within the budget)
            horizontal, vz = _vertical_and_budget(vel[:, :2], vertical, vmax)
            vel[:, :2] = horizontal  # vel is ours (made above): filled in place, not restacked
            vel[:, 2] = vz
        commanded = (None if vel_commanded_ned is None or vel_actual_ned is None
                     else np.asarray(vel_commanded_ned, dtype=np.float64))
        vel = _limit_inward(vel, f, pos, spheres, hits, params, cap=True, actual=vel_actual_ned,
                            commanded=commanded, offsets=offsets)
        speed = np.sqrt(np.einsum("ij,ij->i", vel[:, :2], vel[:, :2]))
        return Command(vel, zeros, speed, new_blend, ahead)

    # Unicycle: heading is state; the law sees the horizontal flow.
    yaw = np.asarray(yaw_rad, dtype=np.float64)
    cos_y, sin_y = np.cos(yaw), np.sin(yaw)
    heading = np.column_stack([cos_y, sin_y, zeros])
    heading_perp = np.column_stack([-sin_y, cos_y, zeros])
    f_h = f.copy()
    f_h[:, 2] = 0.0
    f_hat, f_norm = _unit(f_h)
    # Aim at the rim of a slightly larger sphere than the one that blocks forward motion, so
    # the heading settles outside the blocking cone instead of creeping toward its edge.
    aim = SphereSet(spheres.agent, spheres.center_ned_m, spheres.radius_m * _UNICYCLE_AIM_WIDE,
                    spheres.keep_out_m, spheres.moving)
    h, new_blend, ahead, _ = _blended_direction(f_hat, pos, blend, aim, params, dt_s, offsets)
    v = _clip(np.einsum("ij,ij->i", heading, f_h), vmax)
    steer = h * f_norm[:, None]  # equals f_h when nothing is ahead
    w = _clip(np.einsum("ij,ij->i", heading_perp, steer), params.max_yaw_rate_rad_s)
    travel_hits = None
    if len(spheres):
        travel = heading * np.sign(v)[:, None]
        travel_hits = rim_hits(pos, travel, spheres, params.trigger_distance_m, offsets=offsets)
        v = np.where(_nearest_ahead(n, spheres, travel_hits) >= 0, 0.0, v)
    vertical_flow = vertical if planar else f[:, 2]
    horizontal, vz = _vertical_and_budget(heading[:, :2] * v[:, None], vertical_flow, vmax)
    vel = np.column_stack([horizontal, vz])
    guarded = _limit_inward(vel, f, pos, spheres, travel_hits, params, cap=False,
                            offsets=offsets)
    # A unicycle cannot slide sideways: if the guard bent its velocity, it stops instead.
    bent = np.any(guarded != vel, axis=1)
    vel[bent] = 0.0
    vel *= _approach_scale(vel, pos, spheres, params, offsets)[:, None]
    v_scaled = np.einsum("ij,ij->i", vel[:, :2], heading[:, :2])
    return Command(vel, w, v_scaled, new_blend, ahead)
