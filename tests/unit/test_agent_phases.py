"""The agent's flight state machine (``swarmlink/agent.py``, ``swarmlink/phases.py``), phase by phase.

The ``Agent`` runs unchanged over two doubles of its transports (``agent_doubles.py``): a
``ScriptedVehicle`` for the PX4 vehicle link and ``FakePeers`` for the Zenoh bus, all on a
``ManualClock``. Each test flies vehicle r2 of ``missions/paper-fig3.yaml`` (its start is its
target; r1 and r3 are the fake peers) and asserts the exact sequence of phases it entered.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from agent_doubles import FakePeers, ScriptedVehicle
from swarmlink.agent import Agent
from swarmlink.clock import ManualClock
from swarmlink.formation_step import hold_gain_per_s
from swarmlink.geo import GeodeticPoint
from swarmlink.mission import Mission, load_mission
from swarmlink.phases import (
    CONVERGED_CANCEL_AFTER_S,
    CONVERGED_HYSTERESIS,
    LANDING_REST_SPEED_M_S,
    LANDING_SPOT_TIMEOUT_S,
    LANDING_SPOT_TOLERANCE_M,
    LANDING_STALL_HEIGHT_M,
    LANDING_STALL_S,
    TRANSITIONS,
    AgentTimeouts,
    IllegalTransition,
    Phase,
    landing_allowance_s,
)
from swarmlink.transport.vehicle_link import FlightMode, LandedState

FIG3 = Path(__file__).resolve().parents[2] / "missions" / "paper-fig3.yaml"
ME = "r2"
FAST = AgentTimeouts(connect_s=1.0, healthy_s=1.0, arm_s=1.0, takeoff_s=10.0, offboard_s=1.0,
                     barrier_s=10.0)
EPS = 1e-6

P = Phase
PRE = [P.CONNECT, P.WAIT_HEALTHY, P.ARM, P.TAKEOFF, P.OFFBOARD, P.BARRIER]
"""The phases from start-up to the barrier of a vehicle on the ground."""


def variant(tmp_path: Path, *edits: tuple[str, str]) -> Mission:
    """paper-fig3 with text edits (each ``old`` must occur), loaded as a mission file."""
    text = FIG3.read_text()
    for old, new in edits:
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / "variant.yaml"
    path.write_text(text)
    return load_mission(path)


HOLD_ON_CONVERGED = ("convergence: {tolerance: 0.01, timeout_s: 120}",
                     "convergence: {tolerance: 0.01, timeout_s: 120, hold_s: 10}\non_converged: hold")


def is_zero(setpoint: tuple[float, ...]) -> bool:
    """A hover setpoint: zero velocity."""
    return all(x == 0.0 for x in setpoint)


def braked(setpoints: list[tuple[float, tuple[float, ...]]], at_s: float) -> bool:
    """Exactly one setpoint at ``at_s``, and it is a hover."""
    return len(setpoints) == 1 and setpoints[0][0] == at_s and is_zero(setpoints[0][1])


class Rig:
    """One agent over its two doubles, ticked at the mission's rate on a manual clock.

    Every transition ``Agent._enter`` makes is recorded (with its time and reason) in
    ``transitions``, so a test sees each phase even when two happen within one tick.
    """

    def __init__(self, mission: Mission | None = None, *, timeouts: AgentTimeouts = FAST,
                 ground_down_m: float = 0.0, velocity_bias_correction: bool = False) -> None:
        mission = mission if mission is not None else load_mission(FIG3)
        # The phases are the subject here; the setpoint's velocity-bias correction has its own
        # tests (test_velocity_bias.py) and would add this double's float dust to every hover.
        self.mission = dataclasses.replace(mission, control=dataclasses.replace(
            mission.control, velocity_bias_correction=velocity_bias_correction))
        o = self.mission.origin
        assert o is not None
        self.clock = ManualClock()
        spec = self.mission.vehicles[self.mission.index_of(ME)]
        self.vehicle = ScriptedVehicle(self.clock, GeodeticPoint(o.lat_deg, o.lon_deg, o.alt_m),
                                       home_ned_m=(spec.start_ned_m[0], spec.start_ned_m[1], ground_down_m))
        self.peers = FakePeers(ME, self.mission.ids)
        self.agent = Agent(self.mission, ME, self.vehicle, self.peers, self.clock,  # type: ignore[arg-type]
                           origin_alt_m=o.alt_m, timeouts=timeouts)
        self.dt = self.agent.dt_s
        self.transitions: list[tuple[float, Phase, Phase, str]] = []
        self.hooks: list[Callable[[float], None]] = []
        enter = self.agent._enter

        def spy(phase: Phase, now_s: float, why: str = "") -> None:
            before = self.agent.phase
            enter(phase, now_s, why)
            if self.agent.phase is not before:
                self.transitions.append((now_s, before, self.agent.phase, why))

        self.agent._enter = spy  # type: ignore[method-assign]

    # -- reading

    @property
    def now(self) -> float:
        return self.clock.monotonic_s()

    @property
    def phases(self) -> list[Phase]:
        return [P.CONNECT] + [t[2] for t in self.transitions]

    def entered(self, phase: Phase) -> float:
        """When the agent (first) entered ``phase``."""
        return next(t for t, _, new, _ in self.transitions if new is phase)

    def story(self) -> str:
        return "; ".join(f"{t:.2f} {a.value}->{b.value} ({why})" for t, a, b, why in self.transitions)

    def place(self, sender: str, where: str) -> tuple[float, float, float]:
        spec = self.mission.vehicles[self.mission.index_of(sender)]
        pos = spec.start_ned_m if where == "start" else spec.target_ned_m
        assert pos is not None
        return (float(pos[0]), float(pos[1]), float(pos[2]))

    def peer(self, sender: str, where: str = "target", phase: str = "formation", **fields: object) -> None:
        """``sender`` publishes every tick from now on, at its start or target."""
        self.peers.keep_sending(sender, self.now, phase=phase, pos_ned_m=self.place(sender, where), **fields)

    # -- driving

    def tick(self) -> None:
        """One control period: the peers publish, the agent ticks, the clock moves on."""
        now = self.now
        for hook in self.hooks:
            hook(now)
        self.peers.tick(now)
        self.agent.tick(now)
        self.clock.advance(self.dt)

    def run_until(self, predicate: Callable[[], bool], max_s: float, what: str = "") -> float:
        """Tick until ``predicate()`` holds (checked before each tick); returns the time then."""
        for _ in range(math.ceil(max_s / self.dt) + 1):
            if predicate():
                return self.now
            self.tick()
        pytest.fail(f"not {what or 'done'} within {max_s:g} s: phases {self.story()}; "
                    f"failure {self.agent.failure!r}")

    def run_to(self, phase: Phase, max_s: float = 30.0) -> float:
        return self.run_until(lambda: self.agent.phase is phase, max_s, f"in {phase.value}")

    def run_for(self, seconds: float) -> None:
        for _ in range(round(seconds / self.dt)):
            self.tick()

    def finish(self, max_s: float = 40.0) -> float:
        return self.run_until(lambda: self.agent.done, max_s, "done")

    def stop(self, reason: str = "test") -> None:
        self.agent.request_stop(reason)


def converged_rig(mission: Mission) -> Rig:
    """r2 converged: the peers in formation at their targets, r2 at its own (V ~ 0)."""
    rig = Rig(mission)
    rig.peer("r1")
    rig.peer("r3")
    rig.run_to(P.CONVERGED)
    assert rig.phases == PRE + [P.FORMATION, P.CONVERGED], rig.story()
    return rig


def formation_rig() -> Rig:
    """r2 in formation that cannot converge: r3 still at its start (r2's command is not zero)
    and the peers' shares keep V far above the tolerance."""
    rig = Rig()
    rig.peer("r1", v_share=1.0)
    rig.peer("r3", "start", v_share=1.0)
    rig.run_to(P.FORMATION)
    rig.run_for(1.0)
    assert rig.phases == PRE + [P.FORMATION], rig.story()
    return rig


def in_barrier(rig: Rig) -> Rig:
    """r2 held at the barrier: r1 at the start, r3 still taking off (barrier_s is 10 s)."""
    rig.peer("r1", "start", phase="barrier")
    rig.peer("r3", "start", phase="takeoff")
    rig.run_to(P.BARRIER)
    return rig


def speed(v: tuple[float, ...]) -> float:
    return float(np.linalg.norm(v[:3]))


# ---------------------------------------------------------------------------- 1. happy path


def test_happy_path_enters_every_phase_in_order_and_lands():
    rig = Rig()
    rig.peer("r1", "start", phase="barrier")
    rig.peer("r3", "start", phase="barrier")

    def glide(now_s: float) -> None:  # once the swarm flies, the peers fly to their targets
        if rig.agent.phase is not P.FORMATION:
            return
        for vid in ("r1", "r3"):
            pos = np.array(rig.peers.received[vid].state.pos_ned_m)
            to = np.array(rig.place(vid, "target")) - pos
            step = to if np.linalg.norm(to) <= 4.0 * rig.dt else to / np.linalg.norm(to) * 4.0 * rig.dt
            rig.peers.keep_sending(vid, now_s, phase="formation", pos_ned_m=pos + step,
                                   v_share=float(np.dot(to - step, to - step)))

    rig.hooks.append(glide)
    rig.finish(max_s=40.0)

    expected = PRE + [P.FORMATION, P.CONVERGED, P.LANDING, P.LANDED]
    a = rig.agent
    assert rig.phases == expected, rig.story()
    # Nothing is published before the position is known, then every phase is.
    assert rig.peers.published_phases == [p.value for p in expected[1:]]
    assert (a.failure, a.exit_code, a.forced_disarm) == (None, 0, False)
    summary = a.summary()
    started = summary["phase_started_s"]
    assert isinstance(started, dict) and list(started) == [p.value for p in expected]
    assert (summary["final_phase"], summary["exit_code"]) == ("landed", 0)
    assert summary["setpoints"] == rig.vehicle.setpoints_sent > 0
    # It flew the formation (the peers' glide pulled it off its target) before converging ...
    assert rig.entered(P.CONVERGED) - rig.entered(P.FORMATION) > 1.0
    # ... held it for hold_s, then landed.
    assert rig.entered(P.LANDING) - rig.entered(P.CONVERGED) == pytest.approx(a.hold_s, abs=rig.dt + EPS)
    v = rig.vehicle
    assert [c.name for c in v.calls if c.name != "request_message_intervals"] == [
        "arm", "takeoff", "start_offboard", "land"]
    assert all(c.result.value == "ACCEPTED" for c in v.calls)  # type: ignore[union-attr]
    assert v.called("takeoff")[0].args == (pytest.approx(493.0),)  # 5 m above the 488 m origin
    start = v.called("start_offboard")[0].t_s
    assert len([sp for sp in v.setpoints if sp[0] <= start]) >= 2  # PX4 wants a stream first
    assert not v.state.armed and v.state.landed is LandedState.ON_GROUND


def test_on_converged_hold_holds_until_stopped_then_lands(tmp_path):
    rig = converged_rig(variant(tmp_path, HOLD_ON_CONVERGED))
    rig.run_to(P.HOLDING, max_s=11.0)
    assert rig.entered(P.HOLDING) - rig.entered(P.CONVERGED) == pytest.approx(10.0, abs=rig.dt + EPS)
    rig.run_for(5.0)
    assert rig.agent.phase is P.HOLDING  # no end of its own
    stop_s = rig.now
    rig.stop("operator")
    rig.finish()
    assert rig.phases == PRE + [P.FORMATION, P.CONVERGED, P.HOLDING, P.LANDING, P.LANDED], rig.story()
    assert rig.entered(P.LANDING) == stop_s
    assert braked(rig.vehicle.setpoints_between(stop_s, stop_s + EPS), stop_s)
    assert (rig.agent.failure, rig.agent.exit_code) == (None, 0)


# ---------------------------------------------------------------------------- 2. converged band


def test_converged_survives_a_noisy_sample_and_v_inside_the_band(tmp_path):
    rig = converged_rig(variant(tmp_path, HOLD_ON_CONVERGED))
    tol = rig.agent.tolerance
    rig.run_for(0.5)
    rig.peer("r1", v_share=100 * tol)  # one sample far above the band
    rig.tick()
    rig.peer("r1", v_share=0.0)
    rig.run_for(1.0)
    # Above the band for just under CONVERGED_CANCEL_AFTER_S (the last such sample one tick short)
    rig.peer("r1", v_share=CONVERGED_HYSTERESIS * tol * 1.5)
    rig.run_for(CONVERGED_CANCEL_AFTER_S)
    rig.peer("r1", v_share=0.0)
    rig.run_for(1.0)
    # Above the tolerance but inside the band, for long
    rig.peer("r1", v_share=(CONVERGED_HYSTERESIS - 0.5) * tol)
    rig.run_for(4.0)
    assert rig.phases == PRE + [P.FORMATION, P.CONVERGED], rig.story()
    assert rig.now - rig.entered(P.CONVERGED) < 10.0  # all of it within the hold


def test_converged_returns_to_formation_when_v_stays_above_the_band(tmp_path):
    rig = converged_rig(variant(tmp_path, HOLD_ON_CONVERGED))
    tol = rig.agent.tolerance
    rig.run_for(0.5)
    above_s = rig.now
    rig.peer("r1", v_share=CONVERGED_HYSTERESIS * tol * 1.5)
    rig.run_to(P.FORMATION, max_s=2.0)
    waited = rig.transitions[-1][0] - above_s
    assert CONVERGED_CANCEL_AFTER_S - EPS <= waited <= CONVERGED_CANCEL_AFTER_S + rig.dt + EPS
    rig.run_for(1.0)
    assert rig.agent.phase is P.FORMATION  # V is above the tolerance: no convergence
    rig.peer("r1", v_share=0.0)
    rig.run_to(P.CONVERGED, max_s=1.0)
    assert rig.phases == PRE + [P.FORMATION, P.CONVERGED, P.FORMATION, P.CONVERGED], rig.story()
    # The exit line tells the convergence that held from the first one (the run's held_time_s).
    summary = rig.agent.summary()
    into_converged = [t for t, _, to, *_ in rig.transitions if to is P.CONVERGED]
    assert summary["phase_entries"]["converged"] == 2
    assert summary["phase_entries"]["formation"] == 2
    held_after_s = summary["phase_last_started_s"]["converged"] - summary["phase_started_s"]["converged"]
    assert held_after_s == pytest.approx(into_converged[1] - into_converged[0], abs=1e-3)


def test_an_agent_joins_a_neighbours_convergence_while_v_is_inside_the_band(tmp_path):
    # V hovers above the tolerance, inside the band: r2 alone never converges ...
    rig = Rig(variant(tmp_path, HOLD_ON_CONVERGED))
    tol = rig.agent.tolerance
    rig.peer("r1", v_share=(CONVERGED_HYSTERESIS - 1.0) * tol)
    rig.peer("r3")
    rig.run_to(P.FORMATION)
    rig.run_for(2.0)
    assert rig.phases == PRE + [P.FORMATION], rig.story()
    # ... until r3, which caught V below it, says it converged: r2 agrees at once.
    rig.peer("r3", phase="converged")
    said_s = rig.now
    rig.run_to(P.CONVERGED, max_s=2 * rig.dt)
    assert rig.entered(P.CONVERGED) - said_s <= rig.dt + EPS
    assert "r3 converged" in rig.transitions[-1][3], rig.story()
    # Above the band a neighbour's word is not enough.
    rig = Rig(variant(tmp_path, HOLD_ON_CONVERGED))
    rig.peer("r1", v_share=(CONVERGED_HYSTERESIS + 1.0) * tol)
    rig.peer("r3", phase="converged")
    rig.run_to(P.FORMATION)
    rig.run_for(2.0)
    assert rig.phases == PRE + [P.FORMATION], rig.story()


def test_converged_returns_to_formation_at_once_when_a_neighbour_goes_stale(tmp_path):
    rig = converged_rig(variant(tmp_path, HOLD_ON_CONVERGED))
    rig.run_for(0.5)
    gone_s = rig.now
    rig.peers.alive.discard("r1")  # its liveliness token went: stale now
    rig.tick()
    assert rig.transitions[-1][:3] == (gone_s, P.CONVERGED, P.FORMATION), rig.story()
    assert "unknown" in rig.transitions[-1][3]
    rig.peers.alive.add("r1")
    rig.run_to(P.CONVERGED, max_s=1.0)
    # ... and by age: r3 falls silent; stale once its last state is older than stale_after_s.
    rig.run_for(0.5)
    last_heard_s = rig.peers.received["r3"].received_monotonic_s
    rig.peers.stop_sending("r3")
    rig.run_to(P.FORMATION, max_s=2.0)
    waited = rig.transitions[-1][0] - last_heard_s
    stale_after_s = rig.mission.network.stale_after_s
    assert stale_after_s < waited <= stale_after_s + rig.dt + EPS
    assert rig.phases == PRE + [P.FORMATION, P.CONVERGED, P.FORMATION, P.CONVERGED, P.FORMATION]


# ---------------------------------------------------------------------------- 3. barrier


@pytest.mark.parametrize("r3", ["never heard", "still taking off", "at the start but silent"])
def test_barrier_timeout_fails_and_lands_naming_the_missing_vehicle(r3):
    rig = Rig(timeouts=AgentTimeouts(barrier_s=2.0))
    rig.peer("r1", "start", phase="barrier")
    if r3 == "still taking off":
        rig.peer("r3", "start", phase="takeoff")
    elif r3 == "at the start but silent":
        rig.peers.hear("r3", 0.0, phase="barrier", pos_ned_m=rig.place("r3", "start"))
    rig.finish()
    a = rig.agent
    assert rig.phases == PRE + [P.LANDING, P.LANDED], rig.story()
    assert a.failure == "barrier: r3 not at the start within 2 s"
    assert a.exit_code == 1 and a.summary()["exit_code"] == 1
    assert 2.0 < rig.entered(P.LANDING) - rig.entered(P.BARRIER) <= 2.0 + rig.dt + EPS
    assert not rig.vehicle.state.armed and rig.vehicle.state.landed is LandedState.ON_GROUND


# ---------------------------------------------------------------------------- 4. stale data


@pytest.mark.parametrize("phase", [P.BARRIER, P.FORMATION])
def test_stale_vehicle_telemetry_stops_the_setpoint_stream_until_fresh(phase):
    rig = formation_rig() if phase is P.FORMATION else in_barrier(Rig())
    rig.run_for(0.5)
    last_fresh_s = rig.vehicle.state.position_s
    freeze_s = rig.now
    rig.vehicle.frozen = True
    rig.run_for(1.0)
    thaw_s = rig.now
    rig.vehicle.frozen = False
    rig.run_for(1.0)
    limit_s = rig.agent.timeouts.telemetry_stale_s
    sent_while_frozen = rig.vehicle.setpoints_between(freeze_s, thaw_s)
    assert sent_while_frozen and all(t - last_fresh_s < limit_s for t, _ in sent_while_frozen)
    assert rig.vehicle.setpoints_between(last_fresh_s + limit_s, thaw_s) == []
    # Streaming again from the first fresh tick, one setpoint a tick.
    resumed = [t for t, _ in rig.vehicle.setpoints_between(thaw_s, rig.now)]
    assert resumed[0] == thaw_s and len(resumed) == round(1.0 / rig.dt)
    assert rig.phases[-1] is phase and rig.agent.failure is None, rig.story()
    assert rig.vehicle.state.mode is FlightMode.OFFBOARD  # the gap was shorter than PX4's loss timeout


def test_stale_neighbour_in_formation_makes_the_agent_hover_then_resume():
    rig = formation_rig()
    assert speed(rig.vehicle.setpoints[-1][1]) > 0.1 and not rig.peers.published[-1].degraded
    last_heard_s = rig.peers.received["r1"].received_monotonic_s
    rig.peers.stop_sending("r1")
    rig.run_for(1.5)
    stale_after_s = rig.mission.network.stale_after_s
    fresh = rig.vehicle.setpoints_between(last_heard_s, last_heard_s + stale_after_s + EPS)
    stale = rig.vehicle.setpoints_between(last_heard_s + stale_after_s + EPS, rig.now)
    assert all(speed(v) > 0.1 for _, v in fresh)
    # Held where it was when r1 went stale: on this exact double the hold has nothing to
    # correct, so it asks for float dust and the vehicle stays put.
    assert stale and all(speed(v) < 1e-6 for _, v in stale)
    held = rig.vehicle.state.local_pos.copy()
    rig.run_for(1.0)
    assert np.linalg.norm(rig.vehicle.state.local_pos - held) < 1e-6
    assert rig.peers.published[-1].degraded and rig.agent.degraded
    back_s = rig.now
    rig.peer("r1", v_share=1.0)
    rig.run_for(0.5)
    assert all(speed(v) > 0.1 for _, v in rig.vehicle.setpoints_between(back_s, rig.now))
    assert not rig.peers.published[-1].degraded
    assert [s.degraded for s in rig.peers.published].count(True) == round((back_s - stale[0][0]) / rig.dt)
    assert rig.phases == PRE + [P.FORMATION], rig.story()


# ---------------------------------------------------------------------------- 5. take-over


@pytest.mark.parametrize("mode", [FlightMode.HOLD, FlightMode.POSCTL])
def test_take_over_of_an_airborne_vehicle_skips_arming_and_take_off(mode):
    rig = Rig()
    rig.vehicle.airborne(down_m=-5.0, mode=mode)
    in_barrier(rig)
    rig.run_for(1.0)
    assert rig.phases == [P.CONNECT, P.WAIT_HEALTHY, P.OFFBOARD, P.BARRIER], rig.story()
    assert "already airborne" in rig.transitions[1][3]
    v = rig.vehicle
    assert v.called("arm") == [] and v.called("takeoff") == [] and v.called("hold") == []
    assert [c.result.value for c in v.called("start_offboard")] == ["ACCEPTED"]  # type: ignore[union-attr]
    assert v.state.mode is FlightMode.OFFBOARD and v.state.armed
    hover = v.setpoints[-round(1.0 / rig.dt):]  # the last second, at the barrier: hovering
    assert all(is_zero(sp) for _, sp in hover)
    assert np.diff([t for t, _ in hover]) == pytest.approx(rig.dt)  # one a tick


# ---------------------------------------------------------------------------- 6. landing


def test_landing_timeout_aborts_saying_the_vehicle_may_still_be_armed():
    rig = in_barrier(Rig(timeouts=AgentTimeouts(barrier_s=60.0, landing_s=1.0)))
    rig.vehicle.descends = False  # LAND accepted, yet it never comes down
    rig.stop()
    rig.finish(max_s=30.0)
    a = rig.agent
    assert rig.phases == PRE + [P.LANDING, P.ABORTED], rig.story()
    allowance = landing_allowance_s(5.0, 1.0)
    assert allowance - rig.dt < rig.entered(P.ABORTED) - rig.entered(P.LANDING) <= allowance + rig.dt + EPS
    assert a.failure is not None and "may still be armed" in a.failure
    assert f"not landed within {allowance:.0f} s" in a.failure
    assert a.exit_code == 1 and rig.vehicle.state.armed  # it is: the agent said so


def test_landing_stall_forces_the_disarm_and_ends_landed():
    rig = in_barrier(Rig(timeouts=AgentTimeouts(barrier_s=60.0)))
    rig.vehicle.detects_landing = False  # down, but PX4's land detector never says so
    rig.stop()
    down_s: list[float] = []
    rig.hooks.append(lambda now: down_s.append(now) if not down_s and rig.agent.phase is P.LANDING
                     and -rig.agent.tel.local_pos_ned_m[2] <= LANDING_STALL_HEIGHT_M else None)
    rig.finish(max_s=40.0)
    a = rig.agent
    assert rig.phases == PRE + [P.LANDING, P.LANDED], rig.story()
    disarms = rig.vehicle.called("disarm")
    assert [c.args for c in disarms] == [(True,)]  # one forced disarm, no plain one
    # The agent's view lags the hook by one tick: the stall counts from the tick that saw it.
    stalled_s = down_s[0] - rig.dt
    assert LANDING_STALL_S - EPS <= disarms[0].t_s - stalled_s <= LANDING_STALL_S + 1.0 + rig.dt
    assert a.forced_disarm and a.summary()["forced_disarm"] is True
    assert "forced" in rig.transitions[-1][3]
    assert (a.failure, a.exit_code) == (None, 0)


@pytest.mark.parametrize("estimate_up_m", [1.0, 2.0])
def test_a_vehicle_still_on_the_ground_with_its_estimate_up_is_disarmed_within_the_mission_error(
        estimate_up_m):
    # On PX4 SITL a vehicle sat on the ground in AUTO.LAND for 40 s, its estimate 1.1 m up and
    # still, and PX4's land detector never fired: the agent waited, and failed "not landed"
    # with the vehicle armed. Within fig3's vertical_position_error (1.25 m) of the ground and
    # no longer descending it is on the ground: the agent forces the disarm. 2 m up is beyond
    # what the mission allows the estimate: it may be flying, and is left armed (and the
    # agent says so).
    rig = in_barrier(Rig(timeouts=AgentTimeouts(barrier_s=60.0)))
    rig.vehicle.detects_landing = False
    rig.vehicle.position_error = np.array([0.0, 0.0, -estimate_up_m])
    rig.stop()
    touched: list[float] = []
    rig.hooks.append(lambda now: touched.append(now) if not touched
                     and rig.vehicle.state.local_pos[2] >= 0.0 else None)
    rig.run_until(lambda: rig.agent.done, max_s=90.0, what="done")
    a = rig.agent
    if estimate_up_m <= rig.mission.avoidance.vertical_position_error_m:
        assert rig.phases == PRE + [P.LANDING, P.LANDED], rig.story()
        disarm = rig.vehicle.called("disarm")[0]
        assert disarm.args == (True,)
        assert disarm.t_s - touched[0] <= LANDING_STALL_S + 1.0
        assert (a.failure, a.exit_code, a.forced_disarm) == (None, 0, True)
    else:
        assert rig.phases[-1] is P.ABORTED and not rig.vehicle.called("disarm"), rig.story()
        assert a.failure is not None and "may still be armed" in a.failure


# ---------------------------------------------------------------------------- 7. restarts


@pytest.mark.parametrize("airborne", [True, False])
def test_land_only_agent_lands_and_never_arms(airborne):
    rig = Rig()
    if airborne:
        rig.vehicle.airborne(down_m=-5.0)
    rig.agent.land_only = True
    rig.finish(max_s=30.0)
    v = rig.vehicle
    expected = [P.CONNECT, P.WAIT_HEALTHY] + ([P.LANDING] if airborne else []) + [P.LANDED]
    assert rig.phases == expected, rig.story()
    assert [c.name for c in v.calls if c.name != "request_message_intervals"] == (
        ["land"] if airborne else [])
    assert v.setpoints == [] and not v.state.armed and v.state.landed is LandedState.ON_GROUND
    assert (rig.agent.failure, rig.agent.exit_code) == (None, 0)


def test_restarted_agent_takes_over_a_vehicle_hovering_after_its_agent_died():
    rig = Rig()
    rig.vehicle.airborne(down_m=-5.0)
    rig.vehicle.state.local_pos = np.array([2.0, 1.0, -5.0])  # mid-flight, off its target
    # The neighbours hover in formation, degraded, since our old agent's state went stale.
    rig.peer("r1", degraded=True)
    rig.peer("r3", degraded=True)
    rig.run_to(P.FORMATION)
    assert rig.phases == [P.CONNECT, P.WAIT_HEALTHY, P.OFFBOARD, P.BARRIER, P.FORMATION], rig.story()
    rig.run_for(0.5)
    v = rig.vehicle
    assert v.called("arm") == [] and v.called("takeoff") == []
    assert speed(v.setpoints[-1][1]) > 0.5  # flying back to its place in the formation
    rig.finish(max_s=30.0)
    assert rig.phases[-4:] == [P.FORMATION, P.CONVERGED, P.LANDING, P.LANDED], rig.story()
    assert rig.agent.exit_code == 0


# ---------------------------------------------------------------------------- 8. stops


def _armed_on_ground(rig: Rig) -> bool:
    return rig.agent.phase is P.ARM and rig.vehicle.state.armed


STOPS = {
    # name: (stop once this holds, phases after the stop, calls after the stop, exit code)
    "connect": (lambda rig: True, [P.ABORTED], [], 1),
    "wait_healthy": (lambda rig: rig.agent.phase is P.WAIT_HEALTHY, [P.LANDED], [], 0),
    "arm, not armed yet": (lambda rig: rig.agent.phase is P.ARM, [P.LANDED], [], 0),
    "arm, armed on the ground": (_armed_on_ground, [P.LANDING, P.LANDED], ["land"], 0),
    "arm, armed, PX4 does not disarm": (_armed_on_ground, [P.LANDING, P.LANDED],
                                        ["land", "disarm"], 0),
    "takeoff, climbing": (lambda rig: rig.agent.phase is P.TAKEOFF
                          and rig.vehicle.state.local_pos[2] < -2.0, [P.LANDING, P.LANDED], ["land"], 0),
    "offboard": (lambda rig: rig.agent.phase is P.OFFBOARD, [P.LANDING, P.LANDED], ["land"], 0),
    "barrier": (lambda rig: rig.agent.phase is P.BARRIER, [P.LANDING, P.LANDED], ["land"], 0),
}


@pytest.mark.parametrize("where", list(STOPS))
def test_stop_in_a_pre_flight_phase_lands_or_ends_safely(where):
    when, after, calls, code = STOPS[where]
    rig = Rig()
    if where == "wait_healthy":
        rig.vehicle.preflight_ok = False  # keeps it there
    if "does not disarm" in where:
        rig.vehicle.detects_landing = False  # armed on the ground, PX4 leaves it armed
    rig.peer("r1", "start", phase="barrier")
    rig.run_until(lambda: when(rig), max_s=10.0, what=where)
    before = rig.phases
    stop_s = rig.now
    rig.stop()
    rig.finish()
    assert rig.phases == before + after, rig.story()
    assert rig.transitions[len(before) - 1][0] == stop_s  # acted on at the next tick
    a, v = rig.agent, rig.vehicle
    assert a.exit_code == code
    if where == "connect":  # the exit code 1 says why
        assert a.failure is not None and "before the vehicle was connected" in a.failure
    else:
        assert a.failure is None
    assert not v.state.armed and v.state.landed is LandedState.ON_GROUND
    assert [c.name for c in v.calls if c.t_s >= stop_s] == calls
    if before[-1] in (P.OFFBOARD, P.BARRIER):  # streaming: it brakes before AUTO.LAND
        assert braked(v.setpoints_between(stop_s, stop_s + EPS), stop_s)
    if where == "arm, not armed yet":
        assert v.called("arm") == []
    if "does not disarm" in where:  # the agent disarms (not forced) once it has waited 3 s
        assert v.called("disarm")[0].args == (False,)
        assert v.called("disarm")[0].t_s - rig.entered(P.LANDING) > 3.0


def test_a_stop_while_an_arm_is_in_flight_disarms_the_vehicle_once_it_has_armed():
    # The arm is sent, the stop comes before PX4's answer, then PX4 arms: the agent must not
    # call the vehicle landed on what it saw before, and leave it armed on the ground.
    rig = Rig()
    rig.vehicle.arm_verdict_later = True
    rig.run_until(lambda: rig.vehicle.pending_arm is not None, max_s=10.0, what="an arm in flight")
    stop_s = rig.now
    rig.stop()
    rig.run_for(0.3)
    assert rig.agent.phase is P.LANDING, rig.story()  # waits for the arm's verdict
    rig.vehicle.answer_arm()
    rig.finish()
    assert rig.phases == PRE[:3] + [P.LANDING, P.LANDED], rig.story()
    assert [c.name for c in rig.vehicle.calls if c.t_s >= stop_s] == ["disarm"]
    assert not rig.vehicle.state.armed and rig.agent.exit_code == 0 and rig.agent.failure is None


def test_enter_refuses_every_transition_not_in_the_table():
    agent = Rig().agent
    with pytest.raises(IllegalTransition, match="connect -> formation"):
        agent._enter(P.FORMATION, 0.0)
    assert agent.phase is P.CONNECT
    refused = 0
    for frm in Phase:
        for to in Phase:
            agent.phase = frm
            if to is frm:
                continue
            if to in TRANSITIONS[frm]:
                agent._enter(to, 0.0)
                assert agent.phase is to
            else:
                with pytest.raises(IllegalTransition):
                    agent._enter(to, 0.0)
                assert agent.phase is frm
                refused += 1
    assert refused == 12 * 11 - sum(len(v) for v in TRANSITIONS.values())


# ---------------------------------------------------------------------------- 9. timeouts


def test_connect_timeout_without_heartbeat():
    rig = Rig()
    rig.vehicle.silent = True
    rig.finish(max_s=3.0)
    assert rig.phases == [P.CONNECT, P.ABORTED], rig.story()
    assert rig.agent.failure == "no HEARTBEAT from the vehicle within 1 s"
    assert 1.0 < rig.entered(P.ABORTED) <= 1.0 + rig.dt + EPS
    assert rig.agent.exit_code == 1 and rig.vehicle.calls == []
    assert rig.peers.published == []  # it never knew anything true to say


def test_connect_timeout_without_origin_asks_again_each_second():
    rig = Rig(timeouts=AgentTimeouts(connect_s=2.5))
    rig.vehicle.answers_origin = False
    rig.finish(max_s=4.0)
    assert rig.phases == [P.CONNECT, P.ABORTED], rig.story()
    assert rig.agent.failure == "no position and origin from the vehicle within 2.5 s"
    asked = [c.t_s for c in rig.vehicle.called("request_message_intervals")]
    assert asked == pytest.approx([0.0, 1.0, 2.0], abs=rig.dt + EPS)


def test_arming_refused_every_time_fails_after_arm_s():
    rig = Rig()
    rig.vehicle.refuse.add("arm")
    rig.finish(max_s=5.0)
    a = rig.agent
    assert rig.phases == [P.CONNECT, P.WAIT_HEALTHY, P.ARM, P.ABORTED], rig.story()
    assert a.failure == "arming not accepted within 1 s" and a.exit_code == 1
    assert 1.0 < rig.entered(P.ABORTED) - rig.entered(P.ARM) <= 1.0 + rig.dt + EPS
    assert len(rig.vehicle.called("arm")) > 10  # resent after each refusal
    assert rig.vehicle.called("takeoff") == [] and not rig.vehicle.state.armed


def test_arming_in_a_mode_that_needs_rc_switches_to_hold_first():
    rig = Rig()
    rig.vehicle.state.mode = FlightMode.POSCTL  # PX4 refuses to arm here without RC
    rig.run_to(P.TAKEOFF, max_s=3.0)
    names = [c.name for c in rig.vehicle.calls if c.name != "request_message_intervals"]
    assert names == ["hold", "arm", "takeoff"]
    assert rig.phases == PRE[:4], rig.story()


def test_stale_telemetry_in_offboard_still_times_out_and_lands():
    rig = Rig()
    rig.run_to(P.TAKEOFF)
    rig.vehicle.frozen = True  # in the climb LOCAL_POSITION_NED stops for good; heartbeats go on
    rig.run_to(P.OFFBOARD)  # (PX4 says IN_AIR in HOLD: the take-off is done)
    rig.run_for(10.0)
    assert rig.phases == PRE[:5] + [P.LANDING, P.LANDED], rig.story()
    assert rig.agent.failure == "OFFBOARD not entered within 1 s"


@pytest.mark.parametrize("ground_down_m", [0.0, -3.0, 2.0])
def test_take_off_climbs_to_the_start_height_above_the_vehicles_own_ground(ground_down_m):
    rig = Rig(ground_down_m=ground_down_m)  # its field 3 m above, or 2 m below, the origin
    rig.run_to(P.OFFBOARD, max_s=5.0)
    assert rig.phases == PRE[:5], rig.story()
    (takeoff,) = rig.vehicle.called("takeoff")
    assert takeoff.args == (pytest.approx(488.0 - ground_down_m + 5.0),)
    assert -rig.agent.tel.local_pos_ned_m[2] == pytest.approx(5.0)


def test_offboard_refused_fails_after_offboard_s_and_lands():
    rig = Rig()
    rig.vehicle.refuse.add("start_offboard")
    rig.finish()
    a = rig.agent
    assert rig.phases == PRE[:5] + [P.LANDING, P.LANDED], rig.story()
    assert a.failure == "OFFBOARD not entered within 1 s" and a.exit_code == 1
    assert 1.0 < rig.entered(P.LANDING) - rig.entered(P.OFFBOARD) <= 1.0 + rig.dt + EPS


# ---------------------------------------------------------------------------- setpoints


@pytest.mark.parametrize("corrected", [True, False])
def test_a_biased_velocity_estimate_cannot_make_a_waiting_vehicle_drift(corrected):
    # At the barrier the agent holds the vehicle where it arrived. A vehicle whose velocity
    # estimate reads 0.3 m/s north and -0.2 east above the truth really drifts at (-0.3, 0.2)
    # while PX4 holds its estimate at a setpoint. The agent adds the bias it sees between the
    # reported velocity and the motion of the reported positions (all but VelocityBias's noise
    # floor, 0.05 m/s), and the position hold takes up what is left: either way the vehicle
    # stops, with the correction where it arrived, without it error / k away.
    rig = Rig(timeouts=AgentTimeouts(barrier_s=30.0), velocity_bias_correction=corrected)
    error = np.array([0.3, -0.2, 0.0])
    rig.vehicle.velocity_error = error
    rig.run_until(lambda: rig.agent.phase is P.BARRIER, max_s=20.0, what="the barrier")
    arrived = rig.vehicle.state.local_pos.copy()
    rig.run_for(8.0)
    start = rig.vehicle.state.local_pos.copy()
    rig.run_for(2.0)
    drift_m_s = np.linalg.norm(rig.vehicle.state.local_pos - start) / 2.0
    assert drift_m_s < 0.01, drift_m_s
    # The vehicle truly stands still: PX4 is asked for the estimate's error.
    np.testing.assert_allclose(rig.vehicle.setpoints[-1][1], error, atol=0.01)
    offset_m = np.linalg.norm(rig.vehicle.state.local_pos - arrived)
    k = hold_gain_per_s(rig.agent.params)
    if corrected:
        assert offset_m < 0.05 / k + 0.02, offset_m
    else:
        assert offset_m == pytest.approx(np.linalg.norm(error) / k, rel=0.05)


def test_a_vehicle_drifting_toward_an_obstacle_while_it_waits_is_held_clear_of_it(tmp_path):
    # An obstacle 0.8 m east of r2's start (0.3 m inside the margin) and a velocity estimate
    # 0.4 m/s off toward it, with the shipped velocity-bias correction on: until the correction
    # has learnt the bias, and by its noise floor after, a zero-velocity hover truly drifts, and
    # stopped 0.2 m inside the obstacle (measured before the hold). The position hold, through
    # the law's guard, keeps it more than 0.3 m clear (0.54 m measured).
    mission = variant(tmp_path, ("obstacles:\n  - {center: [-4.5, -2.0, -5.0], radius: 1.2}",
                                 "obstacles:\n  - {center: [0.0, 1.6, -5.0], radius: 0.8}"))
    rig = Rig(mission, timeouts=AgentTimeouts(barrier_s=30.0), velocity_bias_correction=True)
    rig.vehicle.velocity_error = np.array([0.0, -0.4, 0.0])
    rig.run_until(lambda: rig.agent.phase is P.BARRIER, max_s=20.0, what="the barrier")
    clearance = []
    for _ in range(round(10.0 / rig.dt)):
        rig.tick()
        north_east = rig.vehicle.state.local_pos[:2]  # r2 booted at the mission origin
        clearance.append(float(np.linalg.norm(north_east - np.array([0.0, 1.6]))) - 0.8)
    assert min(clearance) > 0.3, min(clearance)
    assert rig.agent.phase is P.BARRIER and rig.agent.failure is None


def test_a_unicycle_setpoint_carries_the_bias_correction_in_the_body_frame():
    # Heading east; the velocity estimate reads 0.3 m/s north and 0.1 m/s east too much. PX4
    # turns (forward, right) by its heading into NED: forward is east, right is south. So the
    # setpoint gains 0.1 forward and -0.3 right (0.3 north), and the vehicle truly moves east.
    rig = Rig(velocity_bias_correction=True)
    rig.vehicle.state.yaw_rad = math.pi / 2
    bias = rig.agent.velocity_bias
    for k in range(100):
        t = 0.02 * k
        bias.add(t, np.zeros(3), np.array([0.3, 0.1, 0.0]))
    rig.vehicle.poll(rig.now)
    rig.agent.tel = rig.vehicle.telemetry
    expected = bias.bias()
    assert np.linalg.norm(expected) > 0.2
    rig.agent._send_body_velocity(1.0, 0.0, 0.2)
    forward, down, yaw_rate, right = rig.vehicle.setpoints[-1][1]
    assert forward == pytest.approx(1.0 + expected[1])
    assert right == pytest.approx(-expected[0])
    assert (down, yaw_rate) == (pytest.approx(expected[2]), 0.2)


@pytest.mark.parametrize("their_phase", ["landing", "landed", "aborted"])
@pytest.mark.parametrize("ours", ["formation", "converged", "holding"])
def test_a_vehicle_that_ends_the_formation_ends_it_for_everyone(tmp_path, their_phase, ours):
    # The agents judge convergence each on its own V: when another has ended the formation
    # (after its hold, or a failure), this one must not fly on alone.
    if ours == "formation":
        rig = formation_rig()
    else:
        rig = converged_rig(variant(tmp_path, HOLD_ON_CONVERGED))
        if ours == "holding":
            rig.run_to(P.HOLDING, max_s=11.0)
    before = rig.phases
    rig.run_for(0.5)
    rig.peers.keep_sending("r3", rig.now, phase=their_phase, pos_ned_m=rig.place("r3", "target"))
    ended_s = rig.now
    rig.finish()
    assert rig.phases == before + [P.LANDING, P.LANDED], rig.story()
    assert rig.entered(P.LANDING) == pytest.approx(ended_s, abs=rig.dt + EPS)
    assert f"the formation is over: r3 ({their_phase})" in rig.transitions[len(before) - 1][3]
    assert (rig.agent.failure, rig.agent.exit_code) == (None, 0)


# ---------------------------------------------------------------------------- out of OFFBOARD


@pytest.mark.parametrize("mode, who", [(FlightMode.POSCTL, "a pilot"),
                                       (FlightMode.HOLD, "a ground station (or a pilot)")])
def test_someone_who_takes_the_vehicle_is_never_fought(mode, who):
    # Hold from a ground station looks like the failsafe's Hold, but the stream never stopped.
    rig = formation_rig()
    rig.vehicle.state.mode = FlightMode.HOLD  # one heartbeat in another mode: not yet
    rig.run_for(1.0)
    rig.vehicle.state.mode = FlightMode.OFFBOARD
    rig.run_for(1.0)
    assert rig.agent.phase is P.FORMATION, rig.story()
    taken_s = rig.now
    rig.vehicle.state.mode = mode  # a pilot (Position) or a ground station (Hold) takes it
    rig.run_for(4.0)
    a = rig.agent
    assert rig.phases == PRE + [P.FORMATION, P.ABORTED], rig.story()
    assert 2.5 - EPS <= rig.entered(P.ABORTED) - taken_s <= 2.5 + rig.dt + EPS
    assert a.failure is not None and f"{mode.value} while the setpoint stream ran: {who} has it" in a.failure
    assert a.exit_code == 1
    # Nothing was commanded after the switch: no land, no setpoint after the abort.
    assert [c.name for c in rig.vehicle.calls if c.t_s >= taken_s] == []
    assert rig.vehicle.setpoints_between(rig.entered(P.ABORTED) + EPS, rig.now + 1.0) == []
    assert rig.vehicle.state.armed


def test_a_vehicle_held_by_the_offboard_loss_failsafe_flies_on_when_the_stream_is_back():
    # Telemetry stops for 2 s, so the agent stops streaming and PX4's offboard-loss failsafe
    # (COM_OBL_RC_ACT: Hold) takes the vehicle after 1 s. PX4's offboard loss is a mode
    # fallback that clears with its condition: once the telemetry is back and the agent
    # streams again, the vehicle is in OFFBOARD again and the formation flies on.
    rig = formation_rig()
    rig.vehicle.frozen = True
    rig.run_for(2.0)
    rig.vehicle.frozen = False
    assert rig.vehicle.state.mode is FlightMode.HOLD
    rig.run_for(4.0)
    assert rig.phases == PRE + [P.FORMATION], rig.story()
    assert rig.vehicle.state.mode is FlightMode.OFFBOARD and rig.agent.failure is None
    assert not rig.vehicle.called("land")


def test_a_vehicle_the_failsafe_keeps_is_landed_where_it_is():
    # As above on an autopilot that keeps its failsafe mode though the stream is back (PX4
    # while its estimate stays invalid): the agent cannot fly it home through the swarm's
    # Return, so it lands it and fails.
    rig = formation_rig()
    rig.vehicle.offboard_loss_latches = True
    rig.vehicle.frozen = True
    rig.run_for(2.0)
    rig.vehicle.frozen = False
    assert rig.vehicle.state.mode is FlightMode.HOLD
    rig.finish()
    a = rig.agent
    assert rig.phases == PRE + [P.FORMATION, P.LANDING, P.LANDED], rig.story()
    assert a.failure is not None and "left OFFBOARD for HOLD: PX4's offboard-loss failsafe" in a.failure and a.exit_code == 1
    assert rig.vehicle.called("land")


def test_a_vehicle_held_by_the_failsafe_while_the_agent_was_stalled_flies_on():
    # The agent itself stops for 2.5 s (a machine short of CPU, a paused process): no tick, no
    # setpoint, while the vehicle flies on and PX4's offboard-loss failsafe holds it after 1 s.
    # Awake, the agent streams again and PX4 goes back to OFFBOARD (seen on PX4 SITL: Hold for
    # the 2 s, then Offboard); nothing out of OFFBOARD lasted the agent's 2.5 s.
    rig = formation_rig()
    rig.run_for(1.0)
    stalled_s = rig.now
    rig.clock.advance(2.5)
    rig.peers.tick(rig.now)
    rig.run_for(4.0)
    assert rig.phases == PRE + [P.FORMATION], rig.story()
    assert rig.vehicle.state.mode is FlightMode.OFFBOARD and rig.agent.failure is None
    assert rig.vehicle.setpoints_between(stalled_s + EPS, stalled_s + 2.5 - EPS) == []


# ---------------------------------------------------------------------------- landing spots


def landing_with_r1_below(mission: Mission) -> tuple[Rig, np.ndarray]:
    """r2 in formation with r1 hovering right under it (3 m lower), then r3 lands, which ends
    the formation: the rig and where r2 was then."""
    rig = Rig(mission)
    rig.peer("r1")
    rig.peer("r3")
    rig.run_to(P.FORMATION)
    rig.run_for(0.5)
    start = rig.agent.tel.pos_ned_m.copy()
    rig.peers.keep_sending("r1", rig.now, phase="formation", pos_ned_m=(start[0], start[1], -2.0))
    rig.peer("r3", phase="landing")
    return rig, start


def landing_clearance(mission: Mission) -> float:
    """agent_radius, each estimate off by up to position_error, each vehicle up to the spot's
    tolerance short of its spot: AUTO.LAND then keeps the truth agent_radius apart."""
    av = mission.avoidance
    return av.agent_radius_m + 2.0 * (av.position_error_m + LANDING_SPOT_TOLERANCE_M)


@pytest.mark.parametrize("r1_moves", [True, False], ids=["r1 moves its half", "r1 stays"])
def test_a_vehicle_with_another_below_it_moves_apart_across_the_ground_before_auto_land(
        tmp_path, r1_moves):
    # r1 hovers right under r2 (3 m lower) as r3's landing ends the formation: AUTO.LAND goes
    # straight down, so r2 first flies (OFFBOARD, through the guard) half the clearance south
    # (the higher id), and r1 (a real agent would) the other half north. At its spot r2 looks
    # again: r1 there, it lands; r1 still right below (its guard held it, or it went down
    # first), r2 makes up the rest itself before it lands.
    mission = variant(tmp_path, ("agent_radius: 0.0", "agent_radius: 0.5"))
    clearance = landing_clearance(mission)
    rig, start = landing_with_r1_below(mission)
    rig.run_to(P.LANDING, max_s=1.0)
    if r1_moves:
        rig.run_for(1.0)
        rig.peers.keep_sending("r1", rig.now, phase="landing",
                               pos_ned_m=(start[0] + 0.5 * clearance, start[1], -2.0))
    rig.run_to(P.LANDED, max_s=40.0)
    land_s = rig.vehicle.called("land")[0].t_s
    assert land_s - rig.entered(P.LANDING) > 1.0, rig.story()  # it moved first ...
    moved = rig.agent.tel.pos_ned_m[:2] - start[:2]
    if r1_moves:  # ... south, half the clearance
        assert moved[0] == pytest.approx(-0.5 * clearance, abs=0.25)
    else:  # ... south, all of it less the tolerance the clearance allows for (twice)
        assert -clearance - 0.05 <= moved[0] <= -(clearance - 2 * LANDING_SPOT_TOLERANCE_M)
    assert abs(moved[1]) < 0.1
    assert (rig.agent.failure, rig.agent.exit_code) == (None, 0)


def test_a_vehicle_still_moving_when_the_landing_begins_comes_to_rest_before_auto_land(tmp_path):
    # r2 flies north, bending around r1 (3 m lower, ahead of it) at the guard's 0.45 m/s, when
    # r3's landing ends the formation 2.7 m from r1 across the ground. PX4's land mode brakes a
    # moving vehicle on its own trajectory and keeps no distance (here it slides on for
    # speed x 2.5 s): on PX4 SITL two vehicles slid from 2.1 to 0.58 m apart that way. So r2
    # brakes in OFFBOARD, through the guard, chooses its spot from where it stopped, and enters
    # AUTO.LAND at rest.
    mission = variant(tmp_path, ("agent_radius: 0.0", "agent_radius: 0.5"))
    clearance = landing_clearance(mission)
    rig = Rig(mission)
    rig.vehicle.response_s, rig.vehicle.land_slide_s = 0.6, 2.5
    rig.peer("r1")
    rig.peer("r3")
    rig.run_to(P.FORMATION)
    # f = p1 + p3 - 2 p2 (relative positions, fig3's targets): r2 heads for (8, 0, -5).
    r1 = np.array([6.0, 0.0, -2.0])
    rig.peers.keep_sending("r1", rig.now, phase="formation", pos_ned_m=tuple(r1))
    rig.peers.keep_sending("r3", rig.now, phase="formation", pos_ned_m=(10.0, 0.0, -8.0))

    def across_to_r1() -> float:
        return float(np.linalg.norm(rig.vehicle.state.local_pos[:2] - r1[:2]))

    rig.run_until(lambda: across_to_r1() <= clearance + 0.3, max_s=30.0, what="near r1")
    speed_at_start = float(np.linalg.norm(rig.vehicle.state.vel[:2]))
    assert speed_at_start > 0.4
    rig.peers.keep_sending("r3", rig.now, phase="landing", pos_ned_m=(10.0, 0.0, -8.0))
    rig.run_to(P.LANDING, max_s=1.0)
    closest = math.inf

    def watch(now_s: float) -> None:
        nonlocal closest
        closest = min(closest, across_to_r1())

    rig.hooks.append(watch)
    rig.run_until(lambda: bool(rig.vehicle.called("land")), max_s=LANDING_SPOT_TIMEOUT_S + 1.0,
                  what="told to land")
    assert np.linalg.norm(rig.vehicle.state.vel[:2]) < LANDING_REST_SPEED_M_S, rig.story()
    assert rig.vehicle.called("land")[0].t_s - rig.entered(P.LANDING) < LANDING_SPOT_TIMEOUT_S
    at_land = rig.vehicle.state.local_pos[:2].copy()
    rig.run_to(P.LANDED, max_s=40.0)
    # AUTO.LAND began nearly at rest: it slid on less than a third of what it would have from
    # the landing's start; down no nearer r1 than the clearance allows (r1 does not move its
    # half here: r2 made it up alone).
    slid = float(np.linalg.norm(rig.vehicle.state.local_pos[:2] - at_land))
    assert slid < speed_at_start * rig.vehicle.land_slide_s / 3, slid
    assert across_to_r1() >= clearance - 2 * LANDING_SPOT_TOLERANCE_M, (across_to_r1(), closest)
    assert (rig.agent.failure, rig.agent.exit_code) == (None, 0)


def test_a_vehicle_that_cannot_reach_its_landing_spot_lands_after_the_timeout_and_says_so(
        tmp_path, caplog):
    # As above, but r2 does not move across the ground whatever it is told (an estimate that
    # follows it, or wind PX4 does not hold against): it lands when the spot's time is up, and
    # warns that AUTO.LAND now keeps no distance.
    mission = variant(tmp_path, ("agent_radius: 0.0", "agent_radius: 0.5"))
    rig, start = landing_with_r1_below(mission)

    def stuck(now_s: float) -> None:
        if rig.agent.phase is P.LANDING and rig.vehicle.setpoints and len(rig.vehicle.setpoints[-1][1]) == 3:
            told = rig.vehicle.setpoints[-1][1]
            rig.vehicle.velocity_error = np.array([told[0], told[1], 0.0])

    rig.hooks.append(stuck)
    with caplog.at_level("WARNING", logger="swarmlink.agent"):
        rig.run_to(P.LANDED, max_s=60.0)
    waited_s = rig.vehicle.called("land")[0].t_s - rig.entered(P.LANDING)
    assert waited_s == pytest.approx(LANDING_SPOT_TIMEOUT_S, abs=2 * rig.dt), rig.story()
    assert np.linalg.norm(rig.agent.tel.pos_ned_m[:2] - start[:2]) < 0.05
    warned = [r.getMessage() for r in caplog.records if "short of its landing spot" in r.getMessage()]
    assert len(warned) == 1 and f"not reached in {LANDING_SPOT_TIMEOUT_S:g} s" in warned[0], warned


def test_a_vehicle_with_room_below_it_lands_at_once(tmp_path):
    mission = variant(tmp_path, ("agent_radius: 0.0", "agent_radius: 0.5"))
    rig = Rig(mission)
    rig.peer("r1")
    rig.peer("r3")
    rig.run_to(P.FORMATION)
    rig.run_for(0.5)
    rig.peer("r3", phase="landing")  # r1 and r3 are 4 m away across the ground
    rig.run_to(P.LANDED, max_s=40.0)
    assert rig.vehicle.called("land")[0].t_s - rig.entered(P.LANDING) <= rig.dt + EPS, rig.story()



def test_a_vehicle_pressed_between_two_others_that_drifts_on_though_told_to_stop_is_told_out(
        tmp_path):
    # r1 2.4 m north and r3 2.4 m east of r2: fig3's flow pulls r2 to their midpoint, into the
    # room both spheres keep (agent_radius 0.5 m plus each 0.75 m off), and the guard stops
    # it in the notch. Then its velocity estimate goes 0.4 m/s off, so that told to stop it
    # truly moves on toward the two (PX4 SITL's did so for seconds at 0.5 m/s). It is then
    # told to move out of both spheres, against its flow, not to stop.
    mission = variant(tmp_path, ("agent_radius: 0.0", "agent_radius: 0.5"))
    rig = Rig(mission, velocity_bias_correction=True)
    rig.vehicle.response_s = 0.6
    r1, r3 = np.array([2.4, 0.0, -5.0]), np.array([0.0, 2.4, -5.0])
    rig.peers.keep_sending("r1", rig.now, phase="formation", pos_ned_m=tuple(r1))
    rig.peers.keep_sending("r3", rig.now, phase="formation", pos_ned_m=tuple(r3))
    rig.run_to(P.FORMATION)
    rig.run_for(10.0)
    assert np.linalg.norm(rig.vehicle.state.vel) < 0.05  # stopped in the notch
    assert np.linalg.norm(rig.vehicle.setpoints[-1][1]) < 0.05  # told to stay
    rig.vehicle.velocity_error = -0.4 * np.array([1.0, 1.0, 0.0]) / math.sqrt(2.0)
    rig.run_for(0.5)
    here = rig.vehicle.state.local_pos
    setpoint = np.array(rig.vehicle.setpoints[-1][1])
    for other in (r1, r3):
        toward = (other - here) / np.linalg.norm(other - here)
        assert float(setpoint @ toward) < -0.1, (setpoint, rig.agent.motion.velocity())
    assert rig.agent.phase is P.FORMATION and rig.agent.failure is None
