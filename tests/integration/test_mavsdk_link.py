"""MavsdkVehicleLink (the native ``mavsdk`` 4.x backend) against a real mock vehicle process.

The peer is ``python -m mock_vehicle`` as a subprocess: an independent PX4 stand-in that shares
no code with either backend. Expected behaviour is real PX4's (docs/px4-facts.md
§4, §14). Ports come from the OS (bind port 0); the PX4/QGC defaults are never used. Every wait
is a bounded ``wait_until`` that polls the link the way the agent's fixed-rate loop does;
nothing sleeps to let things settle.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from swarmlink.errors import VehicleLinkError, VehicleTimeoutError
from swarmlink.transport.mavsdk_link import MavsdkVehicleLink
from swarmlink.transport.vehicle_link import CommandResult, FlightMode, LandedState, parse_mavlink_url
from ports import free_udp_port_block  # tests/ is on sys.path (tests/conftest.py)
from waiting import wait_until

REPO = Path(__file__).resolve().parents[2]
HOME = (47.397742, 8.545594, 488.0)
SYSID = 4
#: The vehicle starts 3 m north and 4 m east of the mission origin (= home).
SPAWN_NE = (3.0, 4.0)
#: Mock metres live on PX4's 6371 km sphere, the mission frame is WGS-84 (0.35 % at 47 deg N),
#: plus 2 cm of GPS_GLOBAL_ORIGIN degE7 rounding.
SPHERE_VS_WGS84 = 3.5e-3
CONTROL_PERIOD_S = 0.05  # the agent's 20 Hz control step


@dataclass
class Mock:
    proc: subprocess.Popen[bytes]
    bind_port: int
    onboard_port: int
    truth_path: Path
    stderr_path: Path
    sysid: int

    def last_truth(self) -> dict[str, object]:
        records = []
        for line in self.truth_path.read_text().splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue  # the writer may be mid-line
            if rec.get("sysid") == self.sysid:
                records.append(rec)
        assert records, f"no truth for sysid {self.sysid} in {self.truth_path}"
        return records[-1]

    @property
    def udpin(self) -> str:
        return f"udpin://127.0.0.1:{self.onboard_port}"

    @property
    def udpout(self) -> str:
        return f"udpout://127.0.0.1:{self.bind_port}"


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=5)


@pytest.fixture
def mocks(tmp_path: Path) -> Iterator[Callable[..., Mock]]:
    """Factory of mock vehicle processes (one vehicle each); SIGINT, then SIGKILL, at teardown.

    ``onboard_port`` lets a second vehicle send to the same link port as the first.
    """
    started: list[Mock] = []

    def start(sysid: int = SYSID, spawn_ne: tuple[float, float] = SPAWN_NE,
              onboard_port: int | None = None) -> Mock:
        run = tmp_path / f"mock{len(started)}"
        run.mkdir()
        truth, stderr_path = run / "truth.jsonl", run / "stderr.txt"
        taken = [p for m in started for p in (m.bind_port, m.onboard_port)]
        for _attempt in range(3):
            # Probed ports may be taken before the mock binds them: a mock that exits at start
            # is retried on fresh ports.
            onboard = onboard_port if onboard_port is not None else free_udp_port_block(1, avoid=taken)
            bind = free_udp_port_block(1, avoid=(onboard, *taken))
            argv = [sys.executable, "-m", "mock_vehicle", "--count", "1", "--sysid", str(sysid),
                    "--bind-port", str(bind), "--onboard-port", str(onboard), "--no-gcs",
                    "--home", ",".join(map(str, HOME)), "--spawn", ",".join(map(str, spawn_ne)),
                    # Exact positions and tracking: these tests check the link's frame mapping
                    # and protocol to millimetres (real PX4's flight is tests/px4's).
                    "--kinematics", "ideal",
                    "--truth", str(truth), "--param", "MIS_TAKEOFF_ALT=1.5", "MPC_TKO_SPEED=2.5",
                    "MPC_LAND_SPEED=1.5", "--log-level", "INFO"]
            with open(stderr_path, "wb") as err:
                proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err,
                                        start_new_session=True, cwd=REPO)
            wait_until(lambda: proc.poll() is not None or "serving" in stderr_path.read_text(errors="replace"),
                       15.0, "mock vehicle serving (or exited)")
            if proc.poll() is None:
                break
        else:
            pytest.fail(f"mock vehicle did not start: {stderr_path.read_text()[-2000:]}")
        m = Mock(proc, bind, onboard, truth, stderr_path, sysid)
        started.append(m)
        return m

    try:
        yield start
    finally:
        for m in started:
            _stop(m.proc)
    for m in started:
        assert m.proc.returncode in (0, -signal.SIGINT), m.stderr_path.read_text()[-2000:]


@pytest.fixture
def mock(mocks: Callable[..., Mock]) -> Mock:
    """One mock vehicle, sysid 4, spawned at SPAWN_NE from home."""
    return mocks()


@pytest.fixture
def links() -> Iterator[Callable[..., MavsdkVehicleLink]]:
    """Factory of MAVSDK links, closed at teardown."""
    made: list[MavsdkVehicleLink] = []

    def make(url: str, sysid: int = SYSID, **kwargs: object) -> MavsdkVehicleLink:
        link = MavsdkVehicleLink(parse_mavlink_url(url), sysid, mission_origin=HOME, **kwargs)  # type: ignore[arg-type]
        made.append(link)
        return link

    yield make
    for link in made:
        link.close()


def pump(link: MavsdkVehicleLink) -> Callable[[], None]:
    return lambda: link.poll(time.monotonic())


def finished(link: MavsdkVehicleLink, handle, timeout_s: float = 5.0) -> CommandResult:
    wait_until(lambda: handle.done, timeout_s, f"{handle.description} answered", pump(link))
    return handle.result


class ControlLoop:
    """The agent's fixed-rate loop: poll every pass, a fresh setpoint when the 20 Hz tick is due."""

    def __init__(self, link: MavsdkVehicleLink, send: Callable[[], bool] | None = None) -> None:
        self.link = link
        self.send = send or (lambda: link.send_velocity_ned(self.vel))
        self.vel = np.zeros(3)
        self.streaming = True
        self.next_s = time.monotonic()

    def __call__(self) -> None:
        now = time.monotonic()
        self.link.poll(now)
        if self.streaming and now >= self.next_s:
            assert self.send()
            self.next_s = max(self.next_s + CONTROL_PERIOD_S, now)


def fly_up(link: MavsdkVehicleLink, alt_amsl_m: float | None = None) -> None:
    """Arm and take off (None: MIS_TAKEOFF_ALT, 1.5 m); wait for Hold in the air."""
    assert finished(link, link.arm()) is CommandResult.ACCEPTED
    assert finished(link, link.takeoff(alt_amsl_m)) is CommandResult.ACCEPTED
    wait_until(lambda: link.telemetry.armed and link.telemetry.mode is FlightMode.HOLD
               and link.telemetry.landed_state is LandedState.IN_AIR, 10.0, "takeoff done (HOLD, IN_AIR)",
               pump(link))


def enter_offboard(link: MavsdkVehicleLink, loop: ControlLoop) -> None:
    loop()  # one setpoint first: PX4 needs the stream running before the switch
    offboard = link.start_offboard()
    wait_until(lambda: offboard.done, 3.0, "offboard ACK", loop)
    assert offboard.result is CommandResult.ACCEPTED
    wait_until(lambda: link.telemetry.mode is FlightMode.OFFBOARD, 3.0, "mode OFFBOARD", loop)
    wait_until(lambda: offboard.followup_result is not None, 1.0, "the commander's DO_SET_MODE verdict", loop)
    assert offboard.followup_result is CommandResult.ACCEPTED


# ---------------------------------------------------------------------------- tests


def test_udpout_link_finds_its_vehicle_and_maps_telemetry_into_the_mission_frame(mock, links):
    link = links(mock.udpout)
    t = link.wait_connected(10.0)
    assert t.origin_known and t.heartbeat_s > -math.inf and link.link_up(time.monotonic())
    wait_until(lambda: np.isfinite(link.telemetry.pos_ned_m).all() and math.isfinite(link.telemetry.yaw_rad)
               and link.telemetry.landed_state is LandedState.ON_GROUND, 5.0,
               "position, heading and landed state", pump(link))
    t = link.telemetry
    assert t.mode is FlightMode.HOLD and not t.armed and t.system_status == 3  # PX4 boots in Hold, STANDBY
    # PX4's local frame starts where the vehicle booted; the mission frame is about home.
    np.testing.assert_allclose(t.local_pos_ned_m, 0.0, atol=1e-3)
    np.testing.assert_allclose(t.pos_ned_m, [*SPAWN_NE, 0.0], atol=5.0 * SPHERE_VS_WGS84 + 0.02)
    truth = mock.last_truth()
    np.testing.assert_allclose(t.vel_ned_m_s, 0.0, atol=1e-3)
    assert abs(math.remainder(t.yaw_rad - float(truth["yaw"]), 2 * math.pi)) < 0.01
    rates = link.request_message_intervals()
    assert finished(link, rates) is CommandResult.ACCEPTED and len(rates.parts) == 4


def test_offboard_loss_action_is_set_as_com_obl_rc_act_and_reads_back(mock, links):
    link = links(mock.udpin, offboard_loss="land")
    failsafe = link.configure_failsafe()  # queued before MAVSDK has even found the vehicle
    assert finished(link, failsafe, 10.0) is CommandResult.ACCEPTED
    assert failsafe.value == 4 and link.configure_failsafe() is failsafe
    read = link.read_param("COM_OBL_RC_ACT")
    assert finished(link, read) is CommandResult.ACCEPTED and read.value == 4
    cruise = link.set_param("MPC_XY_CRUISE", 4.25)  # a REAL32 one too
    assert finished(link, cruise) is CommandResult.ACCEPTED
    read = link.read_param("MPC_XY_CRUISE")
    assert finished(link, read) is CommandResult.ACCEPTED and read.value == pytest.approx(4.25)


def test_refused_commands_are_results_not_exceptions(mock, links):
    link = links(mock.udpin)
    link.wait_connected(10.0)
    assert finished(link, link.land()) is CommandResult.ACCEPTED  # PX4: LAND while disarmed changes mode only
    wait_until(lambda: link.telemetry.mode is FlightMode.LAND, 3.0, "mode LAND", pump(link))
    arm = link.arm()  # AUTO.LAND prevents arming
    # MAVSDK says COMMAND_DENIED; the COMMAND_ACK the link also saw says which kind
    assert finished(link, arm) is CommandResult.TEMPORARILY_REJECTED
    wait_until(lambda: any("Arming denied" in text for _, _, text in link.status_texts), 2.0,
               "STATUSTEXT 'Arming denied'", pump(link))
    assert link.configure_failsafe().ok  # the failsafe parameter went first
    assert link.start_offboard().result is CommandResult.NO_SETPOINT  # refused before sending
    unknown = link.set_param("NO_SUCH_PARAM", 1)  # PX4 stays silent; MAVSDK gives up after 6 sends
    assert finished(link, unknown, 6.0) is CommandResult.TIMEOUT
    assert not link.telemetry.armed


def test_a_flight_arm_takeoff_offboard_leg_failsafe_land_disarm(mock, links):
    link = links(mock.udpin)
    link.wait_connected(10.0)
    fly_up(link)
    assert -link.telemetry.pos_ned_m[2] == pytest.approx(1.5, abs=0.3)
    loop = ControlLoop(link)
    enter_offboard(link, loop)

    loop.vel = np.array([1.0, 0.5, 0.0])
    wait_until(lambda: np.linalg.norm(link.telemetry.vel_ned_m_s - loop.vel) < 0.05, 3.0, "velocity tracked", loop)
    start_pos, start_sent, start_truth = link.telemetry.pos_ned_m.copy(), link.setpoints_sent, mock.last_truth()
    t0 = time.monotonic()
    wait_until(lambda: time.monotonic() - t0 >= 2.0, 3.0, "2 s of offboard flight", loop)
    moved, end_truth, elapsed = link.telemetry.pos_ned_m - start_pos, mock.last_truth(), time.monotonic() - t0
    assert link.setpoints_sent - start_sent >= 0.8 * elapsed / CONTROL_PERIOD_S  # streamed at ~20 Hz
    assert np.linalg.norm(moved[:2]) == pytest.approx(np.linalg.norm(loop.vel[:2]) * elapsed, rel=0.15)
    np.testing.assert_allclose(moved[:2] / np.linalg.norm(moved[:2]), loop.vel[:2] / np.linalg.norm(loop.vel[:2]),
                               atol=0.02)
    # ground truth (10 Hz, so up to 0.1 s apart from telemetry) agrees in direction and size
    truth_moved = np.array([float(end_truth[k]) - float(start_truth[k]) for k in ("north", "east", "down")])
    np.testing.assert_allclose(truth_moved[:2], moved[:2], atol=0.25 + np.linalg.norm(truth_moved) * SPHERE_VS_WGS84)
    assert abs(truth_moved[2]) < 0.05 and end_truth["mode"] == "OFFBOARD"

    # unicycle-style body command: forward 1 m/s, yaw rate 0.6 rad/s (MAV_FRAME_BODY_NED)
    yaw0 = link.telemetry.yaw_rad
    body_loop = ControlLoop(link, send=lambda: link.send_body_velocity(1.0, 0.0, 0.6))
    wait_until(lambda: math.remainder(link.telemetry.yaw_rad - yaw0, 2 * math.pi) > 0.4, 3.0,
               "heading turns right under a positive yaw rate", body_loop)

    # We own the stream: when the control steps stop, nothing re-sends the last setpoint, so
    # PX4's offboard-loss failsafe (COM_OF_LOSS_T 1 s, COM_OBL_RC_ACT 5 set before arming) holds.
    loop.vel = np.zeros(3)
    wait_until(lambda: np.linalg.norm(link.telemetry.vel_ned_m_s) < 0.05, 3.0, "stopped on zero setpoints", loop)
    loop.streaming = False
    stopped_at, sent = time.monotonic(), link.setpoints_sent
    wait_until(lambda: link.telemetry.mode is FlightMode.HOLD, 4.0, "offboard loss -> Hold", pump(link))
    assert time.monotonic() - stopped_at >= 0.9  # not before COM_OF_LOSS_T
    assert link.setpoints_sent == sent and mock.last_truth()["mode"] == "AUTO.LOITER"

    assert finished(link, link.land()) is CommandResult.ACCEPTED
    wait_until(lambda: link.telemetry.landed_state is LandedState.ON_GROUND, 10.0, "landed", pump(link))
    assert finished(link, link.disarm()) is CommandResult.ACCEPTED
    wait_until(lambda: not link.telemetry.armed, 3.0, "disarmed in telemetry", pump(link))
    wait_until(lambda: mock.last_truth()["armed"] is False, 2.0, "truth shows disarmed")


def test_leaving_the_context_sends_one_zero_setpoint_and_px4_then_holds(mock, links):
    with MavsdkVehicleLink(parse_mavlink_url(mock.udpin), SYSID, mission_origin=HOME) as link:
        link.wait_connected(10.0)
        fly_up(link, alt_amsl_m=HOME[2] + 2.0)  # the agent's way: NAV_TAKEOFF to an AMSL altitude
        assert -link.telemetry.pos_ned_m[2] == pytest.approx(2.0, abs=0.3)
        loop = ControlLoop(link)
        loop.vel = np.array([0.0, 1.5, 0.0])
        enter_offboard(link, loop)
        wait_until(lambda: link.telemetry.vel_ned_m_s[1] > 1.2, 3.0, "flying east", loop)
        sent = link.setpoints_sent
    assert link.setpoints_sent == sent + 1  # __exit__: exactly one zero-velocity setpoint
    # it reached the vehicle before MAVSDK shut down, then the offboard-loss action is Hold
    wait_until(lambda: abs(float(mock.last_truth()["v_east"])) < 0.05, 3.0, "vehicle stopped (truth)")
    wait_until(lambda: mock.last_truth()["mode"] == "AUTO.LOITER", 5.0, "offboard loss -> Hold, not RTL (truth)")
    assert mock.last_truth()["armed"] is True and mock.last_truth()["landed"] is False
    with pytest.raises(Exception, match="closed"):
        link.poll(time.monotonic())


def test_of_two_vehicles_on_one_port_the_link_uses_only_its_sysid(mocks, links):
    # Two PX4s send to one link port, so MAVSDK discovers two systems on one connection.
    other = mocks(SYSID)
    mine = mocks(SYSID + 1, spawn_ne=(-6.0, 2.0), onboard_port=other.onboard_port)
    link = links(mine.udpin, SYSID + 1)
    link.wait_connected(10.0)
    wait_until(lambda: np.isfinite(link.telemetry.pos_ned_m).all(), 5.0, "a position", pump(link))
    np.testing.assert_allclose(link.telemetry.pos_ned_m, [-6.0, 2.0, 0.0], atol=6.0 * SPHERE_VS_WGS84 + 0.02)
    assert finished(link, link.arm()) is CommandResult.ACCEPTED
    wait_until(lambda: link.telemetry.armed and mine.last_truth()["armed"] is True, 3.0, "armed", pump(link))
    assert other.last_truth()["armed"] is False  # the command was addressed to sysid 5 only
    np.testing.assert_allclose(link.telemetry.pos_ned_m, [-6.0, 2.0, 0.0], atol=6.0 * SPHERE_VS_WGS84 + 0.02)


def test_wait_connected_times_out_with_a_message_naming_sysid_and_endpoint(links):
    port = free_udp_port_block(1)
    link = links(f"udpin://127.0.0.1:{port}", 3)
    with pytest.raises(VehicleTimeoutError, match=rf"no HEARTBEAT from sysid 3 on udpin:127\.0\.0\.1:{port} within 0\.3 s"):
        link.wait_connected(0.3)
    assert link.send_velocity_ned(np.zeros(3)) is False and link.drops["setpoint_unsent"] == 1


def test_a_taken_port_is_a_vehicle_link_error_naming_the_endpoint():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as squatter:
        squatter.bind(("127.0.0.1", 0))
        port = squatter.getsockname()[1]
        with pytest.raises(VehicleLinkError, match=rf"cannot open udpin:127\.0\.0\.1:{port} for sysid 3: .*BIND_ERROR"):
            MavsdkVehicleLink(parse_mavlink_url(f"udpin://127.0.0.1:{port}"), 3, mission_origin=HOME)
