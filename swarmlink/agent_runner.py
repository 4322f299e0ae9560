"""Running agents in a process: open the transports, fly the loop, one thread per vehicle.

``run_agent`` opens one vehicle's link (``open_vehicle_link``, the chosen backend) and bus,
builds its ``Agent`` (with its flight log, if asked for) and flies it; ``run_agents`` flies
several from one process, each in a thread of its own, their buses on one shared Zenoh session;
``fly`` is one agent's loop: a tick at ``rate_hz``, a reaction on a neighbour's news, and
``ReactionShedding``, which stops the reactions while the machine is too busy to keep the ticks.

Rules: this is the only agent module that opens transports or files, starts threads or waits
on the clock; it decides nothing about the flight (``agent_machine.Agent`` does) and logs as
``swarmlink.agent`` (``AGENT_LOGGER_NAME``).
"""

from __future__ import annotations

import gc
import logging
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from .agent_machine import AGENT_LOGGER_NAME, Agent
from .agent_options import AgentOptions, mission_origin, resolve_vehicle_endpoint
from .agent_peers import graph_neighbours
from .clock import Clock, RateLoop
from .flight_log import FlightLog
from .mission import Mission
from .transport.vehicle_link import VehicleLink
from .transport.zenoh_bus import PeerBus, SharedSession

if TYPE_CHECKING:  # a plain bus does not load the certificate code
    from .transport.zenoh_security import BusSecurity

__all__ = ["ReactionShedding", "fly", "open_vehicle_link", "run_agent", "run_agents"]

log = logging.getLogger(AGENT_LOGGER_NAME)

SHED_AFTER_LATE_PERIODS = 0.2
"""A tick that wakes this many periods or more after it was due (10 ms at 20 Hz: the CPU was
busy elsewhere) starts shedding reactions."""
SHED_RECOVER_S = 1.0
"""Reactions come back once the ticks have woken on time for this long."""
SHED_LOG_INTERVAL_S = 10.0


class ReactionShedding:
    """Sheds reactions to neighbours' news while this agent's ticks wake late.

    A reaction (``Agent.react``) steps the law again between ticks, so that a neighbour's news
    reaches the setpoint within a millisecond instead of up to a period later: with two graph
    neighbours, about two more steps a period. When the machine has no CPU to spare (a large
    swarm on few cores) those steps are what makes the ticks late, and a late tick is a gap in
    the setpoint stream, which PX4 answers with its offboard-loss failsafe. So when a tick wakes
    ``SHED_AFTER_LATE_PERIODS`` or more late, news no longer wakes the agent
    (``PeerBus.wake_on(())``): each tick still steps on the newest states, a period's latency at
    most. After ``SHED_RECOVER_S`` of ticks on time the reactions come back.
    """

    def __init__(self, agent: Agent, period_s: float) -> None:
        self._agent = agent
        self._late_s = SHED_AFTER_LATE_PERIODS * period_s
        self._recover_ticks = max(1, round(SHED_RECOVER_S / period_s))
        self._on_time = 0
        self._since_s: float | None = None
        self._logged_s = -float("inf")
        self.shedding = False

    def tick_woke(self, due_s: float, now_s: float) -> None:
        """A tick due at ``due_s`` woke at ``now_s``: shed or restore the reactions."""
        stats = self._agent.stats
        if now_s - due_s >= self._late_s:
            self._on_time = 0
            if not self.shedding:
                self.shedding = True
                self._since_s = now_s
                stats.shed_episodes += 1
                self._agent.bus.wake_on(())
                if now_s - self._logged_s >= SHED_LOG_INTERVAL_S:
                    self._logged_s = now_s
                    log.info("agent %s: a tick woke %.0f ms late (the CPU is busy): acting on "
                             "neighbours' news at ticks only, until they wake on time for %g s",
                             self._agent.vehicle_id, (now_s - due_s) * 1e3, SHED_RECOVER_S)
            return
        self._on_time += 1
        if self.shedding and self._on_time >= self._recover_ticks:
            self.stop(now_s)

    def stop(self, now_s: float) -> None:
        """Restore the reactions (also when the agent is done), adding up the time shed."""
        if not self.shedding:
            return
        self.shedding = False
        assert self._since_s is not None
        self._agent.stats.shed_s += now_s - self._since_s
        self._since_s = None
        self._agent.bus.wake_on(self._agent.local.neighbours)


def open_vehicle_link(mission: Mission, options: AgentOptions, clock: Clock) -> VehicleLink:
    """The vehicle link of the chosen backend (both import lazily: mavsdk is heavy)."""
    from .transport.vehicle_link import parse_mavlink_url

    url, sysid = resolve_vehicle_endpoint(mission, options)
    endpoint = parse_mavlink_url(url)
    origin = mission_origin(mission, options)
    offboard_loss = mission.failsafe.offboard_loss
    if options.backend == "mavsdk":
        from .transport.mavsdk_link import MavsdkVehicleLink

        return MavsdkVehicleLink(endpoint, sysid, mission_origin=origin,
                                 clock=clock.monotonic_s, offboard_loss=offboard_loss)
    from .transport.mavlink_link import MavlinkVehicleLink

    return MavlinkVehicleLink(endpoint, sysid, mission_origin=origin, clock=clock.monotonic_s,
                              offboard_loss=offboard_loss, trim_streams=options.trim_streams)


def run_agent(
    mission: Mission,
    options: AgentOptions,
    clock: Clock,
    *,
    stop_requested: Callable[[], str | None],
    shared: SharedSession | None = None,
) -> Agent:
    """Fly one vehicle until it has landed (or failed); returns the finished ``Agent``.

    Args:
        stop_requested: polled every tick; a non-None reason starts the safe stop (zero
            velocity, land). The CLI wires SIGINT and SIGTERM to it.
        shared: the Zenoh session of this process's agents, if they share one; None: a
            session of our own, configured by ``options``.

    Raises:
        VehicleLinkError: the vehicle link could not be opened.
        BusConfigError: the Zenoh configuration is invalid.
    """
    from .transport.zenoh_bus import zenoh_config

    config = None if shared is not None else zenoh_config(
        list(options.zenoh_connect), list(options.zenoh_listen), options.zenoh_config,
        security=options.security)
    with open_vehicle_link(mission, options, clock) as link, \
            PeerBus(mission.name, options.vehicle_id, config=config, shared=shared, clock=clock,
                    peers=mission.ids, watch=graph_neighbours(mission, options.vehicle_id)) as bus:
        agent = Agent(mission, options.vehicle_id, link, bus, clock,
                      origin_alt_m=mission_origin(mission, options)[2], timeouts=options.timeouts)
        agent.land_only = options.land_only
        agent.epoch_s = options.epoch_s if options.epoch_s else None
        if options.flight_log_dir is not None:
            agent.flight_log = FlightLog(
                Path(options.flight_log_dir) / f"flight-{options.vehicle_id}.csv", options.epoch_s)
        try:
            fly(agent, clock, stop_requested=stop_requested)
        finally:
            if agent.flight_log is not None:
                agent.flight_log.close()
        return agent


def run_agents(
    mission: Mission,
    options: Sequence[AgentOptions],
    clock: Clock,
    *,
    stop_requested: Callable[[], str | None],
    group_security: BusSecurity | None = None,
) -> list[Agent | Exception]:
    """Fly several vehicles from this process, each ``run_agent`` in a thread of its own.

    For simulating a large swarm on one machine, where a process per vehicle costs more in
    wake-ups and Zenoh runtimes than the vehicles' own work (in the field each vehicle's
    companion computer runs its own agent). Each agent has its vehicle link, its bus and its
    flight state machine, exactly as it would in a process of its own, and one that cannot
    start leaves the others flying. The buses share one Zenoh session (``SharedSession``), so
    the process is one peer of the swarm rather than one per vehicle, and states between its
    own vehicles never leave it.

    Must be called from the main thread: it waits in short slices, so that signal handlers
    (which only run there) can set ``stop_requested`` for every agent.

    Args:
        group_security: on a secure bus, the shared session's identity: the process group's
            certificate that speaks for exactly these vehicles (``zenoh_security.process_group``).

    Returns:
        In the order of ``options``: each finished ``Agent``, or the exception that kept it
        from flying (its link or bus could not be opened).
    """
    from .transport.zenoh_bus import zenoh_config

    outcomes: list[Agent | Exception | None] = [None] * len(options)
    shared: SharedSession | None = None
    settings = {(o.zenoh_connect, o.zenoh_listen, o.zenoh_config) for o in options}
    if len(options) > 1 and len(settings) == 1:
        connect, listen, config_file = settings.pop()
        try:
            shared = SharedSession(zenoh_config(list(connect), list(listen), config_file,
                                                security=group_security),
                                   swarm=mission.name,
                                   who=f"agents {', '.join(o.vehicle_id for o in options)}")
        except Exception as exc:  # noqa: BLE001 - every vehicle reports it, as one would alone
            log.error("agents: %s: %s", type(exc).__name__, exc)
            return [exc for _ in options]

    def fly_one(k: int) -> None:
        try:
            outcomes[k] = run_agent(mission, options[k], clock, stop_requested=stop_requested,
                                    shared=shared)
        except Exception as exc:  # noqa: BLE001 - reported for this vehicle; the others fly on
            log.error("agent %s: %s: %s", options[k].vehicle_id, type(exc).__name__, exc)
            outcomes[k] = exc

    threads = [threading.Thread(target=fly_one, args=(k,), name=f"agent-{o.vehicle_id}")
               for k, o in enumerate(options)]
    for thread in threads:
        thread.start()
    try:
        for thread in threads:
            while thread.is_alive():
                thread.join(0.1)
    finally:
        if shared is not None:
            shared.close()
    return [o if o is not None else RuntimeError("agent thread ended without a result")
            for o in outcomes]


def fly(agent: Agent, clock: Clock, *, stop_requested: Callable[[], str | None]) -> None:
    """The agent's loop until it is done: a tick at ``rate_hz``, a reaction on a neighbour's news.

    A neighbour's state is acted on by the Zenoh callback that brought it, on that thread, when
    the loop is idle (``PeerBus.act_on_news``): no thread wake-up between the news and its
    setpoint. A lock keeps that reaction and the loop's own steps from overlapping; when the
    loop is busy the callback sets ``wake`` instead, and the tick reacts between its stages.

    A tick whose work ends after the next one was due counts in ``stats.late_ticks``, and per
    phase (the one it began in) in ``stats.phase_late_ticks``.
    """
    # What exists now (modules, the mission, links) lives as long as the process: keep it out
    # of the collector's scans, so that an occasional full collection in flight stays short.
    gc.freeze()
    loop = RateLoop(agent.mission.control.rate_hz, clock)
    wake = agent.bus.wake
    stepping = threading.Lock()
    failures: list[Exception] = []

    def act_on_news() -> bool:
        if not stepping.acquire(blocking=False):
            return False  # the loop is stepping: it sees ``wake`` and reacts when it can
        try:
            if not failures:
                agent.react(clock.monotonic_s())
        except Exception as exc:  # noqa: BLE001 - raised again by the loop, as its own would be
            failures.append(exc)
            return False  # wake the loop, which raises it
        finally:
            stepping.release()
        return True

    agent.bus.act_on_news(act_on_news)
    shedding = ReactionShedding(agent, loop.period_s)
    skipped_seen = 0
    try:
        while not agent.done:
            due_s = loop.wait_next_or(wake)
            if failures:
                raise failures[0]
            if due_s is None:
                with stepping:
                    agent.react(clock.monotonic_s())
                continue
            shedding.tick_woke(due_s, clock.monotonic_s())
            reason = stop_requested()
            if reason is not None:
                agent.request_stop(reason)
            phase = agent.phase.value
            with stepping:
                agent.tick(clock.monotonic_s())
            behind_s = clock.monotonic_s() - due_s
            agent.stats.worst_tick_ms = max(agent.stats.worst_tick_ms, behind_s * 1e3)
            late = behind_s > loop.period_s
            if late:
                agent.stats.late_ticks += 1
            agent.stats.count_tick(phase, late, loop.skipped_ticks - skipped_seen)
            skipped_seen = loop.skipped_ticks
    finally:
        agent.bus.act_on_news(None)
        shedding.stop(clock.monotonic_s())
    agent.stats.late_ticks += loop.skipped_ticks  # ticks never run are late too
