"""MavlinkVehicleLink against real peers over loopback UDP.

Two kinds of peer: ``python -m mock_vehicle`` as a subprocess (the PX4 stand-in, an independent
implementation that shares no code with the link), and, for the command machinery and wire
format details a healthy autopilot never shows (lost ACKs, garbage, double ACKs), a raw UDP
socket that plays the autopilot with a fresh pymavlink codec.

Ports come from the OS (bind port 0); the PX4/QGC defaults are never used. Every wait is a
bounded ``wait_until`` that pumps the links; nothing sleeps to let things settle.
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
from pymavlink.dialects.v20 import development as M

from swarmlink.errors import VehicleTimeoutError
from swarmlink.transport.mavlink_link import (
    NED_VELOCITY_TYPE_MASK,
    CommandResult,
    FlightMode,
    LandedState,
    MavlinkVehicleLink,
    decode_param_int32,
    parse_mavlink_url,
)
from waiting import wait_until  # tests/ is on sys.path (tests/conftest.py)
from ports import free_udp_port_block  # tests/ is on sys.path (tests/conftest.py)

REPO = Path(__file__).resolve().parents[2]
HOME = (47.397742, 8.545594, 488.0)
SPAWNS = ((0.0, 0.0), (0.0, 10.0))
#: PX4's local frames (and the mock's --spawn / --truth metres) live on a 6371 km sphere; the
#: mission frame is WGS-84. At 47 deg N an eastward metre differs by 0.28 %, so compare
#: distances with that relative slack plus 2 cm of GPS_GLOBAL_ORIGIN degE7 rounding.
SPHERE_VS_WGS84 = 3.5e-3


@dataclass
class Mock:
    proc: subprocess.Popen[bytes]
    bind_port: int
    onboard_port: int
    truth_path: Path
    stderr_path: Path

    def truth(self, sysid: int) -> list[dict[str, object]]:
        records = []
        for line in self.truth_path.read_text().splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue  # the writer may be mid-line
            if rec.get("sysid") == sysid:
                records.append(rec)
        return records

    def last_truth(self, sysid: int) -> dict[str, object]:
        records = self.truth(sysid)
        assert records, f"no truth for sysid {sysid} in {self.truth_path}"
        return records[-1]

    def udpin(self, k: int) -> str:
        return f"udpin://127.0.0.1:{self.onboard_port + k}"

    def udpout(self, k: int) -> str:
        return f"udpout://127.0.0.1:{self.bind_port + k}"


@pytest.fixture
def mock(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Mock]:
    """Two mock vehicles (sysid 1, 2) spawned 10 m apart, each with its own local origin.

    Parametrize indirectly with a list of extra command-line arguments (e.g. the kinematics).
    """
    extra_args: list[str] = list(getattr(request, "param", []))
    truth = tmp_path / "truth.jsonl"
    stderr_path = tmp_path / "mock_stderr.txt"
    for _attempt in range(3):
        # Ports are probed, then bound by the mock: another process may take one in between,
        # so a mock that exits at start (cannot bind) is retried on a fresh block.
        onboard = free_udp_port_block(2)
        bind = free_udp_port_block(2, avoid=range(onboard, onboard + 2))
        argv = [sys.executable, "-m", "mock_vehicle", "--count", "2", "--bind-port", str(bind),
                "--onboard-port", str(onboard), "--no-gcs", "--home", ",".join(map(str, HOME)),
                "--spawn", *(f"{n},{e}" for n, e in SPAWNS), "--truth", str(truth),
                # Exact positions and tracking: these tests check the link's frame mapping and
                # protocol to millimetres (real PX4's flight is tests/px4's).
                "--kinematics", "ideal",
                "--param", "MIS_TAKEOFF_ALT=1.5", "MPC_TKO_SPEED=2.5", "MPC_LAND_SPEED=1.5",
                "--log-level", "INFO", *extra_args]
        with open(stderr_path, "wb") as err:
            proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err,
                                    start_new_session=True, cwd=REPO)
        wait_until(lambda: proc.poll() is not None or "serving" in stderr_path.read_text(errors="replace"),
                   15.0, "mock vehicle serving (or exited)")
        if proc.poll() is None:
            break
    else:
        pytest.fail(f"mock vehicle did not start: {stderr_path.read_text()[-2000:]}")
    m = Mock(proc, bind, onboard, truth, stderr_path)
    try:
        yield m
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=5)
    assert proc.returncode in (0, -signal.SIGINT), stderr_path.read_text()[-2000:]


@pytest.fixture
def links() -> Iterator[Callable[..., MavlinkVehicleLink]]:
    """Factory of links, closed at teardown."""
    made: list[MavlinkVehicleLink] = []

    def make(url: str, sysid: int, **kwargs: object) -> MavlinkVehicleLink:
        link = MavlinkVehicleLink(parse_mavlink_url(url), sysid, mission_origin=HOME, **kwargs)  # type: ignore[arg-type]
        made.append(link)
        return link

    yield make
    for link in made:
        link.close()


def pump_all(*ls: MavlinkVehicleLink) -> Callable[[], None]:
    def pump() -> None:
        for link in ls:
            link.poll(time.monotonic())
    return pump


def finished(link: MavlinkVehicleLink, handle, timeout_s: float = 5.0) -> CommandResult:
    wait_until(lambda: handle.done, timeout_s, f"{handle.description} answered", pump_all(link))
    return handle.result


def horizontal(v) -> np.ndarray:
    return np.asarray(v, dtype=float)[:2]


# ---------------------------------------------------------------------------- against the mock


def test_udpin_and_udpout_links_map_both_vehicles_into_one_mission_frame(mock, links):
    v1 = links(mock.udpin(0), 1)  # the mock sends to us
    v2 = links(mock.udpout(1), 2)  # we send to the mock's bind port
    t1 = v1.wait_connected(10.0)
    t2 = v2.wait_connected(10.0)
    for t in (t1, t2):
        assert t.origin_known and t.heartbeat_s > -math.inf
        assert t.mode is FlightMode.HOLD and not t.armed
        assert t.system_status == M.MAV_STATE_STANDBY
    wait_until(lambda: all(np.isfinite(link.telemetry.pos_ned_m).all()
                           and link.telemetry.landed_state is LandedState.ON_GROUND for link in (v1, v2)),
               5.0, "positions and landed state of both vehicles", pump_all(v1, v2))
    p1, p2 = v1.telemetry.pos_ned_m, v2.telemetry.pos_ned_m
    # each vehicle's own frame starts at its spawn point ...
    np.testing.assert_allclose(v1.telemetry.local_pos_ned_m, 0.0, atol=1e-3)
    np.testing.assert_allclose(v2.telemetry.local_pos_ned_m, 0.0, atol=1e-3)
    # ... but in the mission frame they are where they were spawned about the mission origin
    np.testing.assert_allclose(p1, [0.0, 0.0, 0.0], atol=0.02)
    np.testing.assert_allclose(p2, [0.0, 10.0, 0.0], atol=10.0 * SPHERE_VS_WGS84 + 0.02)
    assert np.linalg.norm(p2 - p1) == pytest.approx(10.0, abs=10.0 * SPHERE_VS_WGS84 + 0.02)
    assert v1.peer == ("127.0.0.1", mock.bind_port)  # udpin learned the vehicle's address
    assert v2.peer == ("127.0.0.1", mock.bind_port + 1)
    rates = v1.request_message_intervals()
    assert finished(v1, rates) is CommandResult.ACCEPTED
    assert len(rates.parts) == 4 and all(p.sends == 1 for p in rates.parts)


def test_trim_streams_stops_the_telemetry_the_agent_never_reads(mock, links):
    """With trim_streams the mock stops the streams the backend skips (about half its traffic);
    without it they keep coming, and what the agent reads keeps its rate either way."""
    trimmed = links(mock.udpin(0), 1, trim_streams=True)
    plain = links(mock.udpin(1), 2)
    for link in (trimmed, plain):
        link.wait_connected(10.0)
        assert finished(link, link.request_message_intervals()) is CommandResult.ACCEPTED
    assert plain.stream_trims == []
    wait_until(lambda: all(h.done for h in trimmed.stream_trims), 10.0, "every stream trim answered",
               pump_all(trimmed, plain))
    # The mock streams five of them (SYS_STATUS, GPS_RAW_INT, ATTITUDE_QUATERNION,
    # GLOBAL_POSITION_INT, ALTITUDE) and, like PX4 for a stream it lacks, FAILs the others.
    stopped = {h.description for h in trimmed.stream_trims if h.result is CommandResult.ACCEPTED}
    assert {"stop stream SYS_STATUS", "stop stream GLOBAL_POSITION_INT",
            "stop stream ATTITUDE_QUATERNION", "stop stream ALTITUDE", "stop stream GPS_RAW_INT"} <= stopped
    for link in (trimmed, plain):
        link.unread_datagrams = 0
    positions = {id(link): 0 for link in (trimmed, plain)}
    end = time.monotonic() + 2.0
    last = {id(link): link.telemetry.position_s for link in (trimmed, plain)}
    while time.monotonic() < end:
        for link in (trimmed, plain):
            link.poll(time.monotonic())
            if link.telemetry.position_s != last[id(link)]:
                positions[id(link)] += 1
                last[id(link)] = link.telemetry.position_s
        time.sleep(0.002)
    # Left unread on the trimmed link: BATTERY_STATUS 0.5, SYSTEM_TIME 1, CURRENT_MODE 0.5 Hz.
    assert trimmed.unread_datagrams <= 8
    assert plain.unread_datagrams >= 80  # 50 a second of the five above, plus those three
    for link in (trimmed, plain):
        assert positions[id(link)] >= 45  # LOCAL_POSITION_NED at 30 Hz, polled every ~2 ms


def test_offboard_loss_action_is_set_as_com_obl_rc_act_and_reads_back(mock, links):
    for action, code in (("hold", 5), ("land", 4), ("rtl", 3)):
        link = links(mock.udpout(0), 1, offboard_loss=action)
        link.wait_connected(10.0)
        handle = link.configure_failsafe()
        assert finished(link, handle) is CommandResult.ACCEPTED
        assert handle.value == code and link.configure_failsafe() is handle
        read = link.read_param("COM_OBL_RC_ACT")
        assert finished(link, read) is CommandResult.ACCEPTED
        assert read.value == code and link.params["COM_OBL_RC_ACT"] == code
        link.close()


def test_param_set_is_confirmed_by_its_echo_and_times_out_when_px4_stays_silent(mock, links):
    link = links(mock.udpin(0), 1)
    link.wait_connected(10.0)
    real = link.set_param("MPC_XY_CRUISE", 4.25)
    unknown = link.set_param("NO_SUCH_PARAM", 1)
    wrong_type = link.set_param("COM_OBL_RC_ACT", 5.0)  # PX4 ignores a REAL32 for an INT32 param
    wait_until(lambda: real.done and unknown.done and wrong_type.done, 5.0, "three PARAM_SETs answered",
               pump_all(link))
    assert real.result is CommandResult.ACCEPTED and real.value == 4.25 and real.sends == 1
    assert unknown.result is CommandResult.TIMEOUT and unknown.sends == 4
    assert wrong_type.result is CommandResult.TIMEOUT and wrong_type.sends == 4


def test_refused_commands_are_results_not_exceptions(mock, links):
    link = links(mock.udpin(0), 1)
    link.wait_connected(10.0)
    assert finished(link, link.land()) is CommandResult.ACCEPTED  # PX4: LAND while disarmed changes mode only
    wait_until(lambda: link.telemetry.mode is FlightMode.LAND, 3.0, "mode LAND", pump_all(link))
    arm = link.arm()  # AUTO.LAND prevents arming
    assert finished(link, arm) in (CommandResult.TEMPORARILY_REJECTED, CommandResult.DENIED)
    # PX4 says why only to links that send a GCS heartbeat, which the link does
    wait_until(lambda: any("Arming denied" in text for _, _, text in link.status_texts), 2.0,
               "STATUSTEXT 'Arming denied'", pump_all(link))
    assert link.configure_failsafe().ok  # the failsafe parameter went first
    assert link.start_offboard().result is CommandResult.NO_SETPOINT  # refused before sending
    assert finished(link, link.send_command(31999)) is CommandResult.UNSUPPORTED
    assert not link.telemetry.armed


def test_a_flight_arm_takeoff_offboard_hold_land_disarm(mock, links):
    link = links(mock.udpin(0), 1)
    link.wait_connected(10.0)
    pump = pump_all(link)
    assert finished(link, link.arm()) is CommandResult.ACCEPTED
    assert finished(link, link.takeoff()) is CommandResult.ACCEPTED
    wait_until(lambda: link.telemetry.armed and link.telemetry.mode is FlightMode.HOLD
               and link.telemetry.landed_state is LandedState.IN_AIR, 10.0, "takeoff done (HOLD, IN_AIR)", pump)
    assert -link.telemetry.pos_ned_m[2] == pytest.approx(1.5, abs=0.3)

    # Airborne, no setpoints yet: PX4's receiver ACKs DO_SET_MODE at once, the commander refuses.
    premature = link.send_command(M.MAV_CMD_DO_SET_MODE, 1.0, 6.0, 0.0)
    assert finished(link, premature) is CommandResult.ACCEPTED  # the first ACK wins, as in MAVSDK
    wait_until(lambda: premature.followup_result is not None, 2.0, "second DO_SET_MODE ACK", pump)
    assert premature.followup_result is CommandResult.TEMPORARILY_REJECTED

    vel = np.array([1.0, 0.5, 0.0])
    period_s = 0.05  # 20 Hz, one setpoint per control step
    next_step = [time.monotonic()]

    def step() -> None:  # a control loop: poll, then a fresh setpoint when the tick is due
        now = time.monotonic()
        link.poll(now)
        if now >= next_step[0]:
            link.send_velocity_ned(vel)
            next_step[0] = max(next_step[0] + period_s, now)

    step()
    offboard = link.start_offboard()
    wait_until(lambda: offboard.done, 3.0, "offboard ACK", step)
    assert offboard.result is CommandResult.ACCEPTED and offboard.followup_result in (None, CommandResult.ACCEPTED)
    wait_until(lambda: link.telemetry.mode is FlightMode.OFFBOARD, 3.0, "mode OFFBOARD", step)
    wait_until(lambda: np.linalg.norm(link.telemetry.vel_ned_m_s - vel) < 0.05, 3.0, "velocity tracked", step)

    start_pos, start_sent = link.telemetry.pos_ned_m.copy(), link.setpoints_sent
    start_yaw = link.telemetry.yaw_rad
    start_truth = mock.last_truth(1)
    t0 = time.monotonic()
    wait_until(lambda: time.monotonic() - t0 >= 2.0, 3.0, "2 s of offboard flight", step)
    moved = link.telemetry.pos_ned_m - start_pos
    end_truth = mock.last_truth(1)
    elapsed = time.monotonic() - t0
    assert link.setpoints_sent - start_sent >= 0.8 * elapsed / period_s  # streamed at ~20 Hz
    np.testing.assert_allclose(horizontal(moved) / np.linalg.norm(horizontal(moved)),
                               horizontal(vel) / np.linalg.norm(horizontal(vel)), atol=0.02)
    assert np.linalg.norm(horizontal(moved)) == pytest.approx(np.linalg.norm(horizontal(vel)) * elapsed, rel=0.15)
    # ground truth (10 Hz, so sampled up to 0.1 s apart from telemetry) agrees in direction and size
    truth_moved = np.array([float(end_truth["north"]) - float(start_truth["north"]),
                            float(end_truth["east"]) - float(start_truth["east"])])
    np.testing.assert_allclose(truth_moved, horizontal(moved), atol=0.25 + np.linalg.norm(truth_moved) * SPHERE_VS_WGS84)
    assert abs(float(end_truth["down"]) - float(start_truth["down"])) < 0.05
    assert end_truth["mode"] == "OFFBOARD"
    # yaw ignored and yaw_rate 0: the heading holds while the vehicle translates
    assert abs(math.remainder(link.telemetry.yaw_rad - start_yaw, 2 * math.pi)) < 0.02

    # unicycle-style body command: forward 1 m/s, yaw rate 0.6 rad/s
    yaw0 = link.telemetry.yaw_rad
    def body_step() -> None:
        now = time.monotonic()
        link.poll(now)
        if now >= next_step[0]:
            link.send_body_velocity(1.0, 0.0, 0.6)
            next_step[0] = max(next_step[0] + period_s, now)
    wait_until(lambda: math.remainder(link.telemetry.yaw_rad - yaw0, 2 * math.pi) > 0.4, 3.0,
               "heading turns right under a positive yaw rate", body_step)

    assert finished(link, link.hold()) is CommandResult.ACCEPTED
    wait_until(lambda: link.telemetry.mode is FlightMode.HOLD, 3.0, "mode HOLD", pump)
    wait_until(lambda: np.linalg.norm(link.telemetry.vel_ned_m_s) < 0.1, 5.0, "stopped in HOLD", pump)
    assert finished(link, link.land()) is CommandResult.ACCEPTED
    wait_until(lambda: link.telemetry.landed_state is LandedState.ON_GROUND, 10.0, "landed", pump)
    disarm = link.disarm()
    assert finished(link, disarm) is CommandResult.ACCEPTED
    wait_until(lambda: not link.telemetry.armed, 3.0, "disarmed in HEARTBEAT", pump)
    wait_until(lambda: mock.last_truth(1)["armed"] is False, 2.0, "truth shows disarmed")


def test_leaving_the_context_sends_a_hold_setpoint_and_px4_then_holds(mock, links):
    with MavlinkVehicleLink(parse_mavlink_url(mock.udpin(0)), 1, mission_origin=HOME) as link:
        link.wait_connected(10.0)
        pump = pump_all(link)
        assert finished(link, link.arm()) is CommandResult.ACCEPTED  # COM_OBL_RC_ACT = 5 (hold) first
        assert finished(link, link.takeoff()) is CommandResult.ACCEPTED
        wait_until(lambda: link.telemetry.landed_state is LandedState.IN_AIR
                   and link.telemetry.mode is FlightMode.HOLD, 10.0, "airborne in HOLD", pump)
        east = np.array([0.0, 1.5, 0.0])

        def step() -> None:
            link.poll(time.monotonic())
            link.send_velocity_ned(east)

        step()
        offboard = link.start_offboard()
        wait_until(lambda: offboard.done and link.telemetry.mode is FlightMode.OFFBOARD
                   and link.telemetry.vel_ned_m_s[1] > 1.2, 5.0, "flying east in OFFBOARD", step, poll_s=0.05)
        sent = link.setpoints_sent
    assert link.setpoints_sent == sent + 1  # __exit__: exactly one zero-velocity setpoint
    # the mock stops the vehicle on the zero setpoint, then the offboard-loss action is Hold
    wait_until(lambda: abs(float(mock.last_truth(1)["v_east"])) < 0.05, 3.0, "vehicle stopped (truth)")
    wait_until(lambda: mock.last_truth(1)["mode"] == "AUTO.LOITER", 5.0, "offboard loss -> Hold, not RTL (truth)")
    assert mock.last_truth(1)["armed"] is True and mock.last_truth(1)["landed"] is False


@pytest.mark.parametrize("mock", [["--kinematics", "unicycle"]], indirect=True)
def test_a_unicycle_flies_along_its_heading_on_body_setpoints(mock, links):
    link = links(mock.udpout(1), 2)
    link.wait_connected(10.0)
    pump = pump_all(link)
    assert finished(link, link.arm()) is CommandResult.ACCEPTED
    assert finished(link, link.takeoff()) is CommandResult.ACCEPTED
    wait_until(lambda: link.telemetry.landed_state is LandedState.IN_AIR
               and link.telemetry.mode is FlightMode.HOLD, 10.0, "airborne in HOLD", pump)
    next_step = [time.monotonic()]

    def step() -> None:  # 20 Hz: forward 1 m/s, turning right at 0.5 rad/s
        now = time.monotonic()
        link.poll(now)
        if now >= next_step[0]:
            link.send_body_velocity(1.0, 0.0, 0.5)
            next_step[0] = max(next_step[0] + 0.05, now)

    step()
    offboard = link.start_offboard()
    wait_until(lambda: offboard.done and link.telemetry.mode is FlightMode.OFFBOARD, 3.0, "OFFBOARD", step)
    assert offboard.result is CommandResult.ACCEPTED
    yaw0 = link.telemetry.yaw_rad
    wait_until(lambda: math.remainder(link.telemetry.yaw_rad - yaw0, 2 * math.pi) > 0.6, 4.0,
               "turned by 0.6 rad", step)
    t = link.telemetry
    course = math.atan2(t.vel_ned_m_s[1], t.vel_ned_m_s[0])
    assert abs(math.remainder(course - t.yaw_rad, 2 * math.pi)) < 0.2  # moving along its heading
    assert np.linalg.norm(horizontal(t.vel_ned_m_s)) == pytest.approx(1.0, abs=0.15)
    truth = mock.last_truth(2)
    assert abs(math.remainder(float(truth["yaw"]) - t.yaw_rad, 2 * math.pi)) < 0.15
    assert finished(link, link.hold()) is CommandResult.ACCEPTED


def test_strangers_spraying_the_link_port_change_nothing(mock, links):
    link = links(mock.udpin(0), 1)
    link.wait_connected(10.0)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:
        codec = M.MAVLink(None, srcSystem=1, srcComponent=1)
        spoof = M.MAVLink_heartbeat_message(2, 12, 129, 393216, 4, 3).pack(codec)  # "armed, OFFBOARD"
        for payload in (spoof, b"\xfd" * 40, os.urandom(300), b""):
            stranger.sendto(payload, ("127.0.0.1", link.local_port))
    wait_until(lambda: link.drops["foreign_address"] >= 3, 2.0, "stranger datagrams dropped", pump_all(link))
    assert not link.telemetry.armed and link.telemetry.mode is FlightMode.HOLD
    assert finished(link, link.read_param("MAV_SYS_ID")) is CommandResult.ACCEPTED


def test_wait_connected_times_out_with_a_message_naming_sysid_and_endpoint(links):
    port = free_udp_port_block(1)
    link = links(f"udpin://127.0.0.1:{port}", 3)
    with pytest.raises(VehicleTimeoutError, match=rf"no HEARTBEAT from sysid 3 on udpin:127\.0\.0\.1:{port} within 0\.3 s"):
        link.wait_connected(0.3)


# ---------------------------------------------------------------------------- against a raw autopilot


class RawAutopilot:
    """A UDP socket that plays autopilot ``sysid``/compid 1 with its own pymavlink codec."""

    def __init__(self, sysid: int, link_port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.dest = ("127.0.0.1", link_port)
        self.mav = M.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.rx = M.MAVLink(None)
        self.received: list[object] = []

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.dest)
        self.mav.seq = (self.mav.seq + 1) & 0xFF

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.dest)

    def drain(self) -> list[object]:
        while True:
            try:
                data = self.sock.recv(65535)
            except BlockingIOError:
                break
            self.received += [m for m in self.rx.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
        return self.received

    def of_type(self, name: str) -> list:
        return [m for m in self.drain() if m.get_type() == name]

    def commands(self, command_id: int) -> list:
        return [m for m in self.of_type("COMMAND_LONG") if m.command == command_id]

    def hello(self) -> None:
        self.send(M.MAVLink_heartbeat_message(2, 12, 29, 50593792, 3, 3))
        self.send(M.MAVLink_gps_global_origin_message(473977420, 85455940, 488000, 0))

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def raw(links) -> Iterator[tuple[MavlinkVehicleLink, RawAutopilot]]:
    port = free_udp_port_block(1)
    link = links(f"udpin://127.0.0.1:{port}", 7)
    ap = RawAutopilot(7, port)
    ap.hello()
    link.wait_connected(3.0)
    ap.drain()
    ap.received.clear()
    try:
        yield link, ap
    finally:
        ap.close()


def test_garbage_from_the_vehicle_is_counted_and_the_link_keeps_working(raw):
    link, ap = raw
    good = M.MAVLink_local_position_ned_message(1000, 1.0, 2.0, -3.0, 0.1, 0.2, -0.3).pack(ap.mav)
    corrupt = bytearray(good)
    corrupt[12] ^= 0xFF
    ap.send_raw(bytes(corrupt))  # CRC mismatch
    ap.send_raw(good[:-5])  # truncated
    ap.send_raw(os.urandom(200))
    ap.send_raw(b"\xfd\xff" + bytes(10))
    ap.send(M.MAVLink_gps_global_origin_message(950000000, 0, 0, 0))  # latitude 95 deg
    ap.send(M.MAVLink_extended_sys_state_message(0, 9))  # no such landed state
    other = M.MAVLink(None, srcSystem=8, srcComponent=1)
    ap.send_raw(M.MAVLink_heartbeat_message(2, 12, 157, 393216, 4, 3).pack(other))  # another vehicle
    ap.send(M.MAVLink_local_position_ned_message(2000, 4.0, 5.0, -6.0, 0.0, 0.0, 0.0))
    wait_until(lambda: link.telemetry.local_pos_ned_m[0] == 4.0, 2.0, "good frame after the garbage",
               pump_all(link))
    assert link.drops["bad_crc"] >= 1 and link.drops["bad_values"] == 2 and link.drops["foreign_sysid"] == 1
    assert link.drops["truncated"] + link.drops["bad_frame"] >= 1
    assert link.frame_map is not None and link.frame_map.vehicle_origin.lat_deg == pytest.approx(47.397742)
    assert not link.telemetry.armed


def test_commands_are_resent_identically_until_acked(raw):
    link, ap = raw
    handle = link.arm()
    param_sets = wait_until(lambda: ap.of_type("PARAM_SET"), 2.0, "PARAM_SET COM_OBL_RC_ACT", pump_all(link))
    first = param_sets[0]
    assert first.param_id == "COM_OBL_RC_ACT" and decode_param_int32(first.param_value) == 5
    assert not ap.commands(400)  # arming waits for the failsafe parameter
    ap.send(M.MAVLink_param_value_message(b"COM_OBL_RC_ACT", first.param_value, M.MAV_PARAM_TYPE_INT32, 1, 0))
    wait_until(lambda: len(ap.commands(400)) >= 3, 3.0, "arm sent three times", pump_all(link))
    arms = ap.commands(400)
    assert len({bytes(m.get_payload()) for m in arms}) == 1  # identical resends
    cmd = arms[0]
    assert (cmd.command, cmd.param1, cmd.target_system, cmd.target_component) == (400, 1.0, 7, 1)
    assert all(math.isnan(p) for p in (cmd.param2, cmd.param3, cmd.param4, cmd.param5, cmd.param6, cmd.param7))
    ap.send(M.MAVLink_command_ack_message(400, 0, 0, 0, 99, 99))  # addressed to someone else
    ap.send(M.MAVLink_command_ack_message(400, 0, 0, 0, link.source_sysid, link.source_compid))
    assert finished(link, handle) is CommandResult.ACCEPTED and 3 <= handle.sends <= 4
    assert link.drops["ack_not_for_us"] == 1

    silent = link.disarm()
    assert finished(link, silent, timeout_s=4.0) is CommandResult.TIMEOUT
    assert silent.sends == 4  # 1 + 3 retries, 0.5 s apart


def test_do_set_mode_takes_the_first_ack_and_keeps_the_second(raw):
    link, ap = raw
    link.send_velocity_ned(np.zeros(3))
    first = link.start_offboard()
    # Not before COM_OBL_RC_ACT is confirmed: an agent taking over an airborne vehicle never
    # armed it, and PX4's default offboard-loss action is RTL.
    param_sets = wait_until(lambda: ap.of_type("PARAM_SET"), 2.0, "PARAM_SET COM_OBL_RC_ACT",
                            pump_all(link))
    assert param_sets[0].param_id == "COM_OBL_RC_ACT" and not ap.commands(176)
    ap.send(M.MAVLink_param_value_message(b"COM_OBL_RC_ACT", param_sets[0].param_value,
                                          M.MAV_PARAM_TYPE_INT32, 1, 0))
    wait_until(lambda: ap.commands(176), 2.0, "DO_SET_MODE sent", pump_all(link))
    ap.send(M.MAVLink_command_ack_message(176, 0, 0, 0, link.source_sysid, link.source_compid))
    ap.send(M.MAVLink_command_ack_message(176, 1, 0, 0, link.source_sysid, link.source_compid))
    assert finished(link, first) is CommandResult.ACCEPTED
    wait_until(lambda: first.followup_result is not None, 1.0, "second ACK recorded", pump_all(link))
    assert first.followup_result is CommandResult.TEMPORARILY_REJECTED
    second = link.hold()  # a new DO_SET_MODE is not resolved by the old pair's second ACK
    wait_until(lambda: len(ap.commands(176)) >= 2, 2.0, "second DO_SET_MODE sent", pump_all(link))
    assert not second.done
    ap.send(M.MAVLink_command_ack_message(176, 2, 0, 0, link.source_sysid, link.source_compid))
    assert finished(link, second) is CommandResult.DENIED


def test_setpoints_are_encoded_as_documented_and_never_resent(raw):
    link, ap = raw
    assert link.start_offboard().result is CommandResult.NO_SETPOINT
    assert link.send_velocity_ned(np.array([1.0, -2.0, 0.5]))
    assert link.send_body_velocity(1.5, -0.2, 0.3)
    # poll until our next 1 Hz HEARTBEAT has gone out: time enough for any blind resend to show
    wait_until(lambda: ap.of_type("HEARTBEAT"), 2.0, "a HEARTBEAT from the link", pump_all(link))
    sps = ap.of_type("SET_POSITION_TARGET_LOCAL_NED")
    assert len(sps) == 2 and link.setpoints_sent == 2  # no blind resends between control steps
    ned, body = sps
    assert (ned.coordinate_frame, ned.type_mask, ned.target_system, ned.target_component) == (
        M.MAV_FRAME_LOCAL_NED, NED_VELOCITY_TYPE_MASK, 7, 1)
    assert (ned.vx, ned.vy, ned.vz, ned.yaw_rate) == (1.0, -2.0, 0.5, 0.0)
    assert (body.coordinate_frame, body.type_mask) == (M.MAV_FRAME_BODY_NED, 0x5C7)
    assert (body.vx, body.vy, body.vz) == pytest.approx((1.5, 0.0, -0.2)) and body.yaw_rate == pytest.approx(0.3)
    heartbeats = ap.of_type("HEARTBEAT")
    assert heartbeats and heartbeats[0].type == M.MAV_TYPE_GCS
    assert (heartbeats[0].get_srcSystem(), heartbeats[0].get_srcComponent()) == (7, M.MAV_COMP_ID_ONBOARD_COMPUTER)
    with pytest.raises(ValueError, match="3 finite numbers"):
        link.send_velocity_ned(np.array([1.0, math.nan, 0.0]))
    with pytest.raises(ValueError, match="cannot be encoded bytewise"):
        link.set_param("SYS_AUTOSTART", 0x7F800001)  # a signalling-NaN bit pattern
    with pytest.raises(ValueError, match="1..16 ASCII"):
        link.read_param("A_NAME_LONGER_THAN_16")
