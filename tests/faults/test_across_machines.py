"""A swarm across machines: each vehicle's agent on its own "companion computer" (a network
namespace with its own mock vehicle), joined over veth links to two routers on two other
machines, flies paper-fig3 and lands although one router dies.

The ground router dies while the first agents wait at the start barrier and before the last
agent starts: that agent can find the swarm only through the relay router, and the whole
formation is flown without the ground router."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from _netns import Lan
from judging import fig3_with
from swarmlink.launcher import mission_home
from swarmlink.mission import load_mission
from swarmlink.truth import read_truth, truth_safety

pytestmark = pytest.mark.faults

ROUTER_PORT = 7447
FLIGHT_TIMEOUT_S = 150.0


def _wait_for(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(0.2)


def test_a_swarm_over_five_machines_flies_on_when_one_of_two_routers_dies(tmp_path: Path) -> None:
    mission_path = fig3_with(tmp_path, "{tolerance: 0.01, timeout_s: 60, hold_s: 0.5}", "fig3.yaml")
    mission = load_mission(mission_path)
    home = mission_home(mission)
    home_arg = f"{home.lat_deg:.7f},{home.lon_deg:.7f},{home.alt_m:.7f}"
    procs: dict[str, subprocess.Popen[bytes]] = {}
    files = []

    def start(name: str, host, argv: list[str]) -> None:
        out = open(tmp_path / f"{name}.out", "wb")
        err = open(tmp_path / f"{name}.log", "wb")
        files.extend((out, err))
        procs[name] = host.popen(argv, stdout=out, stderr=err)

    with Lan(["ground", "relay", *mission.ids]) as lan:
        routers = [f"tcp/{lan.address[h]}:{ROUTER_PORT}" for h in ("ground", "relay")]
        try:
            start("router-ground", lan.hosts["ground"], [
                sys.executable, "-m", "swarmlink", "router", "--listen", routers[0]])
            start("router-relay", lan.hosts["relay"], [
                sys.executable, "-m", "swarmlink", "router", "--listen", routers[1],
                "--connect", routers[0]])
            for k, vehicle in enumerate(mission.vehicles):
                start(f"mock-{vehicle.id}", lan.hosts[vehicle.id], [
                    sys.executable, "-m", "mock_vehicle", "--count", "1", "--sysid", str(k + 1),
                    "--home", home_arg, "--spawn", f"{vehicle.start_ned_m[0]},{vehicle.start_ned_m[1]}",
                    "--onboard-port", "14540", "--bind-port", "14580", "--no-gcs",
                    "--kinematics", "ideal", "--truth", str(tmp_path / f"truth-{vehicle.id}.jsonl"),
                    "--param", "MPC_LAND_SPEED=1.5", "COM_DISARM_LAND=0.5"])

            def start_agent(k: int) -> None:
                vehicle_id = mission.ids[k]
                start(f"agent-{vehicle_id}", lan.hosts[vehicle_id], [
                    sys.executable, "-m", "swarmlink", "agent", "--mission", str(mission_path),
                    "--vehicle", vehicle_id, "--mavlink", "udpin://0.0.0.0:14540",
                    "--sysid", str(k + 1), "--origin", home_arg,
                    "--zenoh-connect", routers[0], "--zenoh-connect", routers[1],
                    "--zenoh-listen", f"tcp/{lan.address[vehicle_id]}:0"])

            first = mission.ids[:-1]
            for k in range(len(first)):
                start_agent(k)
            _wait_for(lambda: all("-> barrier" in (tmp_path / f"agent-{v}.log").read_text()
                                  for v in first), 90.0, "the first agents to reach the barrier")
            procs["router-ground"].send_signal(signal.SIGKILL)  # the ground station's router dies
            procs["router-ground"].wait(timeout=10)
            start_agent(len(mission.ids) - 1)
            agents = [procs[f"agent-{v}"] for v in mission.ids]
            _wait_for(lambda: all(p.poll() is not None for p in agents), FLIGHT_TIMEOUT_S,
                      "every agent to land and exit")
        finally:
            for proc in procs.values():
                if proc.poll() is None:
                    proc.send_signal(signal.SIGINT)
            for proc in procs.values():
                try:
                    proc.wait(timeout=15)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(timeout=10)
            for f in files:
                f.close()
    for vehicle_id in mission.ids:
        log = (tmp_path / f"agent-{vehicle_id}.log").read_text()
        assert procs[f"agent-{vehicle_id}"].returncode == 0, f"agent {vehicle_id}:\n{log[-3000:]}"
        line = json.loads((tmp_path / f"agent-{vehicle_id}.out").read_text().strip().splitlines()[-1])
        assert line["final_phase"] == "landed" and line["failure"] is None
        assert "converged" in line["phase_started_s"]
        assert line["phase_started_s"]["converged"] > line["phase_started_s"]["formation"]
    tracks = {}
    for vehicle_id in mission.ids:
        tracks.update(read_truth(tmp_path / f"truth-{vehicle_id}.jsonl"))
    centers = [o.center_ned_m for o in mission.obstacles]
    radii = [o.radius_m for o in mission.obstacles]
    safety = truth_safety(tracks, list(range(1, len(mission.ids) + 1)),
                          np.array(centers, dtype=float).reshape(-1, 3), np.array(radii, dtype=float))
    assert safety["min_obstacle_clearance"] > 0.0
    assert safety["min_inter_agent_distance"] > 2 * mission.avoidance.agent_radius_m
