"""How a finished ``swarmlink run`` of paper-fig3 is judged on ground truth, the same way for the
PX4-like mock (tests/e2e) and for real PX4 SITL (tests/px4): what passes on one must pass on the
other. Truth is the truth file (the mock's, or SIH's via the launcher), never the agents' word.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from swarmlink.mission import Mission
from swarmlink.truth import read_truth, truth_safety

REPO = Path(__file__).resolve().parents[1]


def fig3_with(tmp_path: Path, convergence: str, name: str) -> Path:
    """missions/paper-fig3.yaml with another ``convergence:`` mapping, as ``tmp_path/name``."""
    text = (REPO / "missions" / "paper-fig3.yaml").read_text()
    old = "convergence: {tolerance: 0.01, timeout_s: 120}"
    assert old in text, "paper-fig3.yaml changed its convergence line; update this test"
    path = tmp_path / name
    path.write_text(text.replace(old, f"convergence: {convergence}"))
    return path


def settling_fig3(tmp_path: Path) -> Path:
    """paper-fig3 with a tolerance PX4's estimator lets the reported V hold.

    The shipped 0.01 (in units of V: about 5 cm of formation error) is about the noise of
    PX4's position estimate: the reported V crosses it back and forth, and one run in four on
    PX4 SITL never held it for ``hold_s`` (measured; docs/px4.md). 0.1 is
    about 15 cm.
    """
    return fig3_with(tmp_path, "{tolerance: 0.1, timeout_s: 90, hold_s: 1.0}", "fig3-settling.yaml")


#: Each vehicle's reported frame is 0.1-0.5 m off the truth (PX4's EKF; the mock models it), so
#: the formation the agents reach is off the target shape by up to the difference of two errors.
TRUE_SHAPE_TOLERANCE_M = 1.5


def judge_fig3_run(mission: Mission, summary: dict[str, Any], truth_path: Path) -> dict[str, float]:
    """Assert what a good run of paper-fig3 shows on truth; return its figures.

    Converged and every vehicle landed (exit 0); every vehicle in the truth file, booted below
    its start, flew, and ended landed and disarmed; the formation held when the swarm converged
    is the target shape; the summary's true figures are the truth file's; the obstacle made r1
    avoid it (true clearance below the trigger distance) and nobody entered it (true clearance
    positive: on PX4 SITL 13 runs of 13 since the velocity-bias correction, the least 0.26 m;
    README.md's "What holds on real PX4").
    """
    n = len(mission.vehicles)
    assert summary["converged"] is True, summary
    assert all(v == {"exit_code": 0, "final_phase": "landed", "restarts": 0,
                     "landed_disarmed": True, "forced_disarm": False}
               for v in summary["vehicles"].values()), summary["vehicles"]
    tracks = read_truth(truth_path)
    assert sorted(tracks) == list(range(1, n + 1)), f"truth has sysids {sorted(tracks)}"
    for sysid, track in tracks.items():
        start = np.array(mission.vehicles[sysid - 1].start_ned_m)
        assert np.linalg.norm(track.pos_ned_m[0, :2] - start[:2]) < 1.0, \
            f"sysid {sysid} booted at {track.pos_ned_m[0]}, not below its start {start}"
        assert not track.armed[-1] and track.landed[-1], f"sysid {sysid} did not land and disarm"
        assert track.pos_ned_m[:, 2].min() < -3.0, f"sysid {sysid} never flew (truth)"

    t_converged = summary["phases"]["converged"]
    pos = np.array([[np.interp(t_converged, tracks[s].times_s, tracks[s].pos_ned_m[:, a])
                     for a in range(3)] for s in range(1, n + 1)])
    targets = np.array([v.target_ned_m for v in mission.vehicles])
    shape_error = np.linalg.norm((pos - pos.mean(0)) - (targets - targets.mean(0)), axis=1)
    assert shape_error.max() < TRUE_SHAPE_TOLERANCE_M, f"true formation error {shape_error} m"

    centers = np.array([o.center_ned_m for o in mission.obstacles])
    radii = np.array([o.radius_m for o in mission.obstacles])
    own = truth_safety(tracks, list(range(1, n + 1)), centers, radii)
    true = summary["truth"]
    for key in ("min_obstacle_clearance", "min_inter_agent_distance"):
        assert abs(true[key] - own[key]) < 0.05, (key, true, own)
    clearance = float(true["min_obstacle_clearance"])
    assert 0.0 < clearance < mission.avoidance.trigger_distance_m, f"true clearance {clearance} m"
    return {"time_s": float(summary["time_s"]), "true_clearance_m": clearance,
            "closest_true_pair_m": float(true["min_inter_agent_distance"]),
            "shape_error_m": float(shape_error.max())}
