"""One agent's formation step as a pure function: what it knows in, its command out.

The agent (``swarmlink/agent_machine.py``) gathers its inputs (its own position and heading from
the vehicle, its neighbours' and the nearby vehicles' states from the bus, its blend c_i) and calls
``formation_step``; that is the law of Zhao & Sun's paper (docs/control-law.md) for one agent, with
no I/O and no clock: ``control/tasks.py`` on the agent's own star of edges (index 0 is itself) for
f_i (eq. 2-4 and the tasks of Section III), and ``control/law.py`` for h_i, sat and the approach
cap (eqs. 5-8; eqs. 9-10 for unicycles). The simulator calls the same two modules on the whole
swarm at once.

``vehicle_spheres`` turns the other vehicles an agent knows of into the spheres it avoids
(``avoidance.agent_radius``), each carried forward to now by its velocity over its age.

``hold_step`` is what an agent flies while it waits (its neighbours stale, or the swarm not yet
at the start): the same law on the flow of a position hold, so the guard, the approach cap and
its push-back stay on. A zero-velocity hover is not a hold on a real vehicle: PX4 flies its
velocity *estimate* to zero, and on PX4 SITL that estimate was 0.3-0.4 m/s off for seconds, so
a vehicle hovering on stale neighbours truly lost 0.9 m of clearance in 3.3 s and went 0.32 m
into an obstacle (docs/swarm-bus.md#the-swarm-bus-under-loss).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .control.law import Command, LawParams, compute_command
from .control.obstacles import SphereSet, agent_spheres, concat_spheres, slice_at_altitude
from .control.tasks import EdgeTerms, formation_gradient, prepare_edges

__all__ = ["FormationStep", "Star", "formation_step", "hold_gain_per_s", "hold_step", "landing_spot",
           "local_share", "vehicle_spheres"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Star:
    """An agent's own star of the formation graph: itself (index 0) and its neighbours."""

    neighbours: tuple[str, ...]
    terms: EdgeTerms
    dim: int
    """2 for planar missions (north, east), else 3."""

    @classmethod
    def of(cls, task: str, neighbours: tuple[str, ...], targets_ned_m: npt.ArrayLike,
           dim: int) -> Star:
        """``targets_ned_m``: (1 + len(neighbours), >= dim) the agent's target, then its
        neighbours' in the order of ``neighbours``."""
        targets = np.asarray(targets_ned_m, dtype=np.float64)[:, :dim]
        edges = np.array([[0, k] for k in range(1, len(neighbours) + 1)], dtype=np.int64).reshape(-1, 2)
        return cls(neighbours, prepare_edges(task, targets, edges), dim)


@dataclass(frozen=True)
class FormationStep:
    """What one step decided."""

    command: Command
    """The law's command for this agent alone (every array's first axis has length 1)."""
    v_share: float
    """This agent's share of V at the positions the step used."""


def _gradient(star: Star, own_pos_ned_m: FloatArray, neighbour_pos_ned_m: FloatArray,
              gain: float) -> tuple[FloatArray, float]:
    local = np.concatenate([own_pos_ned_m.reshape(1, 3), neighbour_pos_ned_m.reshape(-1, 3)])
    flow, share = formation_gradient(star.terms, local[:, : star.dim], gain)
    flow3 = np.zeros((1, 3))
    flow3[0, : star.dim] = flow[0]
    return flow3, float(share[0])


def local_share(star: Star, own_pos_ned_m: FloatArray, neighbour_pos_ned_m: FloatArray,
                gain: float) -> float:
    """This agent's share of V (half of each of its edges' V_k) at these positions."""
    return _gradient(star, own_pos_ned_m, neighbour_pos_ned_m, gain)[1]


def formation_step(
    star: Star,
    own_pos_ned_m: FloatArray,
    yaw_rad: float,
    neighbour_pos_ned_m: FloatArray,
    spheres: SphereSet,
    params: LawParams,
    gain: float,
    blend: FloatArray,
    held_s: float,
    motion_ned_m_s: FloatArray | None = None,
    commanded_ned_m_s: FloatArray | None = None,
) -> FormationStep:
    """The command for one agent from what it knows now.

    Args:
        star: the agent's star (``Star.of``).
        own_pos_ned_m: (3,) [m; NED] where the agent is.
        yaw_rad: its heading [rad from north]; NaN (unknown) counts as north.
        neighbour_pos_ned_m: (len(star.neighbours), 3) [m; NED] its neighbours' positions, in
            the order of ``star.neighbours``.
        spheres: what it avoids, every row tied to agent 0 (``vehicle_spheres``).
        params: the law's constants (``control.params.law_params``).
        gain: k > 0 of the flow.
        blend: (1,) c_i after the previous step (``law.initial_blend(1)`` at first).
        held_s: > 0 how long the previous command was held (drives c_i, eq. 6).
        motion_ned_m_s: (3,) [m/s; NED] how the vehicle actually moves (``control/motion.py``),
            for the approach cap's push-back; None: as commanded.
        commanded_ned_m_s: (3,) [m/s; NED] the law's last command to it (before any setpoint
            correction), beside ``motion_ned_m_s``: a vehicle drifting inward faster than
            that is pushed out even against its flow (``control/law.py``, push-back).
    """
    flow3, share = _gradient(star, own_pos_ned_m, neighbour_pos_ned_m, gain)
    yaw = yaw_rad if math.isfinite(yaw_rad) else 0.0
    command = compute_command(
        flow3, own_pos_ned_m[None, :], np.array([yaw]), blend, spheres, params, held_s,
        vel_actual_ned=None if motion_ned_m_s is None else motion_ned_m_s[None, :],
        vel_commanded_ned=None if commanded_ned_m_s is None else commanded_ned_m_s[None, :])
    return FormationStep(command, share)


#: Gain [1/s] of the position hold on a vehicle that follows its setpoint at once (tau = 0).
IDEAL_HOLD_GAIN_PER_S = 1.0


#: k (tau + dt) of the position hold on a lagging vehicle: a first-order lag tau under a
#: proportional position loop k has damping ratio 1 / (2 sqrt(k tau)), 0.7 here (4 would be
#: critical damping, the approach cap's horizon in law.py, but holds a 0.3 m/s drift only
#: 0.8 m away).
HOLD_LAG_PRODUCT = 0.5


def hold_gain_per_s(params: LawParams) -> float:
    """The position hold's gain: ``HOLD_LAG_PRODUCT / (tau + dt)`` on a vehicle that lags its
    setpoint by ``response_time_s`` (0.77 /s for PX4's 0.6 s at 20 Hz: a 0.3 m/s drift is held
    0.4 m away), else ``IDEAL_HOLD_GAIN_PER_S``."""
    if params.response_time_s <= 0.0:
        return IDEAL_HOLD_GAIN_PER_S
    return HOLD_LAG_PRODUCT / (params.response_time_s + params.period_s)


def hold_step(
    own_pos_ned_m: FloatArray,
    hold_pos_ned_m: FloatArray,
    yaw_rad: float,
    spheres: SphereSet,
    params: LawParams,
    blend: FloatArray,
    held_s: float,
    motion_ned_m_s: FloatArray | None = None,
    commanded_ned_m_s: FloatArray | None = None,
) -> Command:
    """The command that holds an agent at ``hold_pos_ned_m`` (module docstring).

    The flow is the gradient of V_hold = k |p - p_hold|^2 / 2, k = ``hold_gain_per_s``, so the
    law's guarantees hold for it as for a formation's: h_i bends around a sphere ahead, no
    velocity points into a sphere the agent is within the margin of, and the approach cap
    pushes back against a drift toward one. Planar missions hold their plane (the law's
    altitude hold), not ``hold_pos_ned_m``'s down. Arguments as ``formation_step``'s.
    """
    flow = hold_gain_per_s(params) * (np.asarray(hold_pos_ned_m, dtype=np.float64) - own_pos_ned_m)
    yaw = yaw_rad if math.isfinite(yaw_rad) else 0.0
    return compute_command(
        flow[None, :], own_pos_ned_m[None, :], np.array([yaw]), blend, spheres, params, held_s,
        vel_actual_ned=None if motion_ned_m_s is None else motion_ned_m_s[None, :],
        vel_commanded_ned=None if commanded_ned_m_s is None else commanded_ned_m_s[None, :])


def landing_clearance_m(agent_radius_m: float, position_error_m: float,
                        spot_tolerance_m: float) -> float:
    """The least distance across the ground two landing spots keep [m].

    AUTO.LAND holds each vehicle's *estimated* position on the way down, so two vehicles that
    start it this far apart by their estimates stay more than ``agent_radius_m`` apart in truth
    while each estimate is within ``position_error_m`` of the truth across the ground (the same
    premise the guard's promise rests on in formation flight), even when each stopped up to
    ``spot_tolerance_m`` short of its spot.
    """
    return agent_radius_m + 2.0 * (position_error_m + spot_tolerance_m)


def landing_spot(
    own_pos_ned_m: FloatArray,
    own_id: str,
    others_pos_ned_m: FloatArray,
    others_ids: tuple[str, ...],
    clearance_m: float,
) -> FloatArray | None:
    """Where to go down so that no other vehicle lands on the same spot, or None (here is fine).

    AUTO.LAND descends straight down, so two vehicles closer than ``clearance_m`` across the
    ground (one above another in a 3-D formation) would meet there. Each such pair is pushed
    apart across the ground by half of what it lacks, away from each other; every agent works
    this out from the same positions, so the two halves add up. Vehicles exactly above one
    another part along north, the lower id going north. Height is kept.

    Args:
        own_pos_ned_m: (3,) [m; NED] this vehicle; others_pos_ned_m: (k, 3) the others'.
        clearance_m: > 0, the least distance across the ground two landing spots may have.
    """
    if not len(others_pos_ned_m):
        return None
    offset = own_pos_ned_m[None, :2] - np.asarray(others_pos_ned_m, dtype=np.float64)[:, :2]
    apart = np.sqrt(np.einsum("ij,ij->i", offset, offset))
    short = (apart < clearance_m).nonzero()[0]
    if not short.size:
        return None
    shift = np.zeros(2)
    for k in short.tolist():
        if apart[k] > 1e-3:
            away = offset[k] / apart[k]
        else:
            away = np.array([1.0, 0.0]) if own_id < others_ids[k] else np.array([-1.0, 0.0])
        shift += 0.5 * (clearance_m - apart[k]) * away
    spot = np.array(own_pos_ned_m, dtype=np.float64)
    spot[:2] += shift
    return spot


def vehicle_spheres(
    obstacles: SphereSet,
    own_pos_ned_m: FloatArray,
    others_pos_ned_m: FloatArray,
    others_vel_ned_m_s: FloatArray,
    ages_s: FloatArray,
    *,
    sphere_radius_m: float,
    keep_out_m: float,
    reach_m: float,
    planar: bool,
) -> SphereSet:
    """The obstacles, and a sphere about every other vehicle within ``reach_m``.

    Args:
        obstacles: the mission's obstacles as spheres of agent 0 (``obstacle_spheres(1, ...)``).
        others_pos_ned_m, others_vel_ned_m_s: (k, 3) the other vehicles' last known states.
        ages_s: (k,) how old each state is [s]: each is carried forward by its velocity
            (a digest may be half a second old).
        sphere_radius_m: avoidance radius about another vehicle (agent_radius + margin);
            0: vehicles are not avoided.
        keep_out_m: the true radius the approach cap protects (agent_radius).
        reach_m: farther than this a sphere cannot matter this step (``control.params.agent_reach_m``).
        planar: slice every sphere at the agent's altitude (planar missions).
    """
    # Planar: the obstacles are sliced at the agent's altitude; the other vehicles' spheres are
    # already centred there (vertical cylinders), which slicing would leave as they are.
    spheres = slice_at_altitude(obstacles, own_pos_ned_m[None, :]) if planar else obstacles
    if sphere_radius_m > 0 and len(others_pos_ned_m):
        other_pos = others_pos_ned_m + others_vel_ned_m_s * ages_s[:, None]
        offset = other_pos - own_pos_ned_m
        near = (np.einsum("ij,ij->i", offset, offset) < reach_m ** 2).nonzero()[0]
        if near.size:
            spheres = concat_spheres(spheres, agent_spheres(
                np.zeros(near.size, np.int64), other_pos, near, sphere_radius_m,
                keep_out_m=keep_out_m, query_down_m=own_pos_ned_m[None, 2] if planar else None))
    return spheres
