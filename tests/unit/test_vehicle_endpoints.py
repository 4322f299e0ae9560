"""Which MAVLink endpoint and system id each vehicle gets when nobody names one: the one PX4 SITL
rule (``vehicle_link.px4_sitl_endpoint``) as the agent and the launcher apply it."""

from __future__ import annotations

import pytest

from swarmlink.agent import AgentOptions, resolve_vehicle_endpoint
from swarmlink.errors import RunOptionsError
from swarmlink.launcher import RunOptions, check_options
from swarmlink.mission import parse_mission
from swarmlink.transport.vehicle_link import MavlinkEndpoint, parse_mavlink_url, px4_sitl_endpoint


def _mission(n: int, first: str = "") -> str:
    rows = [f"  - {{id: v{k}, start: [0.0, {2.0 * k}, -2.0]{first if k == 0 else ''}}}"
            for k in range(n)]
    return ("swarmlink: 1\nname: ports\ncontrol: {task: consensus, max_speed: 1.0}\n"
            "graph: ring\nvehicles:\n" + "\n".join(rows) + "\n")


def test_the_sitl_layout_moves_with_host_and_port_base():
    assert px4_sitl_endpoint(2, host="127.0.0.1", port_base=20000) == (
        MavlinkEndpoint("udpin", "127.0.0.1", 20002), 3)


@pytest.mark.parametrize("url", ["udpin://0.0.0.0:14540", "udpout://10.0.0.7:14580",
                                 "udpin://[::1]:65535"])
def test_an_endpoint_url_is_mavsdk_spelling_and_parses_back(url):
    assert parse_mavlink_url(url).url == url


def test_the_agent_takes_the_flag_then_the_mission_then_the_sitl_default():
    mission = parse_mission(_mission(3, first=", mavlink: 'udpout://10.0.0.7:14580', sysid: 42"),
                            "ports.yaml")
    assert resolve_vehicle_endpoint(mission, AgentOptions("v2")) == ("udpin://0.0.0.0:14542", 3)
    assert resolve_vehicle_endpoint(mission, AgentOptions("v0")) == ("udpout://10.0.0.7:14580", 42)
    flags = AgentOptions("v0", mavlink_url="udpin://127.0.0.1:15000", sysid=7)
    assert resolve_vehicle_endpoint(mission, flags) == ("udpin://127.0.0.1:15000", 7)
    assert resolve_vehicle_endpoint(mission, AgentOptions("v1", sysid=9)) == (
        "udpin://0.0.0.0:14541", 9)


def test_a_run_refuses_more_vehicles_than_mavlink_has_system_ids():
    check_options(parse_mission(_mission(254), "ports.yaml"), RunOptions())
    with pytest.raises(RunOptionsError, match=r"at most 254 vehicles .*; the mission has 255"):
        check_options(parse_mission(_mission(255), "ports.yaml"), RunOptions())
