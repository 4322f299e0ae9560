"""Every mission in missions/ is valid and converges in the simulator with the limits kept."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from swarmlink.mission import load_mission
from swarmlink.sim import simulate

MISSIONS = sorted((Path(__file__).resolve().parents[2] / "missions").glob("*.yaml"))


def test_the_shipped_set_covers_the_issue():
    names = {p.stem for p in MISSIONS}
    assert {"paper-fig3", "paper-fig5"} <= names
    tasks = {load_mission(p).control.task for p in MISSIONS if not load_mission(p).planar}
    assert tasks == {"consensus", "relative_position", "distance", "bearing"}
    assert max(len(load_mission(p).vehicles) for p in MISSIONS) >= 25


@pytest.mark.parametrize("path", MISSIONS, ids=[p.stem for p in MISSIONS])
def test_mission_validates_and_converges(path):
    mission = load_mission(path)
    assert mission.warnings == ()
    result = simulate(mission)
    assert result.converged, f"V = {result.final_lyapunov} after {result.time_s} s"
    assert result.max_speed_m_s <= mission.control.max_speed_m_s + 1e-9
    if mission.obstacles:
        # Nobody enters a true sphere; the margin is kept up to one sampled step.
        step = mission.control.max_speed_m_s / mission.control.rate_hz
        assert result.min_obstacle_clearance_m > mission.avoidance.margin_m - step
    if mission.avoidance.agent_radius_m > 0:
        assert result.min_inter_agent_distance_m >= mission.avoidance.agent_radius_m
    final = np.array([result.final_positions_ned_m[v] for v in mission.ids])
    task = mission.control.task
    targets = mission.targets_ned_m()
    edges = mission.edge_array()
    delta = final[edges[:, 0]] - final[edges[:, 1]]
    delta_star = targets[edges[:, 0]] - targets[edges[:, 1]]
    # The formation error the tolerance allows, in metres (an RMS over edges: one edge may be
    # off by more).
    tolerance_m = mission.formation_error_m(mission.convergence.tolerance)
    assert mission.formation_error_m(result.final_lyapunov) < tolerance_m
    if task == "relative_position":
        np.testing.assert_allclose(delta, delta_star, atol=max(0.1, 3 * tolerance_m))
    elif task == "distance":
        np.testing.assert_allclose(np.linalg.norm(delta, axis=1), np.linalg.norm(delta_star, axis=1),
                                   atol=max(0.05, 3 * tolerance_m))
    elif task == "bearing":
        cos = np.einsum("ij,ij->i", delta, delta_star) / (
            np.linalg.norm(delta, axis=1) * np.linalg.norm(delta_star, axis=1))
        # Each edge's sideways error (RMS within the tolerance; one edge up to 3x) as an angle.
        shortest = np.linalg.norm(delta_star, axis=1).min()
        assert cos.min() > np.cos(min(3 * tolerance_m / shortest, 1.0))
    else:
        # Gathered: neighbours within the tolerance (RMS), but no closer than the vehicles allow.
        assert np.sqrt(np.mean(np.sum(delta ** 2, axis=1))) < tolerance_m
        assert np.ptp(final, axis=0).max() < 2 * tolerance_m * np.sqrt(len(edges))


def test_fig3_obstacle_is_really_in_the_way():
    """Without avoidance r1 would fly through the obstacle: the mission exercises eq. 6."""
    mission = load_mission(next(p for p in MISSIONS if p.stem == "paper-fig3"))
    r1 = mission.vehicles[mission.index_of("r1")]
    centre = np.array(mission.obstacles[0].center_ned_m)
    start = np.array(r1.start_ned_m)
    end = start + (np.array(r1.target_ned_m) - start)  # straight to where r1 ends without others
    t = np.clip((centre - start) @ (end - start) / np.sum((end - start) ** 2), 0, 1)
    assert np.linalg.norm(start + t * (end - start) - centre) < mission.obstacles[0].radius_m
    result = simulate(mission)
    assert result.min_obstacle_clearance_m > 0
