"""Closed-loop properties: V never increases, no one enters an obstacle (Hypothesis, small steps).

The missions are real mission files (generated YAML through ``parse_mission``), flown by the
simulator at a high control rate so that each sampled step is close to the continuous law.
"""

from __future__ import annotations

import json

import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from swarmlink.errors import MissionError
from swarmlink.mission import parse_mission
from swarmlink.sim import simulate

RATE_HZ = 400.0


def mission_text(task, kinematics, starts, targets, obstacles, agent_radius, gain, planar):
    vehicles = []
    for k, (s, t) in enumerate(zip(starts, targets)):
        s = [float(s[0]), float(s[1]), -5.0 if planar else float(s[2])]
        t = [float(t[0]), float(t[1]), -5.0 if planar else float(t[2])]
        v = {"id": f"v{k}", "start": s, "heading": float(k)}
        if task != "consensus":
            v["target"] = t
        vehicles.append(v)
    doc = {
        "swarmlink": 1,
        "name": "prop",
        "control": {"task": task, "kinematics": kinematics, "gain": gain, "max_speed": 1.0,
                    "max_yaw_rate": 1.0, "rate_hz": RATE_HZ},
        "graph": "complete",
        "vehicles": vehicles,
        "obstacles": [{"center": [float(c[0]), float(c[1]), -5.0 if planar else float(c[2])],
                       "radius": float(r)} for c, r in obstacles],
        "avoidance": {"trigger_distance": 2.0, "blend_rate": 3.0, "margin": 0.3,
                      "agent_radius": agent_radius},
        "convergence": {"tolerance": 1e-6, "timeout_s": 6.0},
    }
    return json.dumps(doc)  # JSON is YAML


point = st.tuples(st.floats(-12, 12), st.floats(-12, 12), st.floats(-12, -2))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(
    task=st.sampled_from(["consensus", "relative_position", "distance", "bearing"]),
    kinematics=st.sampled_from(["single_integrator", "unicycle"]),
    starts=st.lists(point, min_size=3, max_size=4),
    targets=st.lists(point, min_size=4, max_size=4),
    obstacles=st.lists(st.tuples(point, st.floats(0.3, 2.0)), max_size=3),
    agent_radius=st.sampled_from([0.0, 0.4]),
)
def test_v_never_increases_and_no_obstacle_is_entered(task, kinematics, starts, targets,
                                                      obstacles, agent_radius):
    planar = kinematics == "unicycle"
    gain = 0.01 if task == "distance" else 0.5
    text = mission_text(task, kinematics, starts, targets[: len(starts)], obstacles,
                        agent_radius, gain, planar)
    try:
        mission = parse_mission(text, "prop.yaml")
    except MissionError:
        assume(False)
    result = simulate(mission, record=True)
    lyap = np.asarray(result.trajectory.lyapunov)
    increase = np.diff(lyap)
    # First-order decrease is guaranteed; allow the second-order term of a 2.5 ms step.
    assert np.all(increase <= 1e-7 * (1.0 + lyap[:-1])), (
        f"V rose by {increase.max():.3g} at t = {np.argmax(increase) / RATE_HZ:.3f} s")
    if result.min_obstacle_clearance_m is not None:
        assert result.min_obstacle_clearance_m > 0.0
    speeds = np.linalg.norm(np.stack(result.trajectory.vel_ned_m_s), axis=2)
    assert speeds.max() <= 1.0 + 1e-9
