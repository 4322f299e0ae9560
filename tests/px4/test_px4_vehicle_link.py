"""One vehicle's flight on real PX4 SITL (SIH) with each ``VehicleLink`` backend, judged on SIH's truth.

The agent's sequence (``agent.py``), step by step through the ``VehicleLink`` protocol: connect
(streams and origin requested), wait until healthy (STANDBY, on the ground), COM_OBL_RC_ACT set
and echoed, arm, NAV_TAKEOFF to the start's AMSL altitude, zero velocity setpoints at 20 Hz then
OFFBOARD, velocity legs in the mission frame, land, PX4's auto-disarm. The link is made as the
agent makes it (``open_vehicle_link`` with the launcher's ``--mavlink udpin://127.0.0.1:14545
--sysid 6``), and every claim about where the vehicle went is checked on SIH's true state
(``TruthRecorder``), in the mission frame about the mission origin, not on what the link says.

Real PX4 is not the mock: it follows a velocity setpoint with ~0.6 s of lag and reaches 75-90 %
of it in its own estimate, its position estimate is 0.1-0.5 m off the truth
(docs/px4-facts.md §14, §15), and on SIH its velocity estimate, which is what its controller
holds, wanders up to ~0.9 m/s off the truth (see ``LEG_SPEED_M_S``). So the legs fly at 2 m/s, the
truth is checked in bands and sectors that a frame bug (90 or 180 deg) cannot pass, PX4's own
velocity is checked tightly against the command, and positions agree to about a metre. Every wait
is bounded and, when it runs out, says what it waited for, what the link reported, what SIH's
truth said, PX4's last STATUSTEXTs and the tail of its console; ``link_vs_truth.jsonl`` beside the
truth file has the flight at 5 Hz for a post-mortem.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
from _px4 import Px4Vehicle, TruthLog

from swarmlink.agent import AgentOptions, mission_origin, open_vehicle_link
from swarmlink.clock import MonotonicClock
from swarmlink.geo import GeodeticPoint, geodetic_from_ned
from swarmlink.mission import parse_mission
from swarmlink.transport.vehicle_link import CommandHandle, CommandResult, FlightMode, LandedState
from waiting import wait_until  # tests/ is on sys.path (tests/conftest.py)

log = logging.getLogger(__name__)

ORIGIN = GeodeticPoint(47.397742, 8.545594, 488.0)
"""The mission origin (PX4 SITL's default home)."""
START_NED_M = (6.0, -4.0, -4.5)
"""The vehicle's start [m; mission NED]: it boots on the ground below it, so its own local
frame is 7 m from the mission frame's origin, and takes off to 4.5 m above the ground."""


def _ground_below(ned_m: tuple[float, float, float], origin: GeodeticPoint) -> GeodeticPoint:
    """Where a vehicle starting at ``ned_m`` boots: on the ground below it (as the launcher)."""
    point = geodetic_from_ned(np.array([ned_m[0], ned_m[1], 0.0]), origin)
    return GeodeticPoint(point.lat_deg, point.lon_deg, origin.alt_m)


HOME = _ground_below(START_NED_M, ORIGIN)
MISSION_YAML = f"""\
swarmlink: 1
name: px4-one
origin: {{lat: {ORIGIN.lat_deg}, lon: {ORIGIN.lon_deg}, alt: {ORIGIN.alt_m}}}
control: {{task: consensus, max_speed: 2.0, rate_hz: 20}}
graph: complete
vehicles:
  - {{id: px4, start: [{START_NED_M[0]}, {START_NED_M[1]}, {START_NED_M[2]}]}}
  - {{id: idle, start: [0.0, 0.0, -4.5]}}  # a formation needs two; never flown here
failsafe: {{offboard_loss: hold}}
"""
CONTROL_PERIOD_S = 0.05
"""The agent's 20 Hz control step: one setpoint per step."""
LEG_SPEED_M_S = 2.0
"""Leg speed. Not 1 m/s: on SIH PX4's own velocity estimate, which its controller follows, is
off the truth by up to ~0.9 m/s (SIH's accelerometer noise in flight, 0.5/1.7/1.4 m/s^2, is
several times EKF2_ACC_NOISE 0.35, and its GPS says 0.4 m/s speed accuracy), so a 1 m/s leg
was seen to go 77 deg off on the truth. At 2 m/s the command dominates that error."""
LEG_S = 3.0
TAIL_S = 1.0
"""A leg is measured until this long after its zero setpoint: PX4 lags ~0.6 s (0.2-0.9 s)."""
BRAKE_S = 2.0
"""Zero setpoints before each leg (and after the first): the vehicle is about still at its start."""
LEG_BAND_M = (2.0, 8.5)
"""How far a 3 s leg at 2 m/s goes along its direction on the truth, start to tail (3.1-4.9 m
seen): PX4 lags, reaches 75-80 % of the speed in its own estimate, and its velocity error adds
or takes away. Nothing moving, or a wrong scale, falls outside."""
LEG_SECTOR_DEG = 45.0
"""How far off the commanded direction a leg may go on the truth: PX4's velocity error of up to
~0.9 m/s against the ~1.2-1.8 m/s it truly flies (up to 29 deg seen). A frame bug (axes
swapped, a sign, ENU for NED) is 90 or 180 deg off."""
LEG_VERTICAL_M = 1.5
"""How far a leg (vz = 0 commanded) may climb or sink on the truth: PX4's height estimate
wanders (up to 0.9 m seen); a velocity component in the wrong field would move it metres."""
ESTIMATE_SECTOR_DEG = 15.0
"""PX4's own velocity (the link's telemetry) in the leg's last second: within this of the
command, and at least ``ESTIMATE_MIN_SPEED`` of its speed. PX4 flies the setpoint in its own
frame, so this is where a setpoint encoding bug shows first, whatever the estimator's error."""
ESTIMATE_MIN_SPEED = 0.6
AGREE_HORIZONTAL_M = 1.0
"""Link's position vs truth, horizontally: the estimator is 0.1-0.5 m off
(docs/px4-facts.md §15)."""
AGREE_VERTICAL_M = 1.5
"""Link's position vs truth, vertically: PX4's height is baro-based and wanders more (seen
1.1 m off at touchdown here; 2.2 m once, docs/px4-facts.md §15)."""
AGREE_MEDIAN_M = 0.5
"""The median horizontally: a frame-mapping bug (the origin, a sign) is a steady offset of
metres."""
AGREE_VERTICAL_MEDIAN_M = 1.0
"""The median vertically: the baro-based height wanders for whole flights (0.70 m in the median
once, on a two-core machine under load, its worst 1.02 m); an origin or sign bug is metres."""
COM_OBL_RC_ACT_HOLD = 5


@dataclass
class Sample:
    """The link's position and SIH's truth at (nearly) the same instant."""

    mono_s: float
    link_ned_m: np.ndarray
    truth_ned_m: np.ndarray
    link_vel_m_s: np.ndarray
    truth_vel_m_s: np.ndarray
    link_yaw_rad: float
    truth_yaw_rad: float
    phase: str

    def line(self) -> str:
        """One JSON line of ``link_vs_truth.jsonl`` (for a post-mortem)."""
        return json.dumps({"mono": round(self.mono_s, 3), "phase": self.phase,
                           **{k: np.round(getattr(self, k), 3).tolist()
                              for k in ("link_ned_m", "truth_ned_m", "link_vel_m_s", "truth_vel_m_s",
                                        "link_yaw_rad", "truth_yaw_rad")}}) + "\n"


@dataclass
class Pilot:
    """Drives the link as the agent's loop does: poll every pass, one setpoint per 20 Hz step
    while ``vel`` is set (None: no stream), streams and origin asked for until the origin is
    known. On the side it samples the link's position against SIH's truth every 0.2 s."""

    link: Any
    vehicle: Px4Vehicle
    vel: np.ndarray | None = None
    phase: str = "connect"
    samples: list[Sample] = field(default_factory=list)
    phase_s: dict[str, float] = field(default_factory=dict)
    _next_step_s: float = -math.inf
    _next_sample_s: float = -math.inf
    _requested_s: float = -math.inf
    _t0_s: float = field(default_factory=time.monotonic)

    def __call__(self) -> None:
        now = time.monotonic()
        self.link.poll(now)
        t = self.link.telemetry
        if t.heartbeat_s > -math.inf and not t.origin_known and now - self._requested_s >= 1.0:
            self.link.request_message_intervals()  # as Agent._step_connect
            self._requested_s = now
        if self.vel is not None and now >= self._next_step_s:
            assert self.link.send_velocity_ned(self.vel), f"setpoint not sent: {self.explain()}"
            self._next_step_s = max(self._next_step_s + CONTROL_PERIOD_S, now)
        if now >= self._next_sample_s and t.origin_known and now - t.position_s < 0.2:
            rec = self.vehicle.truth.at(t.position_s)
            if rec is not None and abs(rec["mono"] - t.position_s) < 0.05:
                true_vel = np.array([rec["v_north"], rec["v_east"], rec["v_down"]])
                sample = Sample(t.position_s, t.pos_ned_m.copy(), TruthLog.ned(rec), t.vel_ned_m_s.copy(),
                                true_vel, t.yaw_rad, rec["yaw"], self.phase)
                self.samples.append(sample)
                with open(self.vehicle.run_dir / "link_vs_truth.jsonl", "a", encoding="utf-8") as f:
                    f.write(sample.line())
                self._next_sample_s = now + 0.2

    def enter(self, phase: str) -> None:
        self.phase = phase
        self.phase_s[phase] = round(time.monotonic() - self._t0_s, 2)

    def wait(self, predicate: Callable[[], Any], timeout_s: float, what: str) -> Any:
        """``wait_until`` pumping the link; on timeout it says what the link and truth said."""
        try:
            return wait_until(predicate, timeout_s, what, self)
        except AssertionError as exc:
            raise AssertionError(f"{exc}\n{self.explain()}") from None

    def finished(self, handle: CommandHandle, timeout_s: float = 10.0) -> CommandResult:
        self.wait(lambda: handle.done, timeout_s, f"{handle.description} answered")
        return handle.result

    def truth(self) -> dict[str, Any]:
        rec = self.vehicle.truth.last()
        assert rec is not None, self.explain()
        return rec

    def explain(self) -> str:
        t = self.link.telemetry
        texts = [text for _, _, text in list(getattr(self.link, "status_texts", ()))[-4:]]
        return (f"  link ({type(self.link).__name__}, phase {self.phase}): mode {t.mode.value}, "
                f"{'armed' if t.armed else 'disarmed'}, landed_state {t.landed_state.name}, "
                f"system_status {t.system_status}, mission NED {np.round(t.pos_ned_m, 2).tolist()} m\n"
                f"  {self.vehicle.truth.describe()}\n"
                f"  PX4 said: {texts}\n"
                f"  the flight: {self.vehicle.run_dir} (truth.jsonl, link_vs_truth.jsonl)\n"
                f"  PX4 console {self.vehicle.child.out_path}:\n{self.vehicle.console_tail(6)}")


def _hold_for(pilot: Pilot, vel_ned_m_s: np.ndarray, duration_s: float, what: str) -> dict[str, Any]:
    """Stream ``vel`` for ``duration_s``; returns the truth at the end."""
    pilot.vel = vel_ned_m_s
    t0 = time.monotonic()
    pilot.wait(lambda: time.monotonic() - t0 >= duration_s, duration_s + 1.0, what)
    return pilot.truth()


def _fly_leg(pilot: Pilot, name: str, vel_ned_m_s: np.ndarray) -> np.ndarray:
    """``vel`` for ``LEG_S``, then zero setpoints. Checks on the truth, from the leg's start to
    ``TAIL_S`` after its end, that the vehicle went the commanded way by a plausible distance,
    and that PX4's own velocity (the link's) followed the command. Returns the true displacement
    [m; mission NED]."""
    pilot.enter(name)
    start = pilot.truth()
    turning = _hold_for(pilot, vel_ned_m_s, LEG_S, f"{LEG_S:g} s of the {name} leg")
    recent = [s.link_vel_m_s for s in pilot.samples if s.phase == name and s.mono_s > time.monotonic() - 1.0]
    assert recent, f"no position from the link in the {name} leg's last second\n{pilot.explain()}"
    estimated = np.mean(recent, axis=0)
    pilot.enter(f"{name} tail")
    end = _hold_for(pilot, np.zeros(3), TAIL_S, f"{TAIL_S:g} s of zero setpoints after the {name} leg")
    moved = TruthLog.ned(end) - TruthLog.ned(start)
    along, off_deg = _along_and_off(moved, vel_ned_m_s)
    est_along, est_off_deg = _along_and_off(estimated, vel_ned_m_s)
    log.info("%s leg: truth moved %s m: %.2f m along, %.0f deg off, true speed at the turn %.2f m/s; "
             "PX4's velocity %s m/s (%.0f deg off)", name, np.round(moved, 2).tolist(), along, off_deg,
             TruthLog.speed(turning), np.round(estimated, 2).tolist(), est_off_deg)
    expected = (f"{name} leg ({LEG_S:g} s at {vel_ned_m_s.tolist()} m/s in the mission frame, then "
                f"{TAIL_S:g} s of zero): expected on the truth {LEG_BAND_M[0]}-{LEG_BAND_M[1]} m along "
                f"it, within {LEG_SECTOR_DEG:g} deg of it, up or down < {LEG_VERTICAL_M} m, and PX4's "
                f"velocity within {ESTIMATE_SECTOR_DEG:g} deg of it at >= {ESTIMATE_MIN_SPEED:.0%} of its "
                f"speed; truth moved {np.round(moved, 2).tolist()} m ({along:.2f} m along, {off_deg:.0f} "
                f"deg off), from {np.round(TruthLog.ned(start), 2).tolist()} to "
                f"{np.round(TruthLog.ned(end), 2).tolist()}, mode {start['mode']} -> {turning['mode']} -> "
                f"{end['mode']}; PX4's velocity in the leg's last second {np.round(estimated, 2).tolist()} "
                f"m/s ({est_off_deg:.0f} deg off)\n{pilot.explain()}")
    assert start["mode"] == turning["mode"] == end["mode"] == "OFFBOARD", expected
    assert abs(est_off_deg) <= ESTIMATE_SECTOR_DEG, expected
    assert est_along >= ESTIMATE_MIN_SPEED * float(np.linalg.norm(vel_ned_m_s)), expected
    assert LEG_BAND_M[0] <= along <= LEG_BAND_M[1], expected
    assert abs(off_deg) <= LEG_SECTOR_DEG, expected
    assert abs(moved[2]) < LEG_VERTICAL_M, expected
    return moved


def _along_and_off(v: np.ndarray, direction: np.ndarray) -> tuple[float, float]:
    """How far ``v`` goes along the horizontal ``direction``, and how many degrees off it
    (positive: clockwise from it, seen from above)."""
    unit = direction[:2] / np.linalg.norm(direction[:2])
    along = float(v[:2] @ unit)
    return along, math.degrees(math.atan2(float(unit[0] * v[1] - unit[1] * v[0]), along))


# The pymavlink backend only: the MAVSDK backend flies every phase on PX4 SITL, judged on
# SIH's truth, in tests/px4/test_px4_run.py, and one more PX4 boot and flight here would cost
# the suite 46 s of its 15 minutes.
@pytest.mark.parametrize("backend", ["pymavlink"])
def test_a_flight_on_real_px4_goes_north_then_east_on_truth_and_lands_disarmed(backend, px4_vehicle):
    vehicle = px4_vehicle(HOME, ORIGIN)
    mission = parse_mission(MISSION_YAML, "px4-one.yaml")
    # what the launcher passes an agent for PX4 SITL instance k: its onboard port and sysid
    options = AgentOptions("px4", backend=backend, mavlink_url=vehicle.mavlink_url, sysid=vehicle.sysid)
    takeoff_amsl_m = mission_origin(mission, options)[2] - mission.vehicles[0].start_ned_m[2]
    with open_vehicle_link(mission, options, MonotonicClock()) as link:
        pilot = Pilot(link, vehicle)

        # connect: HEARTBEAT, the origin (so positions are in the mission frame), a fresh position
        pilot.enter("connect")
        pilot.wait(lambda: link.telemetry.origin_known and time.monotonic() - link.telemetry.position_s < 0.5
                   and np.isfinite(link.telemetry.pos_ned_m).all(), 30.0,
                   "HEARTBEAT, GPS_GLOBAL_ORIGIN and a position from the vehicle")
        boot = pilot.truth()
        ground_down_m = float(boot["down"])
        # SIH boots on the ground point of PX4_HOME_LAT/LON (to some cm): the frames line up
        np.testing.assert_allclose(TruthLog.ned(boot)[:2], START_NED_M[:2], atol=0.3,
                                   err_msg=f"SIH should boot below the start; {pilot.explain()}")

        pilot.enter("wait_healthy")
        pilot.wait(lambda: link.telemetry.system_status == 3 and link.telemetry.landed_state is LandedState.ON_GROUND,
                   30.0, "ready to arm: system_status 3 (STANDBY) and landed_state ON_GROUND")

        pilot.enter("failsafe")
        failsafe = link.configure_failsafe()
        assert pilot.finished(failsafe) is CommandResult.ACCEPTED, pilot.explain()
        assert failsafe.value == COM_OBL_RC_ACT_HOLD, f"COM_OBL_RC_ACT echo {failsafe.value}; {pilot.explain()}"
        read = link.read_param("COM_OBL_RC_ACT")  # both backends have it (not in the protocol)
        assert pilot.finished(read) is CommandResult.ACCEPTED and read.value == COM_OBL_RC_ACT_HOLD, (
            f"COM_OBL_RC_ACT read back {read.result.value} {read.value}; {pilot.explain()}")

        pilot.enter("arm")
        if link.telemetry.mode is not FlightMode.HOLD:  # as Agent._step_arm: PX4 arms from Hold
            assert pilot.finished(link.hold()) is CommandResult.ACCEPTED, pilot.explain()
        assert pilot.finished(link.arm()) is CommandResult.ACCEPTED, pilot.explain()
        pilot.wait(lambda: link.telemetry.armed and pilot.truth()["armed"], 5.0, "armed (link and truth)")

        pilot.enter("takeoff")
        assert pilot.finished(link.takeoff(takeoff_amsl_m)) is CommandResult.ACCEPTED, pilot.explain()
        # as Agent._step_takeoff: in the air, and at the start's altitude or PX4 done (Hold)
        pilot.wait(lambda: link.telemetry.landed_state is LandedState.IN_AIR
                   and (abs(link.telemetry.pos_ned_m[2] - START_NED_M[2]) < 0.3 or link.telemetry.mode is FlightMode.HOLD),
                   30.0, f"take-off to {takeoff_amsl_m:.1f} m AMSL ({-START_NED_M[2]:g} m up): IN_AIR and "
                   "within 0.3 m of it, or Hold")

        pilot.enter("offboard")
        pilot.vel = np.zeros(3)
        streamed = link.setpoints_sent
        pilot.wait(lambda: link.setpoints_sent >= streamed + 10, 2.0, "0.5 s of zero setpoints at 20 Hz")
        offboard = link.start_offboard(time.monotonic())
        assert pilot.finished(offboard) is CommandResult.ACCEPTED, pilot.explain()
        pilot.wait(lambda: link.telemetry.mode is FlightMode.OFFBOARD and pilot.truth()["mode"] == "OFFBOARD",
                   5.0, "mode OFFBOARD (link and truth)")
        pilot.wait(lambda: offboard.followup_result is not None, 1.0, "the commander's DO_SET_MODE verdict")
        assert offboard.followup_result is CommandResult.ACCEPTED, pilot.explain()
        pilot.enter("hover")
        hover = _hold_for(pilot, np.zeros(3), BRAKE_S, f"{BRAKE_S:g} s of hover on zero setpoints")
        height_m = ground_down_m - float(hover["down"])
        assert 3.0 <= height_m <= 6.0, (f"take-off to {-START_NED_M[2]:g} m above the ground: truth "
                                        f"is {height_m:.2f} m up; {pilot.explain()}")

        _fly_leg(pilot, "north", np.array([LEG_SPEED_M_S, 0.0, 0.0]))
        pilot.enter("brake")
        _hold_for(pilot, np.zeros(3), BRAKE_S - TAIL_S, "zero setpoints between the legs")
        _fly_leg(pilot, "east", np.array([0.0, LEG_SPEED_M_S, 0.0]))

        pilot.enter("landing")
        assert pilot.finished(link.land()) is CommandResult.ACCEPTED, pilot.explain()
        pilot.wait(lambda: link.telemetry.mode is FlightMode.LAND, 3.0, "mode LAND")
        pilot.vel = None  # AUTO.LAND flies now; the agent streams nothing while landing
        pilot.wait(lambda: link.telemetry.landed_state is LandedState.ON_GROUND, 40.0, "landed_state ON_GROUND")
        pilot.enter("landed")
        pilot.wait(lambda: not link.telemetry.armed and not pilot.truth()["armed"], 10.0,
                   "disarmed (link and truth): PX4 disarms 0.5 s after landing (_px4.FAST_LANDING)")
        pilot.enter("disarmed")
        down = pilot.truth()
        assert down["landed"] and abs(float(down["down"]) - ground_down_m) < 0.3, (
            f"expected on the ground (down {ground_down_m:.2f} m), landed; {pilot.explain()}")

    errors = np.array([s.link_ned_m - s.truth_ned_m for s in pilot.samples])
    horizontal = np.linalg.norm(errors[:, :2], axis=1)
    vertical = np.abs(errors[:, 2])
    worst_h, worst_v = int(np.argmax(horizontal)), int(np.argmax(vertical))
    vel_errors = np.linalg.norm([s.link_vel_m_s[:2] - s.truth_vel_m_s[:2] for s in pilot.samples], axis=1)
    log.info("%s: phases at %s s; %d samples, link - truth horizontal median %.2f max %.2f m, "
             "vertical median %.2f max %.2f m, horizontal velocity median %.2f max %.2f m/s; "
             "PX4 ready after %.1f s", backend, pilot.phase_s, len(errors), np.median(horizontal),
             horizontal.max(), np.median(vertical), vertical.max(), np.median(vel_errors),
             vel_errors.max(), vehicle.ready_after_s)
    assert len(pilot.samples) > 100, f"only {len(pilot.samples)} link/truth samples"
    for what, err, worst, limit, median in (
            ("horizontally", horizontal, worst_h, AGREE_HORIZONTAL_M, AGREE_MEDIAN_M),
            ("vertically", vertical, worst_v, AGREE_VERTICAL_M, AGREE_VERTICAL_MEDIAN_M)):
        s = pilot.samples[worst]
        agree = (f"the link's position (mission frame) should agree with SIH's truth {what} within "
                 f"{limit} m, {median} m in the median; worst {err[worst]:.2f} m in phase "
                 f"{s.phase}: link {np.round(s.link_ned_m, 2).tolist()}, truth "
                 f"{np.round(s.truth_ned_m, 2).tolist()}; median {np.median(err):.2f} m over {len(err)} samples")
        assert err[worst] < limit and np.median(err) < median, agree
