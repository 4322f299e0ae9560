"""30 % random loss on every Zenoh packet of a whole ``swarmlink run`` (router, agents, monitor
in one network namespace; MAVLink spared): the flight may be slow, but it is safe and its
summary is honest."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from _netns import Namespace
from judging import fig3_with
from swarmlink.mission import load_mission

pytestmark = pytest.mark.faults

REPO = Path(__file__).resolve().parents[2]
MAVLINK_PORTS = (14540, 14599)
RUN_TIMEOUT_S = 240.0


def test_at_30_percent_loss_every_vehicle_lands_clear_and_the_summary_says_what_it_missed(
        tmp_path: Path) -> None:
    # docs/swarm-bus.md's advice for a lossy radio: neighbours' states may be 2 s old before hovering,
    # and the machine's TCP re-send timers tuned (20 ms to 1 s instead of 200 ms to 120 s).
    path = fig3_with(tmp_path, "{tolerance: 0.01, timeout_s: 12, hold_s: 0.5}\nnetwork: "
                     "{stale_after_s: 2.0}", "fig3-lossy.yaml")
    mission = load_mission(path)
    run_dir = tmp_path / "run"
    with Namespace() as ns:
        ns.tune_tcp_for_loss()
        ns.lose(30, spare_udp_ports=[MAVLINK_PORTS])
        proc = ns.popen([sys.executable, "-m", "swarmlink", "run", str(path), "--json",
                         "--kinematics", "ideal", "--run-dir", str(run_dir),
                         "--mock-param", "MPC_LAND_SPEED=1.5", "COM_DISARM_LAND=0.5"],
                        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
        try:
            out, err = proc.communicate(timeout=RUN_TIMEOUT_S)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate(timeout=30)
    lines = out.strip().splitlines()
    assert len(lines) == 1, f"exit {proc.returncode}, no summary; stderr:\n{err[-3000:]}"
    summary = json.loads(lines[0])
    assert proc.returncode == (0 if summary["ok"] else 1), err[-3000:]
    assert summary["no_exit_line"] == [], "every agent must have given its account"
    assert all(v["landed_disarmed"] is True and v["final_phase"] == "landed"
               for v in summary["vehicles"].values()), summary["vehicles"]
    true = summary["truth"]
    assert true["min_obstacle_clearance"] > 0.0
    assert true["min_inter_agent_distance"] > 2 * mission.avoidance.agent_radius_m
    # The monitor hears through the same lossy bus: it must say its view had holes.
    assert summary["monitor_gaps_s"] > 0.0
    if summary["ok"]:
        assert summary["converged"] and summary["time_s"] > 0.0
