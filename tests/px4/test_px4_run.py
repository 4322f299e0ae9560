"""``swarmlink run --px4-sitl``: a whole mission flown on real PX4 SITL SIH, judged on SIH's truth.

One run of paper-fig3 (three PX4 instances 0-2 on PX4's own ports, so these tests run one at a
time and never beside another PX4 SITL). What it must show: the launcher boots, flies and stops
real PX4; the swarm converges and lands; SIH's true states land in the truth file in the mock's
format and mission frame; the summary's true figures are those of that file; nothing is left
running. What it cannot yet promise on PX4 (its ~0.6 s velocity lag) is a positive clearance
from the obstacle: that is asserted only as "avoidance acted" here, and the figure is printed.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from swarmlink.mission import load_mission
from swarmlink.truth import read_truth, truth_safety

pytestmark = pytest.mark.px4

REPO = Path(__file__).resolve().parents[2]
FIG3 = REPO / "missions" / "paper-fig3.yaml"
#: Each PX4's local frame is 0.1-0.5 m off the truth, so the formation the agents reach is off
#: the target shape by up to the difference of two such errors.
TRUE_SHAPE_TOLERANCE_M = 1.5


def px4_build() -> str:
    build = os.environ.get("SWARMLINK_PX4_SITL")
    if not build:
        pytest.skip("SWARMLINK_PX4_SITL unset: set it to a PX4 SITL build folder (bin/px4, etc) "
                    "to fly real PX4")
    return build


def live_px4(pids: dict[str, int]) -> list[str]:
    alive = []
    for name, pid in pids.items():
        try:
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            continue
        if b"px4" in cmdline:
            alive.append(f"{name} (pid {pid})")
    return alive


def test_paper_fig3_on_px4_sitl_converges_lands_and_records_the_truth(tmp_path):
    build = px4_build()
    mission = load_mission(str(FIG3))
    run_dir, truth_path = tmp_path / "run", tmp_path / "truth.jsonl"
    proc = subprocess.run(
        [sys.executable, "-m", "swarmlink", "run", str(FIG3), "--px4-sitl", build, "--json",
         "--run-dir", str(run_dir), "--truth", str(truth_path)],
        capture_output=True, text=True, timeout=420, cwd=tmp_path)
    pids = json.loads((run_dir / "pids.json").read_text())["children"]
    assert not live_px4(pids), f"PX4 left running: {live_px4(pids)}"
    assert proc.returncode == 0, f"exit {proc.returncode}\n{proc.stderr[-3000:]}"
    summary = json.loads(proc.stdout)
    assert summary["converged"] is True
    assert all(v == {"exit_code": 0, "final_phase": "landed"} for v in summary["vehicles"].values())
    assert sorted(n for n in pids if n.startswith("px4-")) == ["px4-0", "px4-1", "px4-2"]

    # SIH's truth: every vehicle, in the mission frame, ending landed and disarmed.
    tracks = read_truth(truth_path)
    assert sorted(tracks) == [1, 2, 3]
    for sysid, track in tracks.items():
        start = np.array(mission.vehicles[sysid - 1].start_ned_m)
        assert np.linalg.norm(track.pos_ned_m[0, :2] - start[:2]) < 1.0, \
            f"sysid {sysid} booted at {track.pos_ned_m[0]}, not below its start {start}"
        assert not track.armed[-1] and track.landed[-1], f"sysid {sysid} did not land and disarm"
        assert track.pos_ned_m[:, 2].min() < -3.0, f"sysid {sysid} never flew (truth)"

    # The formation the swarm held when it converged, on truth, against the target shape.
    t_converged = summary["phases"]["converged"]
    pos = np.array([[np.interp(t_converged, tracks[s].times_s, tracks[s].pos_ned_m[:, a])
                     for a in range(3)] for s in (1, 2, 3)])
    targets = np.array([v.target_ned_m for v in mission.vehicles])
    shape_error = np.linalg.norm((pos - pos.mean(0)) - (targets - targets.mean(0)), axis=1)
    assert shape_error.max() < TRUE_SHAPE_TOLERANCE_M, f"true formation error {shape_error} m"

    # The summary's true figures are those of the truth file; avoidance acted (r1 had the
    # obstacle in its way: it came within the trigger distance, and not through the obstacle).
    obstacles = mission.obstacles
    centers = np.array([o.center_ned_m for o in obstacles])
    radii = np.array([o.radius_m for o in obstacles])
    own = truth_safety(tracks, [1, 2, 3], centers, radii)
    true = summary["truth"]
    assert true["min_obstacle_clearance"] == pytest.approx(own["min_obstacle_clearance"], abs=0.05)
    assert true["min_inter_agent_distance"] == pytest.approx(own["min_inter_agent_distance"],
                                                             abs=0.05)
    clearance = true["min_obstacle_clearance"]
    assert -radii[0] / 2 < clearance < mission.avoidance.trigger_distance_m, \
        f"true clearance {clearance} m"
    print(f"fig3 on PX4: formation {summary['time_s']:.1f} s, true clearance {clearance:.3f} m, "
          f"closest true pair {true['min_inter_agent_distance']:.2f} m, shape error "
          f"{shape_error.max():.2f} m")
