"""TruthRecorder against a stand-in for PX4's SIH display link on free loopback ports.

The stand-in sends what PX4 SITL's SIH link sends (HEARTBEAT, HIL_STATE_QUATERNION, and
EXTENDED_SYS_STATE once asked with SET_MESSAGE_INTERVAL), built with pymavlink as an independent
codec. Expected positions come from the WGS-84 radii of curvature (not from swarmlink.geo).
"""

from __future__ import annotations

import json
import math
import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from ports import free_udp_port_block
from swarmlink.geo import GeodeticPoint
from swarmlink.transport.px4_truth import TruthRecorder, px4_mode_name
from waiting import wait_until

ORIGIN = (47.397742, 8.545594, 488.0)
A, F = 6378137.0, 1 / 298.257223563
E2 = F * (2 - F)


def metres_per_degree(lat_deg: float) -> tuple[float, float]:
    s = math.sin(math.radians(lat_deg))
    m = A * (1 - E2) / (1 - E2 * s * s) ** 1.5  # meridian radius
    n = A / math.sqrt(1 - E2 * s * s)  # prime vertical radius
    return math.radians(1) * m, math.radians(1) * n * math.cos(math.radians(lat_deg))


class SihLink:
    """Plays instance k's SIH display link: sends from its port to the recorder's."""

    def __init__(self, sysid: int, port: int, truth_port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.dest = ("127.0.0.1", truth_port)
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.requests: list[object] = []

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.dest)

    def heartbeat(self, custom_mode: int, armed: bool, status: int) -> None:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
            mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        self.send(mavlink.MAVLink_heartbeat_message(2, 12, base, custom_mode, status, 3))

    def state(self, north: float, east: float, down: float, yaw_rad: float) -> None:
        per_lat, per_lon = metres_per_degree(ORIGIN[0])
        lat, lon = ORIGIN[0] + north / per_lat, ORIGIN[1] + east / per_lon
        q = (math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2))
        self.send(mavlink.MAVLink_hil_state_quaternion_message(
            int(time.time() * 1e6), q, 0.0, 0.0, 0.0, round(lat * 1e7), round(lon * 1e7),
            round((ORIGIN[2] - down) * 1000), 120, -50, 30, 0, 0, 0, 0, 0))

    def read_requests(self) -> None:
        try:
            data = self.sock.recv(2048)
        except TimeoutError:
            return
        self.requests += self.mav.parse_buffer(data) or []

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def rig(tmp_path):
    truth_base = free_udp_port_block(2)
    link_base = free_udp_port_block(2, avoid=range(truth_base, truth_base + 2))
    path = tmp_path / "truth.jsonl"
    recorder = TruthRecorder([0, 1], GeodeticPoint(*ORIGIN), path, time.monotonic(),
                             truth_port_base=truth_base, sih_link_port_base=link_base)
    links = [SihLink(k + 1, link_base + k, truth_base + k) for k in (0, 1)]
    with recorder:
        yield recorder, links, path
    for link in links:
        link.close()


def rows(path):
    return [json.loads(x) for x in path.read_text().splitlines() if x.strip()]


def test_true_states_are_written_in_the_mission_frame_with_mode_and_landed_state(rig):
    recorder, (sih, other), path = rig
    offboard = 6 << 16
    sih.heartbeat(offboard, armed=True, status=mavlink.MAV_STATE_ACTIVE)
    wait_until(lambda: recorder.heard(1), 5, "the recorder heard the heartbeat")
    # It asks the link for the land detector's state, addressed to the vehicle's autopilot.
    wait_until(lambda: (sih.read_requests(), [r for r in sih.requests
                                              if r.get_type() == "COMMAND_LONG"])[1], 5,
               "a SET_MESSAGE_INTERVAL request on the SIH link")
    request = next(r for r in sih.requests if r.get_type() == "COMMAND_LONG")
    assert (request.target_system, request.target_component) == (1, 1)
    assert (request.command, request.param1) == (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                                                 mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE)
    sih.send(mavlink.MAVLink_extended_sys_state_message(0, mavlink.MAV_LANDED_STATE_IN_AIR))
    sih.state(12.0, -7.0, -5.0, math.radians(90))
    wait_until(lambda: rows(path), 5, "a truth line")
    got = rows(path)[-1]
    assert got["sysid"] == 1 and got["mode"] == "OFFBOARD"
    assert got["armed"] is True and got["landed"] is False
    assert got["north"] == pytest.approx(12.0, abs=0.02)
    assert got["east"] == pytest.approx(-7.0, abs=0.02)
    assert got["down"] == pytest.approx(-5.0, abs=0.002)
    assert (got["v_north"], got["v_east"], got["v_down"]) == (1.2, -0.5, 0.3)
    assert got["yaw"] == pytest.approx(math.pi / 2, abs=1e-4)
    assert set(got) == {"t", "sysid", "north", "east", "down", "v_north", "v_east", "v_down",
                        "yaw", "mode", "armed", "landed"}  # the mock's truth format


def test_an_instance_is_ready_once_it_says_standby_and_has_sent_a_state(rig):
    recorder, (sih, other), path = rig
    hold = (4 << 16) | (3 << 24)
    sih.heartbeat(hold, armed=False, status=mavlink.MAV_STATE_UNINIT)  # booting: checks fail
    sih.state(0.0, 0.0, 0.0, 0.0)
    wait_until(lambda: recorder.heard(1), 5, "the recorder heard instance 0")
    assert not recorder.ready(1)
    sih.heartbeat(hold, armed=False, status=mavlink.MAV_STATE_STANDBY)
    wait_until(lambda: recorder.ready(1), 5, "instance 0 ready")
    assert not recorder.ready(2) and not recorder.heard(2)
    assert rows(path)[-1]["mode"] == "AUTO.LOITER" and rows(path)[-1]["landed"] is True


def test_garbage_and_other_senders_are_dropped_and_counted(rig):
    recorder, (sih, other), path = rig
    sih.sock.sendto(b"\xfd\x09garbage-that-is-not-mavlink", sih.dest)
    stranger = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    sih.sock.sendto(mavlink.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3).pack(stranger), sih.dest)
    wait_until(lambda: recorder.drops["foreign_sender"] >= 1, 5, "the stranger's heartbeat dropped")
    assert not recorder.heard(1)
    sih.state(1.0, 2.0, -3.0, 0.0)  # and the recorder still works
    wait_until(lambda: rows(path), 5, "a truth line after the garbage")


@pytest.mark.parametrize("custom_mode, name", [
    ((4 << 16) | (2 << 24), "AUTO.TAKEOFF"), ((4 << 16) | (6 << 24), "AUTO.LAND"),
    ((4 << 16) | (5 << 24), "AUTO.RTL"), (3 << 16, "POSCTL"), (6 << 16, "OFFBOARD"),
])
def test_px4_mode_names_match_the_mocks(custom_mode, name):
    assert px4_mode_name(custom_mode) == name
