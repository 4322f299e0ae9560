"""Theorem 3 with saturated v and w, shown numerically (the argument is in control/law.py)."""

from __future__ import annotations

import json

import numpy as np

from swarmlink.mission import parse_mission
from swarmlink.sim import simulate


def mission(headings, rate_hz=200.0, timeout_s=120.0):
    starts = [[0.0, 0.0, -5.0], [6.0, 0.0, -5.0]]
    doc = {
        "swarmlink": 1, "name": "uni",
        "control": {"task": "relative_position", "kinematics": "unicycle", "gain": 1.0,
                    "max_speed": 0.5, "max_yaw_rate": 0.3, "rate_hz": rate_hz},
        "graph": "path",
        "vehicles": [
            {"id": "a", "start": starts[0], "target": [0.0, 0.0, -5.0], "heading": headings[0]},
            {"id": "b", "start": starts[1], "target": [2.0, 0.0, -5.0], "heading": headings[1]},
        ],
        "convergence": {"tolerance": 1e-3, "timeout_s": timeout_s},
    }
    return parse_mission(json.dumps(doc), "uni.yaml")


def test_heading_perpendicular_to_the_flow_still_turns_and_converges():
    """Start in E = {V' = 0}: both headings are perpendicular to f (f is along north).

    V' = -(h^T f) sat(h^T f) is 0 at t = 0, so V is flat at first; but w = sat(h_perp^T f) != 0
    turns the headings, V then falls strictly, and the swarm converges: the trajectory leaves E,
    which is the invariance step of the proof.
    """
    result = simulate(mission([np.pi / 2, np.pi / 2]), record=True)
    lyap = np.asarray(result.trajectory.lyapunov)
    assert lyap[1] == np.float64(lyap[0]) or abs(lyap[1] - lyap[0]) < 1e-9 * lyap[0]  # flat at t = 0
    assert lyap[40] < lyap[0]  # 0.2 s later it is falling
    assert lyap[200] < 0.95 * lyap[0]  # and after 1 s clearly so
    assert np.all(np.diff(lyap) <= 1e-9)
    assert result.converged


def test_saturated_unicycles_approach_the_target_from_every_heading():
    """Asymptotic, not fast: the last lateral offsets close slowly (a unicycle cannot slide)."""
    for headings in ([0.0, 0.0], [np.pi, 0.0], [1.0, -2.5], [np.pi / 2, -np.pi / 2]):
        result = simulate(mission(headings, rate_hz=50.0), record=True)
        lyap = np.asarray(result.trajectory.lyapunov)
        assert np.all(np.diff(lyap) <= 1e-9), headings
        assert result.final_lyapunov < 1e-3 * lyap[0], headings
        assert result.max_speed_m_s <= 0.5 + 1e-12
