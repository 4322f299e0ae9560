"""The agent's flight phases and the table of the transitions between them.

The sequence a vehicle flies (docs/commands.md, swarmlink agent)::

    connect -> wait_healthy -> arm -> takeoff -> offboard -> barrier -> formation
            -> converged (hold_s) -> landing -> landed         (on_converged: land)
                                  -> holding (until stopped) -> landing -> landed
    wait_healthy -> offboard                                   (take-over of an airborne vehicle)
    converged -> formation                                     (V left the band for 0.5 s)

Every phase before ``landing`` may also go to ``landing`` (airborne, or armed on the ground: a
stop or a failure lands it), ``landed`` (stopped on the ground before arming) or ``aborted``
(a failure on the ground). ``landing`` ends ``landed`` or ``aborted`` (its allowance ran out);
those two are final. ``Agent._enter`` refuses any other transition: the table is the machine.

The constants here are the limits the phases decide by; ``swarmlink/agent_machine.py`` runs them.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from types import MappingProxyType
from typing import Mapping

__all__ = [
    "AgentTimeouts",
    "CONVERGED_CANCEL_AFTER_S",
    "CONVERGED_HYSTERESIS",
    "IllegalTransition",
    "LANDING_REST_S",
    "LANDING_REST_SPEED_M_S",
    "LANDING_SETTLE_S",
    "LANDING_STALL_HEIGHT_M",
    "LANDING_SPOT_TIMEOUT_S",
    "LANDING_SPOT_TOLERANCE_M",
    "LANDING_STALL_S",
    "LANDING_STILL_SPEED_M_S",
    "PX4_LAND_SPEED_M_S",
    "Phase",
    "TRANSITIONS",
    "landing_allowance_s",
]


class Phase(str, enum.Enum):
    """The agent's flight phases; the value is what goes on the wire."""

    CONNECT = "connect"
    WAIT_HEALTHY = "wait_healthy"
    ARM = "arm"
    TAKEOFF = "takeoff"
    OFFBOARD = "offboard"
    BARRIER = "barrier"
    FORMATION = "formation"
    CONVERGED = "converged"
    HOLDING = "holding"
    LANDING = "landing"
    LANDED = "landed"
    ABORTED = "aborted"


_WAYS_OUT = frozenset({Phase.LANDING, Phase.LANDED, Phase.ABORTED})

TRANSITIONS: Mapping[Phase, frozenset[Phase]] = MappingProxyType({
    Phase.CONNECT: frozenset({Phase.WAIT_HEALTHY}) | _WAYS_OUT,
    Phase.WAIT_HEALTHY: frozenset({Phase.ARM, Phase.OFFBOARD}) | _WAYS_OUT,
    Phase.ARM: frozenset({Phase.TAKEOFF}) | _WAYS_OUT,
    Phase.TAKEOFF: frozenset({Phase.OFFBOARD}) | _WAYS_OUT,
    Phase.OFFBOARD: frozenset({Phase.BARRIER}) | _WAYS_OUT,
    Phase.BARRIER: frozenset({Phase.FORMATION}) | _WAYS_OUT,
    Phase.FORMATION: frozenset({Phase.CONVERGED}) | _WAYS_OUT,
    Phase.CONVERGED: frozenset({Phase.FORMATION, Phase.HOLDING}) | _WAYS_OUT,
    Phase.HOLDING: _WAYS_OUT,
    Phase.LANDING: frozenset({Phase.LANDED, Phase.ABORTED}),
    Phase.LANDED: frozenset(),
    Phase.ABORTED: frozenset(),
})
"""Each phase's possible next phases."""


class IllegalTransition(RuntimeError):
    """A transition the table does not have: a bug in the agent, never the vehicle's doing."""


#: Once V fell below the tolerance, the hold goes on while V stays below this many times the
#: tolerance (V sums squared errors: 4x is twice the formation error). A real position estimate
#: (PX4's EKF2, and the PX4-like mock's) puts noise of the tolerance's size on V: without a band,
#: one noisy sample restarts the hold, and on PX4 SITL one paper-fig3 run in four never held
#: 2 s (docs/px4.md).
CONVERGED_HYSTERESIS = 4.0

#: ... and V must stay above the band this long [s] to end the hold: one noisy sample (or one
#: late neighbour's state) above it does not. An unknown V (a neighbour stale) ends it at once.
CONVERGED_CANCEL_AFTER_S = 0.5

#: PX4's landing descent speed MPC_LAND_SPEED [m/s] (its default); PX4 descends faster above
#: MPC_LAND_ALT1, so this is the slowest it goes.
PX4_LAND_SPEED_M_S = 0.7

#: A vehicle in AUTO.LAND whose estimate has been within this height [m] of the ground it booted
#: on (or below it) for LANDING_STALL_S, and that PX4 still says is in the air, has stalled:
#: PX4's land detector waits for a vertical speed its estimate never shows (a drifting
#: estimate). PX4 allows a forced disarm then.
LANDING_STALL_HEIGHT_M = 0.3
#: Long enough for PX4's own land detector and COM_DISARM_LAND after a real touchdown: on PX4
#: SITL the estimate reads 0.6-0.7 m *below* the ground at touchdown, so a 5 s wait forced
#: three of four disarms that PX4 would have done itself.
LANDING_STALL_S = 15.0
#: [m/s] A vehicle in AUTO.LAND whose positions have moved up or down slower than this for
#: LANDING_STALL_S is not descending (PX4 descends at PX4_LAND_SPEED_M_S or faster): within the
#: mission's vertical position error of its ground as well (above LANDING_STALL_HEIGHT_M), it is
#: on the ground and stalled. On PX4 SITL one sat on the ground for 40 s with its estimate 1.1 m
#: up and still, and PX4's land detector never fired.
LANDING_STILL_SPEED_M_S = 0.1


#: Before AUTO.LAND a vehicle that another is above or beside (closer across the ground than
#: ``formation_step.landing_clearance_m``, which allows for this tolerance) first flies, in
#: OFFBOARD through the law's guard, to a landing spot apart from it
#: (``formation_step.landing_spot``): within this many metres of it counts as there ...
LANDING_SPOT_TOLERANCE_M = 0.2
#: ... and this long [s] after the landing began it lands wherever it is (a neighbour's guard
#: may hold it off), at rest or not.
LANDING_SPOT_TIMEOUT_S = 10.0
#: Before AUTO.LAND such a vehicle (avoidance on, a single integrator, after a formation) first
#: brakes in OFFBOARD through the guard until at rest: its positions' motion across the ground
#: under this speed [m/s] for LANDING_REST_S [s]. PX4's land mode brakes a moving vehicle on its
#: own trajectory and keeps no distance while it does: on PX4 SITL two vehicles that entered it
#: 2.1 m apart at 0.4-0.5 m/s (still drawn together in the converged hold) slid to 0.58 m,
#: within their 1 m agent_radius (docs/px4.md). Landing spots are chosen from where the
#: vehicles stopped, not from where they were passing ...
LANDING_REST_SPEED_M_S = 0.25
LANDING_REST_S = 0.5
#: ... or, for one the guard keeps pushing about, from where it is after this long [s].
LANDING_SETTLE_S = 3.0


def landing_allowance_s(height_m: float, base_s: float = 20.0) -> float:
    """How long a landing from ``height_m`` above the ground may take: twice the descent at
    PX4's slowest landing speed, plus ``base_s`` (touchdown, the land detector, the disarm)."""
    return base_s + 2.0 * max(height_m, 0.0) / PX4_LAND_SPEED_M_S


@dataclass(frozen=True)
class AgentTimeouts:
    """How long each phase may take before the agent gives up [s]."""

    connect_s: float = 30.0
    healthy_s: float = 30.0
    arm_s: float = 10.0
    takeoff_s: float = 60.0
    offboard_s: float = 10.0
    barrier_s: float = 60.0
    landing_s: float = 20.0
    """The landing allowance on top of the descent's own time (``landing_allowance_s``)."""
    telemetry_stale_s: float = 0.5
    """Vehicle telemetry older than this stops the setpoint stream (PX4's failsafe acts)."""
    takeoff_tolerance_m: float = 0.3
    """How close to the start altitude counts as arrived."""
