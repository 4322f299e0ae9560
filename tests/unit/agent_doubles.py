"""Test doubles of the agent's two transport boundaries, for ``test_agent_phases.py``.

``ScriptedVehicle`` stands for the ``VehicleLink`` (a PX4 vehicle behind MAVLink) and
``FakePeers`` for the ``PeerBus`` (the other agents behind Zenoh). Neither replaces code under
test: the ``Agent`` runs unchanged on top of them. Both are driven by a ``ManualClock``: no
sockets, threads or sleeps.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, replace

import numpy as np

from swarmlink.clock import ManualClock
from swarmlink.geo import GeodeticPoint, LocalFrameMap, geodetic_from_ned
from swarmlink.messages import AgentState, encode_state
from swarmlink.transport.vehicle_link import (
    CommandHandle,
    CommandResult,
    FlightMode,
    LandedState,
    TelemetryState,
    VehicleTelemetry,
)
from swarmlink.transport.zenoh_bus import DROP_REASONS, ReceivedState

__all__ = ["Call", "FakePeers", "ScriptedVehicle"]

#: Modes PX4 cannot arm in without an RC (there is none here).
_NEEDS_RC = frozenset({FlightMode.MANUAL, FlightMode.ALTCTL, FlightMode.POSCTL,
                       FlightMode.STABILIZED, FlightMode.ACRO})
_STANDBY, _ACTIVE, _UNINIT = 3, 4, 0  # MAV_STATE


@dataclass(frozen=True)
class Call:
    """One call the agent made on the vehicle link, at ``t_s`` on the manual clock."""

    t_s: float
    name: str
    args: tuple[object, ...] = ()
    result: CommandResult | None = None


class ScriptedVehicle:
    """Stands for the vehicle link: a minimal PX4 multicopter, stepped by ``poll(now_s)``.

    PX4 rules it keeps: it boots disarmed on the ground in HOLD (STANDBY); arming is refused in
    a mode that needs RC and in the air; a take-off (only when armed) climbs in TAKEOFF at
    ``climb_m_s`` and, at the altitude, reports IN_AIR in HOLD; OFFBOARD is accepted only with
    a setpoint stream running (>= 2 setpoints, the newest at most 0.5 s old) and is left for
    HOLD (the offboard-loss failsafe) when setpoints stop for ``offboard_loss_s``, and entered
    again at the first setpoint after that (PX4's offboard loss is a mode fallback that clears
    with its condition; ``offboard_loss_latches`` keeps the Hold, as an autopilot whose estimate
    stays invalid does) unless a mode was asked for meanwhile; LAND
    descends at ``land_m_s`` (landed state LANDING) and at the ground reports ON_GROUND and
    disarms (the land detector); a disarm is refused in the air unless forced.

    Knobs a test turns: ``silent`` (no HEARTBEAT, nothing at all); ``frozen`` (no more
    LOCAL_POSITION_NED: position, velocity and their stamp stay as they were: stale telemetry);
    ``answers_origin`` (the origin becomes known on ``request_message_intervals``); ``refuse``
    (command names answered DENIED); ``descends`` (False: LAND hovers forever);
    ``detects_landing`` (False: the land detector never fires: at the ground PX4 still says it
    is landing, armed, the stall; on the ground it stays armed); ``preflight_ok`` (False:
    UNINIT, not ready to arm); ``arm_verdict_later`` (an arm is answered, and takes effect,
    only when the test calls ``answer_arm``); ``response_s`` (> 0: its velocity follows an
    OFFBOARD setpoint as a first-order lag of that time constant); ``land_slide_s`` (> 0:
    AUTO.LAND brakes the horizontal velocity it came in with as a first-order lag of that time
    constant instead of at once, so a vehicle that enters it moving slides ``speed x
    land_slide_s`` on: PX4's land mode brakes on its own jerk-limited trajectory and flies back
    to where it began, about 1 m from 0.45 m/s on PX4 SITL).

    Every call is kept in ``calls`` and every setpoint in ``setpoints`` as (time, velocity).
    Positions live in the vehicle's local NED frame about its home (``home_ned_m`` of the
    mission frame, on the ground) and reach the agent mapped as the real links map them.
    """

    def __init__(self, clock: ManualClock, mission_origin: GeodeticPoint, *,
                 home_ned_m: Sequence[float] = (0.0, 0.0, 0.0), climb_m_s: float = 2.5,
                 land_m_s: float = 1.0, offboard_loss_s: float = 1.0) -> None:
        self.clock = clock
        self.home = geodetic_from_ned(np.array(home_ned_m, dtype=np.float64), mission_origin)
        self._frame_map = LocalFrameMap(self.home, mission_origin)
        self.state = TelemetryState(local_pos=np.zeros(3), vel=np.zeros(3), yaw_rad=0.0,
                                    mode=FlightMode.HOLD, landed=LandedState.ON_GROUND)
        self.climb_m_s, self.land_m_s, self.offboard_loss_s = climb_m_s, land_m_s, offboard_loss_s
        self.silent = False
        self.frozen = False
        self.offboard_loss_latches = False
        self._offboard_lost = False
        self.answers_origin = True
        self.refuse: set[str] = set()
        self.descends = True
        self.detects_landing = True
        self.preflight_ok = True
        self.arm_verdict_later = False
        self.pending_arm: tuple[CommandHandle, bool] | None = None
        self.velocity_error = np.zeros(3)
        """What its velocity estimate reads above its true velocity in OFFBOARD [m/s; NED]."""
        self.position_error = np.zeros(3)
        """What its position estimate reads above its true position [m; local NED]."""
        self.response_s = 0.0
        self.land_slide_s = 0.0
        self.calls: list[Call] = []
        self.setpoints: list[tuple[float, tuple[float, ...]]] = []
        self._takeoff_down_m = 0.0
        self._last_poll_s: float | None = None
        self._sent_pos, self._sent_vel = self.state.local_pos, self.state.vel

    def airborne(self, down_m: float = -5.0, mode: FlightMode = FlightMode.HOLD) -> ScriptedVehicle:
        """Make it a vehicle already flying, armed, ``down_m`` in its local frame (take-over)."""
        s = self.state
        s.local_pos, s.armed, s.landed, s.mode = np.array([0.0, 0.0, down_m]), True, LandedState.IN_AIR, mode
        return self

    # -- what the test reads

    def called(self, name: str) -> list[Call]:
        """The calls named ``name``, in order."""
        return [c for c in self.calls if c.name == name]

    def setpoints_between(self, t0_s: float, t1_s: float) -> list[tuple[float, tuple[float, ...]]]:
        """Setpoints sent at t0_s <= t < t1_s."""
        return [sp for sp in self.setpoints if t0_s <= sp[0] < t1_s]

    # -- VehicleLink

    @property
    def setpoints_sent(self) -> int:
        return len(self.setpoints)

    @property
    def drops(self) -> dict[str, int]:
        return {}

    @property
    def telemetry(self) -> VehicleTelemetry:
        """What the link heard: position and velocity as of the last LOCAL_POSITION_NED sent."""
        return replace(self.state, local_pos=self._sent_pos, vel=self._sent_vel).snapshot()

    def link_up(self, now_s: float) -> bool:
        return now_s - self.state.heartbeat_s < 3.0

    def poll(self, now_s: float) -> None:
        """Step the vehicle to ``now_s`` and send telemetry (stamped ``now_s``) unless muted."""
        dt = 0.0 if self._last_poll_s is None else max(now_s - self._last_poll_s, 0.0)
        self._last_poll_s = now_s
        self._fly(now_s, dt)
        s = self.state
        s.system_status = _ACTIVE if s.armed else (_STANDBY if self.preflight_ok else _UNINIT)
        if not self.silent:
            s.heartbeat_s = s.updated_s = now_s
            if not self.frozen:
                s.position_s, self._sent_vel = now_s, s.vel
                self._sent_pos = s.local_pos + self.position_error

    def _fly(self, now_s: float, dt: float) -> None:
        s = self.state
        pos, vel = s.local_pos.copy(), np.zeros(3)
        if (s.armed and self._offboard_lost and s.mode is FlightMode.HOLD
                and not self.offboard_loss_latches and self.setpoints
                and now_s - self.setpoints[-1][0] <= self.offboard_loss_s):
            s.mode = FlightMode.OFFBOARD  # the setpoints are back: so is the user's Offboard
        if s.mode is not FlightMode.HOLD:
            self._offboard_lost = False
        if s.armed and s.mode is FlightMode.TAKEOFF:
            pos[2] = max(pos[2] - self.climb_m_s * dt, self._takeoff_down_m)
            if pos[2] <= self._takeoff_down_m:
                s.mode, s.landed = FlightMode.HOLD, LandedState.IN_AIR
            else:
                s.landed, vel[2] = LandedState.TAKEOFF, -self.climb_m_s
        elif s.armed and s.mode is FlightMode.OFFBOARD:
            if not self.setpoints or now_s - self.setpoints[-1][0] > self.offboard_loss_s:
                s.mode = FlightMode.HOLD  # the offboard-loss failsafe, COM_OBL_RC_ACT = Hold
                self._offboard_lost = True
            elif len(self.setpoints[-1][1]) == 3:
                # PX4 flies its velocity *estimate* to the setpoint: truly it moves at the
                # setpoint less the estimate's error.
                vel = np.array(self.setpoints[-1][1], dtype=np.float64)
                if self.response_s > 0.0:
                    vel = s.vel + (vel - s.vel) * min(dt / self.response_s, 1.0)
                pos = pos + dt * (vel - self.velocity_error)
                pos[2] = min(pos[2], 0.0)
        elif s.armed and s.mode is FlightMode.LAND:
            if self.land_slide_s > 0.0 and s.landed is not LandedState.ON_GROUND:
                vel[:2] = s.vel[:2] * max(1.0 - dt / self.land_slide_s, 0.0)
                pos[:2] = pos[:2] + dt * vel[:2]
            if self.descends and pos[2] < 0.0:
                pos[2], vel[2] = min(pos[2] + self.land_m_s * dt, 0.0), self.land_m_s
            if pos[2] >= 0.0 and self.detects_landing:
                s.landed, s.armed, vel = LandedState.ON_GROUND, False, np.zeros(3)
            elif s.landed is not LandedState.ON_GROUND:
                s.landed = LandedState.LANDING
        s.local_pos, s.vel = pos, vel

    def _answer(self, name: str, ok: bool, *args: object,
                refused: CommandResult = CommandResult.DENIED) -> CommandHandle:
        result = CommandResult.ACCEPTED if ok and name not in self.refuse else refused
        self.calls.append(Call(self.clock.monotonic_s(), name, args, result))
        handle = CommandHandle(name)
        handle._finish(result)
        return handle

    def request_message_intervals(self) -> CommandHandle:
        if self.answers_origin and not self.silent:
            self.state.frame_map = self._frame_map
        return self._answer("request_message_intervals", True)

    def configure_failsafe(self) -> CommandHandle:
        return self._answer("configure_failsafe", True)

    def arm(self) -> CommandHandle:
        s = self.state
        ok = s.landed is LandedState.ON_GROUND and self.preflight_ok and s.mode not in _NEEDS_RC
        if self.arm_verdict_later:
            # The command is on its way: PX4 answers (and arms) when ``answer_arm`` says so.
            self.calls.append(Call(self.clock.monotonic_s(), "arm"))
            self.pending_arm = (CommandHandle("arm"), ok)
            return self.pending_arm[0]
        handle = self._answer("arm", ok)
        s.armed = s.armed or handle.ok
        return handle

    def answer_arm(self) -> None:
        """PX4 answers the arm in flight (``arm_verdict_later``): it arms if it may."""
        assert self.pending_arm is not None, "no arm in flight"
        handle, ok = self.pending_arm
        self.pending_arm = None
        self.state.armed = self.state.armed or ok
        handle._finish(CommandResult.ACCEPTED if ok else CommandResult.DENIED)

    def disarm(self, force: bool = False) -> CommandHandle:
        s = self.state
        handle = self._answer("disarm", force or s.landed is LandedState.ON_GROUND, force,
                              refused=CommandResult.TEMPORARILY_REJECTED)
        if handle.ok:
            s.armed, s.landed, s.vel = False, LandedState.ON_GROUND, np.zeros(3)
        return handle

    def takeoff(self, alt_amsl_m: float | None = None) -> CommandHandle:
        s = self.state
        handle = self._answer("takeoff", s.armed and alt_amsl_m is not None, alt_amsl_m)
        if handle.ok:
            assert alt_amsl_m is not None
            self._takeoff_down_m = self.home.alt_m - alt_amsl_m
            s.mode = FlightMode.TAKEOFF
        return handle

    def start_offboard(self, now_s: float | None = None) -> CommandHandle:
        now = self.clock.monotonic_s() if now_s is None else now_s
        streaming = len(self.setpoints) >= 2 and now - self.setpoints[-1][0] <= 0.5
        handle = self._answer("start_offboard", streaming, now_s)
        if handle.ok:
            self.state.mode = FlightMode.OFFBOARD
        return handle

    def hold(self) -> CommandHandle:
        handle = self._answer("hold", True)
        self._offboard_lost = self._offboard_lost and not handle.ok  # the user's mode now
        if handle.ok:
            self.state.mode = FlightMode.HOLD
        return handle

    def land(self) -> CommandHandle:
        handle = self._answer("land", True)
        if handle.ok and self.state.armed:
            self.state.mode = FlightMode.LAND
        return handle

    def send_velocity_ned(self, vel_mission_ned_m_s: np.ndarray) -> bool:
        """Keeps the velocity."""
        v = tuple(float(x) for x in vel_mission_ned_m_s)
        assert len(v) == 3 and all(map(math.isfinite, v)), v
        self.setpoints.append((self.clock.monotonic_s(), v))
        return True

    def send_body_velocity(self, forward_m_s: float, vertical_m_s: float, yaw_rate_rad_s: float,
                           right_m_s: float = 0.0) -> bool:
        self.setpoints.append((self.clock.monotonic_s(), (forward_m_s, vertical_m_s, yaw_rate_rad_s, right_m_s)))
        return True

    def close(self) -> None:
        self.calls.append(Call(self.clock.monotonic_s(), "close"))


class FakePeers:
    """Stands for the agent's ``PeerBus``: the other agents as the Zenoh bus would report them.

    ``received`` holds the newest ``ReceivedState`` per sender (``received_monotonic_s`` on the
    manual clock); a test sets it with ``hear``, or with ``keep_sending``, which re-hears that
    sender (seq + 1, received now) at every ``tick(now_s)``, as a live agent publishing each
    period; ``stop_sending`` leaves its last state to go stale. ``alive`` is the set of
    liveliness tokens present (every id at first; discard one: its token went). ``publish``
    keeps what the agent published, after checking it would pass the wire (``encode_state``)
    and carries our id, as the real bus does. ``wake`` is never set (no news between ticks), and
    ``wake_on`` / ``act_on_news`` only record their argument.
    """

    def __init__(self, agent_id: str, ids: Collection[str]) -> None:
        self.agent_id = agent_id
        self.received: dict[str, ReceivedState] = {}
        self.alive: set[str] = set(ids)
        self.wake = threading.Event()
        self.wake_ids: tuple[str, ...] = ()
        self.news_handler: Callable[[], bool] | None = None
        self.published: list[AgentState] = []
        self.digests = 0
        self.dropped: dict[str, int] = dict.fromkeys(DROP_REASONS, 0)
        self.sending: set[str] = set()

    def hear(self, sender: str, now_s: float, *, phase: str, pos_ned_m: Sequence[float],
             v_share: float = 0.0, degraded: bool = False) -> None:
        """A state from ``sender`` arrives at ``now_s``."""
        old = self.received.get(sender)
        state = AgentState(sender=sender, seq=old.state.seq + 1 if old else 1, stamp_s=1.7e9 + now_s,
                           phase=phase, pos_ned_m=tuple(float(x) for x in pos_ned_m),  # type: ignore[arg-type]
                           vel_ned_m_s=(0.0, 0.0, 0.0), yaw_rad=0.0, v_share=v_share,
                           degraded=degraded)
        self.received[sender] = ReceivedState(state, now_s)

    def keep_sending(self, sender: str, now_s: float, **fields: object) -> None:
        """Have ``sender`` publish every tick from now on; ``fields`` change its state (phase,
        pos_ned_m, v_share, degraded), the rest stays as last heard."""
        old = self.received.get(sender)
        base = ({"phase": old.state.phase, "pos_ned_m": old.state.pos_ned_m,
                 "v_share": old.state.v_share, "degraded": old.state.degraded} if old else {})
        base.update(fields)
        self.hear(sender, now_s, **base)  # type: ignore[arg-type]
        self.sending.add(sender)

    def stop_sending(self, sender: str) -> None:
        """``sender`` falls silent: its last state stays and ages."""
        self.sending.discard(sender)

    def tick(self, now_s: float) -> None:
        """Every sending peer's state arrives again at ``now_s``."""
        for sender in self.sending:
            old = self.received[sender].state
            self.received[sender] = ReceivedState(
                replace(old, seq=old.seq + 1, stamp_s=1.7e9 + now_s), now_s)

    # -- what the agent uses of a PeerBus

    def snapshot(self) -> dict[str, ReceivedState]:
        return dict(self.received)

    def states(self, senders: Sequence[str]) -> dict[str, ReceivedState]:
        return {vid: self.received[vid] for vid in senders if vid in self.received}

    def alive_ids(self) -> frozenset[str]:
        return frozenset(self.alive)

    def wake_on(self, senders: Collection[str]) -> None:
        self.wake_ids = tuple(senders)

    def act_on_news(self, handler: Callable[[], bool] | None) -> None:
        self.news_handler = handler

    def publish(self, state: AgentState, *, digest: bool = False) -> None:
        if state.sender != self.agent_id:
            raise ValueError(f"state.sender must be {self.agent_id!r}; got {state.sender!r}")
        encode_state(state)  # raises on a state that breaks a wire rule
        self.published.append(state)
        self.digests += digest

    @property
    def published_phases(self) -> list[str]:
        """The phases the agent published, each run of equal ones once."""
        out: list[str] = []
        for s in self.published:
            if not out or out[-1] != s.phase:
                out.append(s.phase)
        return out
