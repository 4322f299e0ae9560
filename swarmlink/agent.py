"""One vehicle's agent: the flight state machine that wires the bus, the vehicle link and the law.

Runs the sequence a vehicle flies, whose phases and transitions are the table in
``swarmlink/phases.py`` (every transition logged and published as the ``phase`` of its state
messages)::

    connect -> wait_healthy -> arm -> takeoff -> offboard -> barrier -> formation
            -> converged (hold_s) -> landing -> landed         (on_converged: land)
                                  -> holding (until stopped) -> landing -> landed

and the reactions to what goes wrong: a stale neighbour (older than ``network.stale_after_s``
or its liveliness token gone) makes the agent hold its vehicle where it is (a position hold
through the law's guard, ``formation_step.hold_step``; the barrier holds the same way) and
report ``degraded`` until the neighbour is fresh again; stale vehicle telemetry makes it stop streaming, so PX4's
offboard-loss failsafe (COM_OBL_RC_ACT, set before arming) takes over; a vehicle that has
left OFFBOARD for good (a failsafe, a ground station, a pilot) ends the flight, failed, landed
from an auto mode and left alone in a pilot's; a stop request
(Ctrl-C, SIGTERM) in any phase sends zero velocity, then lands; a barrier timeout aborts and
lands. The agent never leaves its vehicle in OFFBOARD with a stale stream on purpose.

It computes its command with ``formation_step.py``, a pure function over the same control core
the simulator uses: ``tasks.py`` on its own star of edges (itself and its graph neighbours,
index 0 is itself) and ``law.py`` for itself alone, with the obstacles of the mission as if
sensed and every other vehicle known on the bus as a sphere when ``avoidance.agent_radius`` > 0.

When it steps. ``tick`` runs at the mission's ``rate_hz``: it reads the vehicle, runs the phase,
sends a setpoint and publishes our state. Between ticks, ``react`` steps the law the moment a
graph neighbour's new state arrives, so a neighbour's move reaches our vehicle within a
millisecond instead of up to one period later; it sends a setpoint and nothing else (states are
still published once per tick). ``fly`` has the Zenoh callback that brought the state run the
reaction on its own thread when the loop is idle (``PeerBus.act_on_news``), else the bus sets
``wake`` and the loop reacts, a running tick between its stages. Every setpoint therefore
comes from a fresh control step on the newest data, and in formation flight the stream runs at
up to (1 + neighbours) x ``rate_hz``, which PX4 takes in its stride (it needs > 2 Hz).

What it hears. Its graph neighbours' states at the full rate; everyone else's only as digests
(the same message every few ticks, ``DIGEST_RATE_HZ``): the barrier, the swarm's V and agent
avoidance need no more, and it keeps each agent's load independent of the swarm's size but for
the digests. A non-neighbour counts as fresh for ``other_stale_after_s`` (three digest periods,
at least ``network.stale_after_s``), and for avoidance its position is carried forward by its
velocity over the age of its digest.

Time enters only through the injected ``Clock`` and the ``now_s`` of each ``tick``; the agent
does no I/O of its own besides its two transports and logging.

Where it lives. This module owns no code: it is the agent as one import, and keeps every name
that callers import from ``swarmlink.agent`` working (the CLI, the launcher, tests, bench).
New code may import from here or from the home of a name:

- ``agent_machine.py``: ``Agent``, the flight state machine (tick, reactions, phase
  handlers, the setpoints they send), and its limits ``OFFBOARD_LEFT_S``,
  ``FAILSAFE_AFTER_GAP_S``, ``GROUND_WARNING_M``;
- ``agent_runner.py``: ``run_agent``, ``run_agents`` (threads, the shared session), ``fly``
  (the loop), ``open_vehicle_link``;
- ``agent_options.py``: ``AgentOptions``, ``DEFAULT_ORIGIN``, ``resolve_vehicle_endpoint``,
  ``mission_origin``;
- ``agent_peers.py``: ``graph_neighbours``, ``DIGEST_RATE_HZ`` and the freshness limits;
- ``agent_stats.py``: the counters (``AgentStats``) and the exit line (``Agent.summary``);
- ``phases.py``: ``Phase``, ``AgentTimeouts``, ``CONVERGED_*``, ``landing_allowance_s``;
- ``formation_step.py`` (the pure step) and ``agent_view.py`` (what the agent saw).

It must not define anything, nor be imported by those modules (no cycle). A test that
monkeypatches a name must patch it where it is used (its home module), not here. Every agent
module logs as ``swarmlink.agent`` (``agent_machine.AGENT_LOGGER_NAME``).
"""

from __future__ import annotations

from .agent_machine import FAILSAFE_AFTER_GAP_S, GROUND_WARNING_M, OFFBOARD_LEFT_S, Agent
from .agent_options import DEFAULT_ORIGIN, AgentOptions, mission_origin, resolve_vehicle_endpoint
from .agent_peers import DIGEST_RATE_HZ, graph_neighbours
from .agent_runner import fly, open_vehicle_link, run_agent, run_agents
from .phases import (CONVERGED_CANCEL_AFTER_S, CONVERGED_HYSTERESIS, AgentTimeouts, Phase,
                     landing_allowance_s)

__all__ = [
    "DEFAULT_ORIGIN",
    "Agent",
    "AgentOptions",
    "AgentTimeouts",
    "CONVERGED_CANCEL_AFTER_S",
    "CONVERGED_HYSTERESIS",
    "Phase",
    "mission_origin",
    "fly",
    "graph_neighbours",
    "landing_allowance_s",
    "open_vehicle_link",
    "resolve_vehicle_endpoint",
    "run_agent",
    # Defined or imported here before the split, but not in its __all__ then:
    "run_agents",
    "DIGEST_RATE_HZ",
    "FAILSAFE_AFTER_GAP_S",
    "GROUND_WARNING_M",
    "OFFBOARD_LEFT_S",
]
