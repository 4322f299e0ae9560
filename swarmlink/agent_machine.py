"""The ``Agent``: one vehicle's flight state machine, its tick, its reactions and its phases.

``Agent.tick`` reads the vehicle, runs the handler of the current phase (``_step_*``; the
phases and their transition table are ``phases.py``), sends a setpoint and publishes our
state; ``Agent.react`` steps the law between ticks on a neighbour's news. The control steps it
sends are ``formation_step.py``'s (pure); what it knows of the others comes from the bus's
snapshot of each step, judged against ``agent_peers.py``'s freshness limits; what it counts
goes into ``agent_stats.AgentStats``. The overview of the whole agent is ``agent.py``'s.

Rules: it is driven, it does not run: time enters only through the injected ``Clock`` and the
``now_s`` of each call, and it does no I/O besides its two transports (already open, handed
in), its flight log (when one is given) and logging, as ``swarmlink.agent``
(``AGENT_LOGGER_NAME``). It starts no thread and opens nothing: ``agent_runner.py`` does.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable, Mapping

import numpy as np
import numpy.typing as npt

from .agent_peers import digest_every, graph_neighbours, other_stale_after_s
from .agent_stats import AgentStats, exit_line
from .agent_view import AgentView
from .clock import Clock
from .control.law import LawParams, initial_blend
from .control.motion import PositionMotion, VelocityBias
from .control.obstacles import SphereSet, obstacle_spheres
from .control.params import agent_reach_m, law_params
from .flight_log import FlightLog
from .formation_step import (Star, formation_step, hold_step, landing_clearance_m, landing_spot,
                             local_share, vehicle_spheres)
from .messages import AgentState
from .mission import Mission
from .phases import (
    CONVERGED_CANCEL_AFTER_S,
    CONVERGED_HYSTERESIS,
    LANDING_REST_S,
    LANDING_REST_SPEED_M_S,
    LANDING_SETTLE_S,
    LANDING_SPOT_TIMEOUT_S,
    LANDING_SPOT_TOLERANCE_M,
    LANDING_STALL_HEIGHT_M,
    LANDING_STALL_S,
    LANDING_STILL_SPEED_M_S,
    PX4_LAND_SPEED_M_S,
    TRANSITIONS,
    AgentTimeouts,
    IllegalTransition,
    Phase,
    landing_allowance_s,
)
from .transport.vehicle_link import CommandHandle, FlightMode, LandedState, VehicleLink
from .transport.zenoh_bus import PeerBus, ReceivedState

__all__ = ["AGENT_LOGGER_NAME", "FAILSAFE_AFTER_GAP_S", "GROUND_WARNING_M", "OFFBOARD_LEFT_S",
           "Agent"]

AGENT_LOGGER_NAME = "swarmlink.agent"
"""The logger every agent module logs as (the name its log lines have always carried)."""

log = logging.getLogger(AGENT_LOGGER_NAME)

FloatArray = npt.NDArray[np.float64]

#: A vehicle's ground this far [m] from the mission origin's altitude is worth a warning.
GROUND_WARNING_M = 1.0
NEAR_REFRESH_HZ = 4.0
"""How often the vehicles within avoidance watch are found again (``Agent._near_others``)."""

#: Phases in which an agent has reached the start and waits for, or flies with, the swarm.
_AT_START = frozenset({Phase.BARRIER, Phase.FORMATION, Phase.CONVERGED, Phase.HOLDING})
_AT_START_WIRE = frozenset(p.value for p in _AT_START)
#: Phases the agent flies in OFFBOARD (it has seen the vehicle enter it).
_IN_OFFBOARD = frozenset({Phase.BARRIER, Phase.FORMATION, Phase.CONVERGED, Phase.HOLDING})
#: Out of OFFBOARD this long [s] while in those phases: someone else has the vehicle (PX4's
#: HEARTBEAT, which carries the mode, comes at 1 Hz).
OFFBOARD_LEFT_S = 2.5
#: A vehicle that leaves OFFBOARD within this long [s] of a gap in our setpoint stream was
#: taken by PX4's offboard-loss failsafe (COM_OF_LOSS_T 1 s, and the 1 Hz HEARTBEAT).
FAILSAFE_AFTER_GAP_S = 3.0
#: Modes PX4 enters on its own (a failsafe) or on a ground station's command, not a pilot's.
_AUTO_MODES = frozenset({FlightMode.HOLD, FlightMode.LAND, FlightMode.RTL, FlightMode.MISSION,
                         FlightMode.TAKEOFF, FlightMode.PRECLAND})
#: Phases in which a vehicle has left the formation for good.
_ENDED_WIRE = frozenset(p.value for p in (Phase.LANDING, Phase.LANDED, Phase.ABORTED))
_CONVERGED_WIRE = frozenset(p.value for p in (Phase.CONVERGED, Phase.HOLDING))
#: Phases in which the agent streams setpoints itself.
_STREAMING = frozenset({Phase.OFFBOARD, Phase.BARRIER, Phase.FORMATION, Phase.CONVERGED,
                        Phase.HOLDING})



class Agent:
    """Flies one vehicle of a mission; call ``tick(now_s)`` at the mission's control rate.

    Args:
        mission: the validated mission.
        vehicle_id: which of its vehicles this agent flies.
        link: the vehicle link (already open; the agent polls it).
        bus: the peer bus of this agent (already open, publishing as ``vehicle_id``).
        clock: the clock ``tick`` times come from (wall time stamps the messages).
        origin_alt_m: altitude of the mission origin [m AMSL]: starts' down values are about it.
        timeouts: per-phase limits.
    """

    def __init__(
        self,
        mission: Mission,
        vehicle_id: str,
        link: VehicleLink,
        bus: PeerBus,
        clock: Clock,
        *,
        origin_alt_m: float,
        timeouts: AgentTimeouts = AgentTimeouts(),
    ) -> None:
        self.mission = mission
        self.origin_alt_m = origin_alt_m
        self.vehicle_id = vehicle_id
        self.index = mission.index_of(vehicle_id)
        self.spec = mission.vehicles[self.index]
        self.link = link
        self.bus = bus
        self.clock = clock
        self.timeouts = timeouts
        self.params: LawParams = law_params(mission)
        self.dt_s = 1.0 / mission.control.rate_hz
        self.gain = mission.control.gain
        self.tolerance = mission.convergence.tolerance
        self.hold_s = mission.convergence.hold_s
        self.on_converged = mission.on_converged
        self.stale_after_s = mission.network.stale_after_s
        self.digest_every = digest_every(mission.control.rate_hz)
        self.other_stale_after_s = other_stale_after_s(self.stale_after_s, mission.control.rate_hz)
        self.ids = mission.ids
        self.others = tuple(v for v in self.ids if v != vehicle_id)
        self.local = self._prepare_local()
        av = mission.avoidance
        self.obstacles = obstacle_spheres(
            1, [o.center_ned_m for o in mission.obstacles], [o.radius_m for o in mission.obstacles],
            av.margin_m,
        )
        self.agent_sphere_radius_m = av.agent_radius_m + av.margin_m if av.agent_radius_m > 0 else 0.0
        self.agent_reach_m = agent_reach_m(mission, self.params)
        self.phase = Phase.CONNECT
        self.phase_since_s = clock.monotonic_s()
        self.started_s = self.phase_since_s
        self.epoch_s: float | None = None
        """The launcher's clock origin (``--epoch``, on the same monotonic clock), if given: the
        exit line then says when this agent started on it, so its phase times can be put on
        the run's clock (the truth's and the flight logs')."""
        self.blend = initial_blend(1)
        self.seq = 0
        self.v_share = 0.0
        self.degraded = False
        self.stop_requested: str | None = None
        self.land_only = False
        self.forced_disarm = False
        """The landing stalled and the agent forced PX4 to disarm (summary, README Landing)."""
        self._landing_allowance_s: float | None = None
        self._arm_at_stop: CommandHandle | None = None
        """An arm sent before a stop came, which the landing phase makes sure is undone."""
        self._disarm_at_stop: CommandHandle | None = None
        self._stalled_since_s: float | None = None
        """Land the vehicle as soon as it is connected, and fly nothing (``swarmlink agent
        --land``: how the launcher lands a vehicle whose agent kept dying)."""
        self.failure: str | None = None
        self.converged_since_s: float | None = None
        self._above_band_since_s: float | None = None
        self.handle: CommandHandle | None = None
        self._attempts = 0
        self._setpoints_in_phase = 0
        self._requested_streams_s = -math.inf
        self._telemetry_lost = False
        self.stats = AgentStats()
        self.stats.phase_started_s[Phase.CONNECT.value] = 0.0
        self.stats.phase_last_started_s[Phase.CONNECT.value] = 0.0
        self.stats.phase_entries[Phase.CONNECT.value] = 1
        self.stats.phase_cpu_since_s = time.process_time()
        self.tel = link.telemetry
        """The vehicle's telemetry as of the current step (one snapshot per tick or reaction)."""
        self._tel_known = False
        self._ground_warned = False
        self._out_of_offboard_since_s: float | None = None
        self._stream_gap_s: float | None = None
        """The last step at which no setpoint could go out (stale telemetry)."""
        self._plane_set = False
        self._hold_ned_m: FloatArray | None = None
        """Where a waiting vehicle is held (``_send_hold``); None: not holding."""
        self._landing_checked = False
        self._landing_spot_sought = False
        self._landing_settles = False
        """This landing first comes to rest, and to a landing spot, in OFFBOARD
        (``_prepare_landing``)."""
        self._landing_spot_ned_m: FloatArray | None = None
        """Where a landing vehicle flies before AUTO.LAND (``_prepare_landing``)."""
        self.motion = PositionMotion()
        self._still_since_s: float | None = None
        """Since when [s, telemetry time] the positions' motion across the ground has been under
        LANDING_REST_SPEED_M_S; None: moving, or not known."""
        self.correct_velocity_bias = mission.control.velocity_bias_correction
        self.velocity_bias = VelocityBias()
        self._commanded: tuple[float, FloatArray] | None = None
        """(when [s], what [m/s; NED]) the last velocity the vehicle was told to truly fly,
        before the velocity-bias correction (``_last_command``)."""
        self.flight_log: FlightLog | None = None
        self._last_step_s: float | None = None
        self._publishes = 0
        self._near: tuple[str, ...] = self.others
        """Others within avoidance watch (refreshed every ``_near_refresh_s``; ``_near_others``)."""
        self._near_refresh_s = max(1, round(mission.control.rate_hz / NEAR_REFRESH_HZ)) * self.dt_s
        self._near_until_s = -math.inf
        self._neighbour_set = frozenset(self.local.neighbours)
        self.view = AgentView([o.center_ned_m for o in mission.obstacles],
                              [o.radius_m for o in mission.obstacles])
        """What this agent saw (its exit line's safety figures and final position)."""
        bus.wake_on(self.local.neighbours)
        log.info("agent %s: %d neighbours (%s)", vehicle_id,
                 len(self.local.neighbours), ", ".join(self.local.neighbours) or "none")

    # ------------------------------------------------------------------ set-up

    def _prepare_local(self) -> Star:
        neighbours = graph_neighbours(self.mission, self.vehicle_id)
        mine = [self.mission.index_of(v) for v in neighbours]
        return Star.of(self.mission.control.task, neighbours,
                       self.mission.targets_ned_m()[[self.index, *mine]],
                       2 if self.mission.planar else 3)

    # ------------------------------------------------------------------ public

    @property
    def done(self) -> bool:
        """The agent has nothing left to do (landed, or failed on the ground)."""
        return self.phase in (Phase.LANDED, Phase.ABORTED)

    @property
    def exit_code(self) -> int:
        """0 landed after convergence or a requested stop, 1 after any failure."""
        return 0 if self.phase is Phase.LANDED and self.failure is None else 1

    def request_stop(self, reason: str) -> None:
        """Stop as soon as safe: zero velocity, then land (Ctrl-C, SIGTERM, the launcher)."""
        if self.stop_requested is None:
            self.stop_requested = reason
            log.warning("agent %s: stop requested (%s) in phase %s", self.vehicle_id, reason,
                        self.phase.value)

    def summary(self) -> dict[str, object]:
        """The agent's closing figures (printed as one JSON line by the CLI; ``agent_stats``)."""
        return exit_line(self)

    def tick(self, now_s: float) -> None:
        """One control period: read, decide, command, publish."""
        self.stats.ticks += 1
        flying = self.phase in _FLYING_FORMATION
        started_cpu_s = time.thread_time() if flying else 0.0
        self.link.poll(now_s)
        self._read_vehicle()
        if flying:
            self.stats.add_part("mavlink_in", time.thread_time() - started_cpu_s)
        self._react_to_news()
        peers = self.bus.snapshot()
        if self.land_only and self.stop_requested is None and self.phase is not Phase.CONNECT:
            self.request_stop("asked to land (--land)")  # once connected: it must know the state
        if self.stop_requested is not None and self.phase not in (Phase.LANDING, Phase.LANDED,
                                                                   Phase.ABORTED):
            self._stop(now_s)
        if self.agent_sphere_radius_m > 0 and now_s >= self._near_until_s:
            self._near = self._near_others(now_s, peers)
            self._near_until_s = now_s + self._near_refresh_s if self._tel_known else -math.inf
        if self.phase in _IN_OFFBOARD and self._left_offboard(now_s):
            return
        _PHASE_STEPS[self.phase](self, now_s, peers)
        if self._react_to_news():
            peers = {**peers, **self.bus.states(self._react_ids())}
        self._publish(now_s, peers)

    def react(self, now_s: float) -> None:
        """A graph neighbour's news arrived between ticks: step the law on it at once.

        Only where neighbours steer the setpoint (formation, converged, holding); elsewhere, and
        while a stop is pending, the next tick acts. Sends one setpoint; publishes nothing.
        It does not read the vehicle (the ticks do, at ``rate_hz``): our own position is the
        last reported one carried forward by the reported velocity, which keeps both the
        reaction's latency and its CPU down.
        """
        if self.phase not in _FLYING_FORMATION or self.stop_requested is not None:
            return
        self.stats.reactions += 1
        self._fly_formation(now_s, self.bus.states(self._react_ids()))

    def _react_to_news(self) -> bool:
        """Within a tick: if a neighbour's news arrived while it ran, act on it now rather than
        after the tick's remaining work, which would add that work to its latency. A tick
        checks between its stages: after reading the vehicle, after its phase step."""
        if (not self.bus.wake.is_set() or self.phase not in _FLYING_FORMATION
                or self.stop_requested is not None):
            return False
        self.bus.wake.clear()
        self.react(self.clock.monotonic_s())
        return True

    # ------------------------------------------------------------------ helpers

    def _enter(self, phase: Phase, now_s: float, why: str = "") -> None:
        if phase is self.phase:
            return
        if phase not in TRANSITIONS[self.phase]:
            raise IllegalTransition(f"agent {self.vehicle_id}: {self.phase.value} -> {phase.value} "
                                    f"is not in swarmlink/phases.py's table ({why or 'no reason'})")
        log.info("agent %s: %s -> %s%s", self.vehicle_id, self.phase.value, phase.value,
                 f" ({why})" if why else "")
        cpu_s = time.process_time()
        spent = self.stats.phase_cpu_s.get(self.phase.value, 0.0) + cpu_s - self.stats.phase_cpu_since_s
        self.stats.phase_cpu_s[self.phase.value] = round(spent, 3)
        self.stats.phase_cpu_since_s = cpu_s
        self.phase = phase
        self.phase_since_s = now_s
        self._hold_ned_m = None
        self.handle = None
        self._attempts = 0
        self._setpoints_in_phase = 0
        since_start_s = round(now_s - self.started_s, 3)
        self.stats.phase_started_s.setdefault(phase.value, since_start_s)
        self.stats.phase_last_started_s[phase.value] = since_start_s
        self.stats.phase_entries[phase.value] = self.stats.phase_entries.get(phase.value, 0) + 1

    def _fail(self, now_s: float, why: str) -> None:
        """Something went wrong: land if airborne, else give up on the ground."""
        if self.failure is None:
            self.failure = why
            log.error("agent %s: %s", self.vehicle_id, why)
        t = self.tel
        if t.armed and t.landed_state is not LandedState.ON_GROUND:
            self._enter(Phase.LANDING, now_s, why)
        else:
            if t.armed:
                self.link.disarm()
            self._enter(Phase.ABORTED, now_s, why)

    def _stop(self, now_s: float) -> None:
        t = self.tel
        if self.phase in _STREAMING and self._telemetry_fresh(now_s):
            self._send_hover(now_s)  # brake before handing over to AUTO.LAND
        # An arm already sent may yet be accepted, and PX4 tells "armed" in its 1 Hz HEARTBEAT
        # only: a vehicle that looks disarmed now may be armed a moment later (CI saw one left
        # armed on the ground when the run stopped as it armed).
        arm = self.handle if self.phase is Phase.ARM and self.handle is not None else None
        arming = arm is not None and not (arm.done and not arm.ok) and not t.armed
        if t.armed or self.phase is Phase.TAKEOFF or arming:
            # Armed, even still on the ground (a take-off may be about to lift it): the landing
            # phase lands it, or disarms it once it is down, and only then reports landed.
            self._enter(Phase.LANDING, now_s, f"stop: {self.stop_requested}")
            self._arm_at_stop = arm if arming else None
        elif self.phase is Phase.CONNECT:
            # Never connected: nothing is known of the vehicle, so this is no clean stop.
            self.failure = self.failure or (f"stopped ({self.stop_requested}) before the vehicle "
                                            "was connected; its state is unknown")
            self._enter(Phase.ABORTED, now_s, f"stop: {self.stop_requested}")
        else:
            self._enter(Phase.LANDED, now_s, f"stop: {self.stop_requested}")

    def _elapsed(self, now_s: float) -> float:
        return now_s - self.phase_since_s

    def _read_vehicle(self) -> None:
        """Take the link's telemetry for this step (numpy's checks are slow on 3-vectors)."""
        t = self.tel = self.link.telemetry
        self._tel_known = all(map(math.isfinite, t.pos_ned_m.tolist())) and all(
            map(math.isfinite, t.vel_ned_m_s.tolist()))
        if self._tel_known:
            self.motion.add(t.position_s, t.pos_ned_m)
            self.velocity_bias.add(t.position_s, t.pos_ned_m, t.vel_ned_m_s)
            moving = self.motion.velocity()
            if moving is None or float(moving[0]) ** 2 + float(moving[1]) ** 2 >= LANDING_REST_SPEED_M_S ** 2:
                self._still_since_s = None
            elif self._still_since_s is None:
                self._still_since_s = t.position_s

    def _vertical_error_m(self) -> float:
        """How far the mission says the height estimate may be off [m]."""
        p = self.params
        return p.position_error_m if p.vertical_position_error_m is None else p.vertical_position_error_m

    def _not_descending(self) -> bool:
        """The positions have moved up or down slower than LANDING_STILL_SPEED_M_S lately."""
        moving = self.motion.velocity()
        return moving is not None and abs(float(moving[2])) < LANDING_STILL_SPEED_M_S

    def _at_rest(self) -> bool:
        """The vehicle has stood still across the ground for LANDING_REST_S (its positions'
        motion, which agrees with the truth where PX4's velocity estimate may be 0.3 m/s off)."""
        return self._still_since_s is not None and self.tel.position_s - self._still_since_s >= LANDING_REST_S

    def _telemetry_fresh(self, now_s: float) -> bool:
        return self._tel_known and now_s - self.tel.position_s < self.timeouts.telemetry_stale_s

    def _retry(self, now_s: float, start: Callable[[], CommandHandle], limit_s: float, what: str) -> bool:
        """Drive one command to ACCEPTED, resending after refusals; True once accepted."""
        if self.handle is None:
            self.handle = start()
            self._attempts += 1
        assert self.handle is not None
        if self.handle.ok:
            return True
        if self.handle.done:
            log.warning("agent %s: %s: %s (attempt %d)", self.vehicle_id, what,
                        self.handle.result.value, self._attempts)
            self.handle = None
        if self._elapsed(now_s) > limit_s:
            self._fail(now_s, f"{what} not accepted within {limit_s:g} s")
        return False

    def _fresh(self, vid: str, now_s: float, peers: Mapping[str, ReceivedState],
               alive: frozenset[str]) -> bool:
        """``PeerBus.is_fresh`` on this step's snapshot: a neighbour's state at most the
        mission's ``stale_after_s`` old, another's at most ``other_stale_after_s`` (digests),
        and its token present. One snapshot per step rather than a bus read per vehicle."""
        received = peers.get(vid)
        limit_s = self.stale_after_s if vid in self._neighbour_set else self.other_stale_after_s
        return received is not None and vid in alive and now_s - received.received_monotonic_s <= limit_s

    def _takeoff_height_m(self) -> float:
        """How high above the ground it stands on the vehicle takes off: its start's -down."""
        return -float(self.spec.start_ned_m[2])

    def _takeoff_amsl_m(self) -> float:
        """The take-off altitude [m AMSL]: the take-off height above the vehicle's own ground
        (its local frame's origin, where it booted), not above the mission origin's altitude,
        which differs from the ground a vehicle stands on by the field's slope and by GNSS."""
        t = self.tel
        ground_amsl_m = self.origin_alt_m - float(t.pos_ned_m[2]) + float(t.local_pos_ned_m[2])
        if not math.isfinite(ground_amsl_m):
            return self.origin_alt_m + self._takeoff_height_m()  # not known: the origin's ground
        if abs(ground_amsl_m - self.origin_alt_m) > GROUND_WARNING_M and not self._ground_warned:
            self._ground_warned = True
            log.warning("agent %s: the ground it stands on is %+.1f m from the mission origin's "
                        "altitude (%.1f m AMSL): it takes off %.1f m above its ground, and the "
                        "formation's heights are about the origin", self.vehicle_id,
                        ground_amsl_m - self.origin_alt_m, self.origin_alt_m, self._takeoff_height_m())
        return ground_amsl_m + self._takeoff_height_m()

    # ------------------------------------------------------------------ phases

    def _step_connect(self, now_s: float, peers: Mapping[str, ReceivedState]) -> None:
        t = self.tel
        heard = t.heartbeat_s > -math.inf
        if heard and now_s - self._requested_streams_s >= 1.0 and not t.origin_known:
            self.link.request_message_intervals()
            self._requested_streams_s = now_s
        if heard and t.origin_known and self._telemetry_fresh(now_s):
            self._enter(Phase.WAIT_HEALTHY, now_s)
        elif self._elapsed(now_s) > self.timeouts.connect_s:
            what = "HEARTBEAT" if not heard else "position and origin"
            self._fail(now_s, f"no {what} from the vehicle within {self.timeouts.connect_s:g} s")

    def _step_wait_healthy(self, now_s: float, peers: Mapping[str, ReceivedState]) -> None:
        t = self.tel
        if t.armed and t.landed_state is LandedState.IN_AIR:
            # Already flying (an agent restarted over a hovering vehicle): take it from here.
            self._enter(Phase.OFFBOARD, now_s, "vehicle already airborne")
        elif t.system_status == 3 and t.landed_state is LandedState.ON_GROUND:  # MAV_STATE_STANDBY
            self._enter(Phase.ARM, now_s)
        elif self._elapsed(now_s) > self.timeouts.healthy_s:
            self._fail(now_s, f"vehicle not ready to arm within {self.timeouts.healthy_s:g} s "
                              f"(mode {t.mode.value}, system_status {t.system_status})")

    def _step_arm(self, now_s: float, peers: Mapping[str, ReceivedState]) -> None:
        if self.tel.mode is not FlightMode.HOLD and self.handle is None and self._attempts == 0:
            # PX4 refuses to arm in modes that cannot run (docs/px4-facts.md §14 "Trap"); Hold can.
            self.link.hold()
        if self._retry(now_s, self.link.arm, self.timeouts.arm_s, "arming") and self.tel.armed:
            self._enter(Phase.TAKEOFF, now_s)
            self.handle = self.link.takeoff(self._takeoff_amsl_m())

    def _step_takeoff(self, now_s: float, peers: Mapping[str, ReceivedState]) -> None:
        t = self.tel
        if self.handle is not None and self.handle.done and not self.handle.ok:
            self.handle = None
        if self.handle is None and t.mode is not FlightMode.TAKEOFF and t.landed_state is not LandedState.IN_AIR:
            self.handle = self.link.takeoff(self._takeoff_amsl_m())
        reached = abs(self._height_m() - self._takeoff_height_m()) < self.timeouts.takeoff_tolerance_m
        if t.landed_state is LandedState.IN_AIR and (reached or t.mode is FlightMode.HOLD):
            self._enter(Phase.OFFBOARD, now_s, f"{self._height_m():.1f} m above its ground")
        elif not t.armed and self._elapsed(now_s) > 2.0:
            self._fail(now_s, "vehicle disarmed during take-off")
        elif self._elapsed(now_s) > self.timeouts.takeoff_s:
            self._fail(now_s, f"take-off not done within {self.timeouts.takeoff_s:g} s")

    def _step_offboard(self, now_s: float, peers: Mapping[str, ReceivedState]) -> None:
        if self._elapsed(now_s) > self.timeouts.offboard_s:
            # Checked first: a stale telemetry stream must not make us wait here for ever.
            self._fail(now_s, f"OFFBOARD not entered within {self.timeouts.offboard_s:g} s")
            return
        if not self._send_hover(now_s):
            return
        self._setpoints_in_phase += 1
        if self._setpoints_in_phase < 2:
            return  # PX4 wants a setpoint stream already running (docs/px4-facts.md §6)
        if self.tel.mode is FlightMode.OFFBOARD:
            self._enter(Phase.BARRIER, now_s)
            return
        if self.handle is None or (self.handle.done and self._elapsed(now_s) % 1.0 < self.dt_s):
            self.handle = self.link.start_offboard(now_s)

    def _step_barrier(self, now_s: float, peers: Mapping[str, ReceivedState]) -> None:
        self._send_hold(now_s, peers)
        alive = self.bus.alive_ids()
        ready = [vid for vid in self.others if vid in peers and peers[vid].state.phase in _AT_START_WIRE
                 and self._fresh(vid, now_s, peers, alive)]
        if len(ready) == len(self.others):
            self._enter(Phase.FORMATION, now_s, "the whole swarm is at the start")
        elif self._elapsed(now_s) > self.timeouts.barrier_s:
            missing = sorted(set(self.others) - set(ready))
            self._fail(now_s, f"barrier: {', '.join(missing)} not at the start within "
                              f"{self.timeouts.barrier_s:g} s")

    def _left_offboard(self, now_s: float) -> bool:
        """The vehicle has been out of OFFBOARD for ``OFFBOARD_LEFT_S`` although we stream: PX4's
        offboard-loss failsafe acted (our stream had a gap), or a ground station or a pilot took
        it. Streaming on would only pretend to fly it. After our own gap, in the failsafe's auto
        mode, the agent lands the vehicle where it is (its formation is broken, and RTL would
        fly it home through the swarm); anyone else's choice is never fought: the agent stops
        commanding. Either way the agent has failed."""
        t = self.tel
        heard = now_s - t.heartbeat_s < 2.0
        out = heard and t.mode not in (FlightMode.OFFBOARD, FlightMode.UNKNOWN)
        if not out:
            self._out_of_offboard_since_s = None
            return False
        if self._out_of_offboard_since_s is None:
            self._out_of_offboard_since_s = now_s
        if now_s - self._out_of_offboard_since_s < OFFBOARD_LEFT_S:
            return False
        mode = t.mode.value
        # Our own failsafe: the stream stopped (stale telemetry) shortly before the vehicle left
        # OFFBOARD (COM_OF_LOSS_T, 1 s, plus a HEARTBEAT period).
        ours = (self._stream_gap_s is not None
                and self._out_of_offboard_since_s - self._stream_gap_s < FAILSAFE_AFTER_GAP_S)
        if ours and t.mode in _AUTO_MODES:
            self._fail(now_s, f"the vehicle left OFFBOARD for {mode}: PX4's offboard-loss "
                              "failsafe after a gap in the setpoint stream; landing it where it is")
        else:
            who = "a pilot" if t.mode not in _AUTO_MODES else "a ground station (or a pilot)"
            self.failure = (f"the vehicle left OFFBOARD for {mode} while the setpoint stream ran: "
                            f"{who} has it; the agent no longer commands it (it is still armed "
                            "and airborne)")
            log.error("agent %s: %s", self.vehicle_id, self.failure)
            self._enter(Phase.ABORTED, now_s, self.failure)
        return True

    def _formation_ended_by_another(self, now_s: float, peers: Mapping[str, ReceivedState]) -> bool:
        """Another vehicle is landing (or down): it has ended the formation, after its own hold
        or a failure, and no longer follows the law, so this one lands too. The agents decide
        convergence each on its own V (the same sum, read at slightly different times): on
        PX4 SITL one vehicle of paper-fig3 saw V leave the band while the other two held their
        2 s and landed, and it flew on alone until the run timed out."""
        ended = [vid for vid in self.others
                 if vid in peers and peers[vid].state.phase in _ENDED_WIRE]
        if not ended:
            return False
        what = ", ".join(f"{vid} ({peers[vid].state.phase})" for vid in ended)
        self._enter(Phase.LANDING, now_s, f"the formation is over: {what}")
        return True

    def _step_formation(self, now_s: float, peers: Mapping[str, ReceivedState]) -> None:
        if self._formation_ended_by_another(now_s, peers):
            return
        self._fly_formation_if_due(now_s, peers)
        swarm_v = self._swarm_lyapunov(now_s, peers)
        if swarm_v is None:
            return
        joined = [vid for vid in self.others
                  if vid in peers and peers[vid].state.phase in _CONVERGED_WIRE]
        if swarm_v < self.tolerance:
            why = f"V = {swarm_v:.4g} < {self.tolerance:g}"
        elif joined and swarm_v < CONVERGED_HYSTERESIS * self.tolerance:
            # Another agent saw V below the tolerance and holds; V is inside the band that keeps
            # a converged agent converged, so this one agrees. Each agent reads the same sum at
            # its own instants, and with noisy estimates V hovers about the tolerance: without
            # this, on PX4 SITL crossing-3d, the agents that caught one sample below it held
            # and landed while the others never caught one (the run failed, "not converged").
            why = (f"V = {swarm_v:.4g} within {CONVERGED_HYSTERESIS:g} x the tolerance, and "
                   f"{', '.join(joined)} converged")
        else:
            return
        self.converged_since_s = now_s
        self._above_band_since_s = None
        self._enter(Phase.CONVERGED, now_s, why)

    def _step_converged(self, now_s: float, peers: Mapping[str, ReceivedState]) -> None:
        if self._formation_ended_by_another(now_s, peers):
            return
        self._fly_formation_if_due(now_s, peers)
        swarm_v = self._swarm_lyapunov(now_s, peers)
        above = swarm_v is not None and swarm_v >= CONVERGED_HYSTERESIS * self.tolerance
        since = (self._above_band_since_s if self._above_band_since_s is not None else now_s) \
            if above else None
        self._above_band_since_s = since
        if swarm_v is None:
            self._enter(Phase.FORMATION, now_s, "V unknown (a neighbour is stale)")
        elif since is not None and now_s - since >= CONVERGED_CANCEL_AFTER_S:
            self._enter(Phase.FORMATION, now_s, f"V stayed above {CONVERGED_HYSTERESIS:g} x the "
                                                f"tolerance for {CONVERGED_CANCEL_AFTER_S:g} s")
        elif self._elapsed(now_s) >= self.hold_s:
            if self.on_converged == "hold":
                self._enter(Phase.HOLDING, now_s, f"held {self.hold_s:g} s; holding until stopped")
            else:
                self._enter(Phase.LANDING, now_s, f"held {self.hold_s:g} s")

    def _step_holding(self, now_s: float, peers: Mapping[str, ReceivedState]) -> None:
        if self._formation_ended_by_another(now_s, peers):
            return
        self._fly_formation_if_due(now_s, peers)

    def _height_m(self) -> float:
        """Height above the ground the vehicle booted on [m] (its local frame's down is 0
        there), or NaN."""
        return -float(self.tel.local_pos_ned_m[2])

    def _undo_an_arm_in_flight(self) -> bool:
        """After a stop in the arm phase: True while the arm sent before it is not yet known
        undone (its verdict pending, or accepted and our disarm not yet accepted), and on the
        step that learns it is (this step's telemetry predates that)."""
        arm = self._arm_at_stop
        if arm is None:
            return False
        if not arm.done:
            return True
        if arm.ok:
            if self._disarm_at_stop is None:
                self._disarm_at_stop = self.link.disarm()
            if not self._disarm_at_stop.done:
                return True
            if not self._disarm_at_stop.ok:
                self._disarm_at_stop = None  # refused: ask again next step
                return True
        self._arm_at_stop = self._disarm_at_stop = None
        return True

    def _prepare_landing(self, now_s: float, peers: Mapping[str, ReceivedState]) -> bool:
        """True while the vehicle still flies in OFFBOARD before AUTO.LAND: it comes to rest
        through the law's guard, then flies to a spot no other vehicle lands on
        (``formation_step.landing_spot``); False once it is at rest where it may go down.

        PX4's land mode keeps no distance and brakes a moving vehicle on its own trajectory
        (LANDING_REST_SPEED_M_S), so the vehicle first brakes (it holds wherever it is, step by
        step, until at rest), and the spot is chosen from where every vehicle stopped. At the
        spot, at rest, it is chosen again from where the others are then (one that went first
        may have been moving): within the tolerance of here, it lands. Only on the way down
        after a formation (no failure, no stop: those land at once), in OFFBOARD on fresh
        telemetry, with vehicle avoidance on (its radius says how far apart vehicles must stay)
        and a single integrator (a unicycle would turn on the spot). LANDING_SPOT_TIMEOUT_S
        after the landing began it lands wherever it is, and says so.
        """
        t = self.tel
        if not self._landing_checked:
            self._landing_checked = True
            self._landing_settles = (
                self.failure is None and self.stop_requested is None
                and self.mission.avoidance.agent_radius_m > 0 and not self.params.unicycle
                and t.mode is FlightMode.OFFBOARD and self._telemetry_fresh(now_s))
        if not self._landing_settles:
            return False
        spot = self._landing_spot_ned_m
        here = self._own_position(now_s)
        off = 0.0 if spot is None else float(np.linalg.norm(here[:2] - spot[:2]))
        if not self._landing_spot_sought and (self._at_rest() or self._elapsed(now_s) >= LANDING_SETTLE_S):
            # Where it stopped (or, still wandering, after LANDING_SETTLE_S: the guard may be
            # pushing it off a neighbour): a spot from where the others are now.
            self._landing_spot_sought = True
            spot = self._landing_spot_ned_m = self._landing_spot_from(here, peers)
            if spot is None and self._at_rest():
                self._landing_settles = False
                return False
        elif off <= LANDING_SPOT_TOLERANCE_M and self._at_rest():
            spot = self._landing_spot_ned_m = self._landing_spot_from(here, peers)
            if spot is None:
                self._landing_settles = False
                return False
        elif (self._elapsed(now_s) >= LANDING_SPOT_TIMEOUT_S or t.mode is not FlightMode.OFFBOARD
                or self.stop_requested is not None):
            short = off > LANDING_SPOT_TOLERANCE_M
            why = ("stopped" if self.stop_requested is not None
                   else f"left OFFBOARD for {t.mode.value}" if t.mode is not FlightMode.OFFBOARD
                   else f"not {'reached' if short else 'at rest'} in {LANDING_SPOT_TIMEOUT_S:g} s")
            log.warning("agent %s: landing %s (%s): AUTO.LAND keeps no distance, so it may come "
                        "closer to another vehicle than the guard keeps", self.vehicle_id,
                        f"{off:.2f} m short of its landing spot" if short
                        else "before it came to rest", why)
            self._landing_spot_ned_m = None
            self._landing_settles = False
            return False
        # No spot yet: brake, holding wherever it is now (a fixed hold point would be overshot
        # and flown back to). A spot: hold there.
        self._hold_ned_m = spot
        self._send_hold(now_s, peers)
        return True

    def _landing_spot_from(self, here: FloatArray, peers: Mapping[str, ReceivedState]) -> FloatArray | None:
        """A landing spot from where the others are now, or None: within the tolerance of here
        (the clearance allows for that: no move, and nothing to say)."""
        av = self.mission.avoidance
        known = [v for v in self.others if v in peers]
        others = np.array([peers[v].state.pos_ned_m for v in known], dtype=np.float64).reshape(-1, 3)
        clearance = landing_clearance_m(av.agent_radius_m, av.position_error_m, LANDING_SPOT_TOLERANCE_M)
        spot = landing_spot(here, self.vehicle_id, others, tuple(known), clearance)
        if spot is None or float(np.linalg.norm(spot[:2] - here[:2])) <= LANDING_SPOT_TOLERANCE_M:
            return None
        log.info("agent %s: landing spot %s, %.2f m across the ground from where it is at rest, "
                 "keeps %.2f m from every other vehicle's", self.vehicle_id,
                 np.round(spot, 2).tolist(), float(np.linalg.norm(spot[:2] - here[:2])), clearance)
        return spot

    def _step_landing(self, now_s: float, peers: Mapping[str, ReceivedState]) -> None:
        t = self.tel
        if self._undo_an_arm_in_flight() and self._elapsed(now_s) < self.timeouts.landing_s:
            return
        if t.armed and self._prepare_landing(now_s, peers):
            return
        if not t.armed and (t.landed_state in (LandedState.ON_GROUND, LandedState.UNDEFINED)
                            or self.forced_disarm):
            self._enter(Phase.LANDED, now_s, "disarmed on the ground" + (
                " (forced: PX4's land detector never said landed)" if self.forced_disarm else ""))
            return
        height = self._height_m()
        if self._landing_allowance_s is None and math.isfinite(height):
            self._landing_allowance_s = landing_allowance_s(height, self.timeouts.landing_s)
        grounded = (t.mode is FlightMode.LAND and t.landed_state is not LandedState.ON_GROUND
                    and math.isfinite(height)
                    and (height <= LANDING_STALL_HEIGHT_M
                         or height <= LANDING_STALL_HEIGHT_M + self._vertical_error_m()
                         and self._not_descending()))
        self._stalled_since_s = (self._stalled_since_s if self._stalled_since_s is not None
                                 else now_s) if grounded else None
        due = self.handle is None or (self.handle.done and self._elapsed(now_s) % 1.0 < self.dt_s)
        if due and t.mode is not FlightMode.LAND:
            self.handle = self.link.land()
        elif due and t.landed_state is LandedState.ON_GROUND and self._elapsed(now_s) > 3.0:
            # Down but still armed (it never took off, so PX4's landing disarm may not come).
            self.handle = self.link.disarm()
        elif due and self._stalled_since_s is not None and now_s - self._stalled_since_s >= LANDING_STALL_S:
            # On the ground by its own estimate (at it, or within its error of it and no longer
            # descending), yet PX4's land detector still says airborne: it waits for a vertical
            # speed the estimate never shows. Force the disarm, and say so.
            if not self.forced_disarm:
                log.error("agent %s: landing stalled: %.2f m above its ground for %.0f s in "
                          "AUTO.LAND, PX4 still says in the air; forcing the disarm",
                          self.vehicle_id, height, now_s - self._stalled_since_s)
            self.forced_disarm = True
            self.handle = self.link.disarm(force=True)
        allowance = self._landing_allowance_s or landing_allowance_s(0.0, self.timeouts.landing_s)
        if self._elapsed(now_s) > allowance:
            self.failure = self.failure or (
                f"not landed within {allowance:.0f} s (from {height:.1f} m at PX4's landing speed, "
                f"{PX4_LAND_SPEED_M_S:g} m/s, twice over, plus {self.timeouts.landing_s:g} s); "
                "the vehicle may still be armed: check it")
            self._enter(Phase.ABORTED, now_s, self.failure)

    def _step_done(self, now_s: float, peers: Mapping[str, ReceivedState]) -> None:
        pass

    # ------------------------------------------------------------------ control

    def _send_hover(self, now_s: float) -> bool:
        """Zero velocity, but only on fresh telemetry (else let PX4's failsafe act)."""
        if not self._telemetry_fresh(now_s):
            self._note_telemetry(lost=True, now_s=now_s)
            return False
        self._note_telemetry(lost=False, now_s=now_s)
        if self.params.unicycle:
            return self._send_body_velocity(0.0, 0.0, 0.0)
        return self._send_velocity(now_s, np.zeros(3))

    def _send_hold(self, now_s: float, peers: Mapping[str, ReceivedState]) -> bool:
        """Hold the vehicle where it began to wait, through the law's guard (``hold_step``):
        on PX4 a zero-velocity hover drifts with the velocity estimate's error (0.3-0.4 m/s
        measured), which took a vehicle waiting on stale neighbours into an obstacle. Unicycles
        hover (a hold would turn them on the spot). Only on fresh telemetry, as ``_send_hover``."""
        if self.params.unicycle:
            return self._send_hover(now_s)
        if not self._telemetry_fresh(now_s):
            self._note_telemetry(lost=True, now_s=now_s)
            return False
        self._note_telemetry(lost=False, now_s=now_s)
        self._hold_plane_above_own_ground()
        own = self._own_position(now_s)
        if self._hold_ned_m is None:
            self._hold_ned_m = own.copy()
        motion = self.motion.velocity()
        cmd = hold_step(own, self._hold_ned_m, self.tel.yaw_rad, self._spheres(now_s, own, peers),
                        self.params, self.blend, self.dt_s, motion, self._last_command(now_s))
        self.blend = cmd.blend
        # (no flight-log row: the log has one per formation step, and its gaps show the waits)
        return self._send_velocity(now_s, cmd.vel_ned_m_s[0])

    def _send_velocity(self, now_s: float, vel_ned_m_s: FloatArray) -> bool:
        """A NED velocity setpoint for the vehicle to truly fly ``vel_ned_m_s``: PX4 flies its
        velocity *estimate* to the setpoint, so the estimate's bias against the positions'
        motion is added (``control.velocity_bias_correction``, control/motion.py)."""
        self._commanded = (now_s, np.array(vel_ned_m_s, dtype=np.float64))
        if self.correct_velocity_bias:
            return self.link.send_velocity_ned(vel_ned_m_s + self.velocity_bias.bias())
        return self.link.send_velocity_ned(vel_ned_m_s)

    def _last_command(self, now_s: float) -> FloatArray | None:
        """The velocity the vehicle was last told to fly, if that was within the last two
        periods (what it should be moving at; the law compares it with the positions' motion
        to tell a vehicle that does not follow its setpoint); else None."""
        if self._commanded is None or now_s - self._commanded[0] > 2.0 * self.dt_s:
            return None
        return self._commanded[1]

    def _send_body_velocity(self, forward_m_s: float, down_m_s: float, yaw_rate_rad_s: float) -> bool:
        """A unicycle setpoint, the velocity-bias correction (``_send_velocity``) turned into
        the body frame: PX4 turns body setpoints by its heading estimate into the NED velocity
        it flies its estimate to, so the bias goes on forward, right and down. The vehicle then
        truly moves along its heading; the sideways part only cancels the estimate's error."""
        yaw = self.tel.yaw_rad
        if not self.correct_velocity_bias or not math.isfinite(yaw):
            return self.link.send_body_velocity(forward_m_s, down_m_s, yaw_rate_rad_s)
        b = self.velocity_bias.bias()
        c, s = math.cos(yaw), math.sin(yaw)
        return self.link.send_body_velocity(
            forward_m_s + float(b[0]) * c + float(b[1]) * s, down_m_s + float(b[2]), yaw_rate_rad_s,
            right_m_s=-float(b[0]) * s + float(b[1]) * c)

    def _note_telemetry(self, *, lost: bool, now_s: float) -> None:
        if lost:
            self._stream_gap_s = now_s  # no setpoint goes out now: PX4's failsafe may act
        if lost != self._telemetry_lost:
            self._telemetry_lost = lost
            if lost:
                log.error("agent %s: vehicle telemetry stale; setpoint stream stopped so the "
                          "autopilot's offboard-loss failsafe acts", self.vehicle_id)
            else:
                log.warning("agent %s: vehicle telemetry back; streaming again", self.vehicle_id)

    def _own_position(self, now_s: float) -> FloatArray:
        """Where the vehicle is at ``now_s``: its last reported position carried forward by its
        velocity (a reaction steps on telemetry up to one period old)."""
        t = self.tel
        age_s = min(max(now_s - t.position_s, 0.0), self.dt_s)
        return t.pos_ned_m + age_s * t.vel_ned_m_s  # both (3,) float64 (VehicleTelemetry)

    def _fly_formation_if_due(self, now_s: float, peers: Mapping[str, ReceivedState]) -> None:
        """The tick's step, unless a neighbour's news made us step less than half a period ago:
        that setpoint is as fresh as this one would be, and skipping it spares the CPU a
        large swarm needs (the stream still never pauses longer than 1.5 periods)."""
        if self._last_step_s is not None and now_s - self._last_step_s < 0.5 * self.dt_s:
            return
        self._fly_formation(now_s, peers)

    def _fly_formation(self, now_s: float, peers: Mapping[str, ReceivedState]) -> None:
        if not self._telemetry_fresh(now_s):
            self._note_telemetry(lost=True, now_s=now_s)
            return
        self._note_telemetry(lost=False, now_s=now_s)
        alive = self.bus.alive_ids()
        stale = [vid for vid in self.local.neighbours
                 if vid not in peers or vid not in alive
                 or now_s - peers[vid].received_monotonic_s > self.stale_after_s]
        if stale:
            if not self.degraded:
                log.warning("agent %s: neighbours stale (%s): hovering", self.vehicle_id, ", ".join(stale))
            self.degraded = True
            self._send_hold(now_s, peers)
            return
        if self.degraded:
            log.warning("agent %s: neighbours fresh again: resuming the formation", self.vehicle_id)
        self.degraded = False
        self._hold_ned_m = None
        self._hold_plane_above_own_ground()
        own = self._own_position(now_s)
        neighbour_pos = np.array([peers[v].state.pos_ned_m for v in self.local.neighbours],
                                 dtype=np.float64).reshape(-1, 3)
        # c_i (eq. 6) decays over the time the previous command was actually held: one period
        # between ticks, less when a neighbour's news made us step in between.
        held_s = self.dt_s if self._last_step_s is None else min(max(now_s - self._last_step_s, 1e-4), self.dt_s)
        self._last_step_s = now_s
        motion = self.motion.velocity()
        started_cpu_s = time.thread_time()
        step = formation_step(self.local, own, self.tel.yaw_rad, neighbour_pos,
                              self._spheres(now_s, own, peers), self.params, self.gain,
                              self.blend, held_s, motion, self._last_command(now_s))
        sent_cpu_s = time.thread_time()
        self.stats.add_part("law", sent_cpu_s - started_cpu_s)
        cmd = step.command
        self.v_share = step.v_share
        self.blend = cmd.blend
        if self.flight_log is not None:
            bias = self.velocity_bias.bias() if self.correct_velocity_bias else np.zeros(3)
            self.flight_log.row(now_s, self.phase.value, own, self.tel.vel_ned_m_s, motion,
                                cmd.vel_ned_m_s[0], float(cmd.blend[0]), bool(cmd.avoiding[0]),
                                self.v_share, bias)
        sent_cpu_s = time.thread_time()
        if self.params.unicycle:
            self._send_body_velocity(float(cmd.forward_speed_m_s[0]), float(cmd.vel_ned_m_s[0, 2]),
                                         float(cmd.yaw_rate_rad_s[0]))
        else:
            self._send_velocity(now_s, cmd.vel_ned_m_s[0])
        self.stats.add_part("mavlink_out", time.thread_time() - sent_cpu_s)

    def _hold_plane_above_own_ground(self) -> None:
        """Planar missions: hold the plane's height above this vehicle's own ground, as the
        take-off did, not the plane's down about the origin's altitude (underground on a field
        higher than the origin). Done once, when the ground is first known in formation flight."""
        plane = self.params.plane_down_m
        if plane is None or self._plane_set:
            return
        ground_down_m = float(self.tel.pos_ned_m[2]) - float(self.tel.local_pos_ned_m[2])
        if math.isfinite(ground_down_m):
            self.params = dataclasses.replace(self.params, plane_down_m=ground_down_m + plane)
            self._plane_set = True

    def _react_ids(self) -> tuple[str, ...]:
        """Whose states a step reads: the neighbours, and those within avoidance watch."""
        return self.local.neighbours + self._near if self.agent_sphere_radius_m > 0 else self.local.neighbours

    def _near_others(self, now_s: float, peers: Mapping[str, ReceivedState]) -> tuple[str, ...]:
        """The other vehicles that could come within avoidance reach before the next refresh.

        Found over the whole swarm every ``_near_refresh_s`` (a few ticks: it costs O(swarm) in
        Python, and a state of a non-neighbour is up to a second old anyway), so that each step
        (a tick's or a reaction's) looks only at these. Reach plus both vehicles at full speed
        for as long as a state may be old and until the next refresh.
        """
        own = self.tel.pos_ned_m
        if not self._tel_known:
            return self.others
        watch_m = self.agent_reach_m + 2.0 * self.params.max_speed_m_s * (
            self.other_stale_after_s + self._near_refresh_s)
        known = [peers[v] for v in self.others if v in peers]
        if not known:
            return ()
        pos = np.array([r.state.pos_ned_m for r in known], dtype=np.float64)
        close = np.flatnonzero(np.linalg.norm(pos - own, axis=1) < watch_m)
        return tuple(known[k].state.sender for k in close.tolist())

    def _spheres(self, now_s: float, own: FloatArray, peers: Mapping[str, ReceivedState]) -> SphereSet:
        """The obstacles and the vehicles within avoidance watch (``vehicle_spheres``)."""
        if self.agent_sphere_radius_m == 0 and not len(self.obstacles):
            return self.obstacles  # nothing to avoid (and nothing to slice)
        known = [peers[v] for v in self._near if v in peers] if self.agent_sphere_radius_m > 0 else []
        pos = np.array([r.state.pos_ned_m for r in known], dtype=np.float64).reshape(-1, 3)
        vel = np.array([r.state.vel_ned_m_s for r in known], dtype=np.float64).reshape(-1, 3)
        ages_s = np.array([min(max(now_s - r.received_monotonic_s, 0.0), self.other_stale_after_s)
                           for r in known], dtype=np.float64)
        av = self.mission.avoidance
        return vehicle_spheres(self.obstacles, own, pos, vel, ages_s,
                               sphere_radius_m=self.agent_sphere_radius_m, keep_out_m=av.agent_radius_m,
                               reach_m=self.agent_reach_m, planar=self.mission.planar)

    def _local_share(self, peers: Mapping[str, ReceivedState]) -> float:
        """This agent's share of V from the latest known positions (also outside formation)."""
        own = np.asarray(self.tel.pos_ned_m, dtype=np.float64)
        if not np.all(np.isfinite(own)) or any(v not in peers for v in self.local.neighbours):
            return self.v_share
        neighbour_pos = np.array([peers[v].state.pos_ned_m for v in self.local.neighbours],
                                 dtype=np.float64).reshape(-1, 3)
        return local_share(self.local, own, neighbour_pos, self.gain)

    def _swarm_lyapunov(self, now_s: float, peers: Mapping[str, ReceivedState]) -> float | None:
        """V of the whole swarm: the sum of every agent's latest share; None if any is stale
        (``_fresh``'s test, written out: this runs over the whole swarm every tick)."""
        if not self.bus.alive_ids().issuperset(self.others):
            return None
        total = self.v_share
        neighbours = self._neighbour_set
        stale_s, other_stale_s = self.stale_after_s, self.other_stale_after_s
        for vid in self.others:
            received = peers.get(vid)
            if received is None or now_s - received.received_monotonic_s > (
                    stale_s if vid in neighbours else other_stale_s):
                return None
            total += received.state.v_share
        return total

    def _watch_others(self, peers: Mapping[str, ReceivedState]) -> None:
        """Feed ``view`` our position and, each tick with agent avoidance (the vehicles within
        its watch are the only ones that can be close) or else every digest period, the
        others' last states."""
        own = self.tel.pos_ned_m
        self.view.own_position(own)
        if self.agent_sphere_radius_m > 0:
            ids = tuple(v for v in self._near if v in peers)
        elif self._publishes % self.digest_every == 0:
            ids = tuple(v for v in self.others if v in peers)
        else:
            return
        if ids:
            self.view.others(own, ids, np.array([peers[v].state.pos_ned_m for v in ids],
                                                dtype=np.float64))

    def _publish(self, now_s: float, peers: Mapping[str, ReceivedState]) -> None:
        t = self.tel
        if not self._tel_known:
            return  # nothing true to say yet
        pos = t.pos_ned_m.tolist()
        vel = t.vel_ned_m_s.tolist()
        if self.phase not in _FLYING_FORMATION:
            self.v_share = self._local_share(peers)
        else:
            self.view.formation_step(t.pos_ned_m, self.v_share, t.vel_ned_m_s)
        self._watch_others(peers)
        yaw = t.yaw_rad if math.isfinite(t.yaw_rad) else 0.0
        self.seq += 1
        self._publishes += 1
        started_cpu_s = time.thread_time()
        self.bus.publish(AgentState(
            sender=self.vehicle_id, seq=self.seq, stamp_s=self.clock.wall_s(), phase=self.phase.value,
            pos_ned_m=(float(pos[0]), float(pos[1]), float(pos[2])),
            vel_ned_m_s=(float(vel[0]), float(vel[1]), float(vel[2])), yaw_rad=float(yaw),
            v_share=max(self.v_share, 0.0), degraded=self.degraded,
        ), digest=self._publishes % self.digest_every == 1 or self.digest_every == 1)
        if self.phase in _FLYING_FORMATION:
            self.stats.add_part("bus_publish", time.thread_time() - started_cpu_s)


_FLYING_FORMATION = frozenset({Phase.FORMATION, Phase.CONVERGED, Phase.HOLDING})

_PHASE_STEPS = {
    Phase.CONNECT: Agent._step_connect,
    Phase.WAIT_HEALTHY: Agent._step_wait_healthy,
    Phase.ARM: Agent._step_arm,
    Phase.TAKEOFF: Agent._step_takeoff,
    Phase.OFFBOARD: Agent._step_offboard,
    Phase.BARRIER: Agent._step_barrier,
    Phase.FORMATION: Agent._step_formation,
    Phase.CONVERGED: Agent._step_converged,
    Phase.HOLDING: Agent._step_holding,
    Phase.LANDING: Agent._step_landing,
    Phase.LANDED: Agent._step_done,
    Phase.ABORTED: Agent._step_done,
}
