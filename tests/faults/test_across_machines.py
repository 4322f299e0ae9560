"""A swarm across machines: each vehicle's agent on its own "companion computer" (a network
namespace with its own mock vehicle), joined over veth links to two routers on two more
machines (``_field.Field``).

One flight shows three things:

* the ground router dies while the first agents wait at the start barrier and before the last
  agent starts: that agent can find the swarm only through the relay router, and the whole
  formation is flown without the ground router;
* one vehicle's machine is cut off for 2 s during the formation (silently, at the switch):
  only it and its two ring neighbours hover, the others fly on;
* after the heal it is heard again and everyone resumes within 1.25 s, and the swarm
  converges and lands. Every machine runs with the TCP re-send timers docs/swarm-bus.md gives a lossy
  link: the next re-send after the heal comes within their 1 s cap (the lowest the kernel
  takes), where the kernel's own backoff made it 1.1-1.3 s (docs/swarm-bus.md).
"""

from __future__ import annotations

import signal
import time
from pathlib import Path

import numpy as np
import pytest

from _field import Field, flight_gaps, ring_mission
from swarmlink.mission import load_mission
from swarmlink.truth import read_truth, truth_safety
from waiting import wait_until

pytestmark = pytest.mark.faults

FLIGHT_TIMEOUT_S = 150.0
CUT_S = 2.0
RESUMED_WITHIN_S = 1.25


def test_a_swarm_over_seven_machines_survives_a_dead_router_and_a_cut(tmp_path: Path) -> None:
    path = tmp_path / "ring-5.yaml"
    path.write_text(ring_mission(5, hold_s=4.0))
    mission = load_mission(path)
    ids = mission.ids  # v1..v5; v1's ring neighbours are v2 and v5
    with Field(mission, tmp_path, tune_tcp_for_loss=True) as field:
        field.start_routers()
        for k in range(len(ids)):
            field.start_vehicle(k)
        for k in range(len(ids) - 1):
            field.start_agent(k)
        wait_until(lambda: all("-> barrier" in field.log(f"agent-{v}") for v in ids[:-1]), 90.0,
                 "the first agents to reach the barrier", poll_s=0.1)
        ground = field.procs["router-ground"]
        ground.send_signal(signal.SIGKILL)  # the ground station's router dies
        ground.wait(timeout=10)
        field.start_agent(len(ids) - 1)
        wait_until(lambda: all("-> formation" in field.log(f"agent-{v}") for v in ids), 60.0,
                 "the formation to start without the ground router", poll_s=0.1)
        time.sleep(1.0)
        field.lan.partition("v1")
        time.sleep(CUT_S)
        field.lan.heal()
        healed_s = time.monotonic() - field.epoch_s
        wait_until(field.agents_done, FLIGHT_TIMEOUT_S, "every agent to land and exit", poll_s=0.1)
        lines = {v: field.exit_line(v) for v in ids}
        codes = {v: field.procs[f"agent-{v}"].returncode for v in ids}
    for vehicle_id, line in lines.items():
        assert codes[vehicle_id] == 0, f"agent {vehicle_id}: {line}"
        assert line["final_phase"] == "landed" and line["failure"] is None
        started = line["phase_started_s"]
        assert "converged" in started and started["converged"] > started["formation"]
    gaps = {v: flight_gaps(tmp_path / f"flight-{v}.csv") for v in ids}
    for far in ("v3", "v4"):
        assert gaps[far] == [], f"{far} is no neighbour of v1 but hovered: {gaps[far]}"
    for near in ("v1", "v2", "v5"):
        assert len(gaps[near]) == 1, f"{near} should hover once, while v1 was cut: {gaps[near]}"
        (hover_from, hover_to), = gaps[near]
        assert hover_from < healed_s - CUT_S + mission.network.stale_after_s + 0.5
        assert healed_s <= hover_to + 0.1 and hover_to < healed_s + RESUMED_WITHIN_S, (
            f"{near} resumed {hover_to - healed_s:.2f} s after the heal")
    tracks = {}
    for vehicle_id in ids:
        tracks.update(read_truth(tmp_path / f"truth-{vehicle_id}.jsonl"))
    safety = truth_safety(tracks, list(range(1, len(ids) + 1)), np.zeros((0, 3)), np.zeros(0))
    assert safety["min_inter_agent_distance"] > 2 * mission.avoidance.agent_radius_m
