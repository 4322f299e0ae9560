"""The agent's formation step (swarmlink/formation_step.py) is the simulator's law, one agent
at a time: each agent, knowing only its neighbours and the vehicles near it, commands exactly
what the simulator's swarm-wide step (swarmlink/sim.py) commands for it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from swarmlink.control.law import initial_blend
from swarmlink.control.obstacles import obstacle_spheres
from swarmlink.formation_step import Star, formation_step, local_share, vehicle_spheres
from swarmlink.mission import Mission, load_mission
from swarmlink.sim import SwarmModel

MISSIONS = Path(__file__).resolve().parents[2] / "missions"


def neighbours_of(mission: Mission, i: int) -> list[int]:
    return [int(b) if int(a) == i else int(a) for a, b in mission.edge_array().tolist() if i in (int(a), int(b))]


def star_of(mission: Mission, i: int) -> tuple[Star, list[int]]:
    mine = neighbours_of(mission, i)
    star = Star.of(mission.control.task, tuple(mission.ids[j] for j in mine),
                   mission.targets_ned_m()[[i, *mine]], 2 if mission.planar else 3)
    return star, mine


def agent_view_spheres(mission: Mission, model: SwarmModel, pos: np.ndarray, i: int,
                       vel: np.ndarray | None = None, ages_s: np.ndarray | None = None):
    av = mission.avoidance
    obstacles = obstacle_spheres(1, [o.center_ned_m for o in mission.obstacles],
                                 [o.radius_m for o in mission.obstacles], av.margin_m)
    others = [j for j in range(len(pos)) if j != i]
    n = len(others)
    return vehicle_spheres(
        obstacles, pos[i], pos[others], np.zeros((n, 3)) if vel is None else vel[others],
        np.zeros(n) if ages_s is None else ages_s[others],
        sphere_radius_m=model.agent_sphere_radius_m, keep_out_m=av.agent_radius_m,
        reach_m=model.agent_reach_m, planar=mission.planar)


@pytest.mark.parametrize("name", ["paper-fig3", "crossing-3d", "bearing-3d", "paper-fig5",
                                  "consensus-3d"])
def test_each_agent_commands_what_the_simulator_commands_for_it(name):
    mission = load_mission(MISSIONS / f"{name}.yaml")
    model = SwarmModel(mission)
    rng = np.random.default_rng(7)
    starts = mission.starts_ned_m()
    n = len(starts)
    # Positions between the starts and the targets, some near obstacles and each other.
    for trial in range(20):
        w = rng.uniform(0.0, 1.0, (n, 1))
        pos = (1 - w) * starts + w * mission.targets_ned_m() + rng.normal(0.0, 0.8, (n, 3))
        if mission.planar:
            pos[:, 2] = starts[:, 2]
        yaw = rng.uniform(-np.pi, np.pi, n)
        blend = rng.uniform(0.0, 1.0, n)
        moving = rng.normal(0.0, 0.7, (n, 3)) if trial % 2 else None
        if moving is not None and mission.planar:
            moving[:, 2] = 0.0
        model = SwarmModel(mission)  # its neighbour lists assume motion in between: build afresh
        swarm, v_total, _ = model.command(pos, yaw, blend, moving)
        shares = 0.0
        for i in range(n):
            star, mine = star_of(mission, i)
            step = formation_step(star, pos[i], float(yaw[i]), pos[mine],
                                  agent_view_spheres(mission, model, pos, i), model.params,
                                  mission.control.gain, blend[i:i + 1], model.dt_s,
                                  None if moving is None else moving[i])
            np.testing.assert_allclose(step.command.vel_ned_m_s[0], swarm.vel_ned_m_s[i], atol=1e-9)
            np.testing.assert_allclose(step.command.blend[0], swarm.blend[i], atol=1e-12)
            assert bool(step.command.avoiding[0]) == bool(swarm.avoiding[i])
            np.testing.assert_allclose(step.command.yaw_rate_rad_s[0], swarm.yaw_rate_rad_s[i], atol=1e-9)
            assert step.v_share == pytest.approx(local_share(star, pos[i], pos[mine], mission.control.gain))
            shares += step.v_share
        # Every edge's V is split between its two ends: the agents' shares add up to V.
        assert shares == pytest.approx(v_total, rel=1e-9, abs=1e-12)


def test_an_unknown_heading_counts_as_north():
    mission = load_mission(MISSIONS / "paper-fig5.yaml")
    star, mine = star_of(mission, 0)
    pos = mission.starts_ned_m()
    model = SwarmModel(mission)
    spheres = agent_view_spheres(mission, model, pos, 0)
    args = (star, pos[0])
    rest = (pos[mine], spheres, model.params, mission.control.gain, initial_blend(1), model.dt_s)
    unknown = formation_step(*args, float("nan"), *rest).command
    north = formation_step(*args, 0.0, *rest).command
    assert np.all(np.isfinite(unknown.vel_ned_m_s))
    np.testing.assert_allclose(unknown.vel_ned_m_s, north.vel_ned_m_s)


def test_another_vehicle_is_avoided_where_its_velocity_has_carried_it():
    mission = load_mission(MISSIONS / "crossing-3d.yaml")
    model = SwarmModel(mission)
    pos = mission.starts_ned_m().copy()
    # Vehicle 1 reported 1 s ago from 15 m north of vehicle 0, flying south at 10 m/s: it is
    # 5 m north now, which is within reach; where it was is not.
    pos[1] = pos[0] + np.array([15.0, 0.0, 0.0])
    vel = np.zeros_like(pos)
    vel[1] = (-10.0, 0.0, 0.0)
    ages = np.zeros(len(pos))
    ages[1] = 1.0
    assert 5.0 < model.agent_reach_m < 15.0
    fresh = agent_view_spheres(mission, model, pos, 0, vel, np.zeros(len(pos)))
    carried = agent_view_spheres(mission, model, pos, 0, vel, ages)
    far = [c for c in fresh.center_ned_m if np.allclose(c, pos[1])]
    assert not far
    here = [c for c in carried.center_ned_m if np.allclose(c, pos[0] + (5.0, 0.0, 0.0))]
    assert len(here) == 1
    radii = carried.radius_m[[k for k, c in enumerate(carried.center_ned_m)
                             if np.allclose(c, pos[0] + (5.0, 0.0, 0.0))]]
    assert radii[0] == pytest.approx(mission.avoidance.agent_radius_m + mission.avoidance.margin_m)


def test_without_agent_radius_other_vehicles_are_not_spheres():
    mission = load_mission(MISSIONS / "paper-fig3.yaml")
    assert mission.avoidance.agent_radius_m == 0
    model = SwarmModel(mission)
    pos = mission.starts_ned_m()
    spheres = agent_view_spheres(mission, model, pos, 0)
    assert len(spheres) == len(mission.obstacles)


def test_landing_spots_of_every_pair_too_close_across_the_ground_end_the_clearance_apart():
    from swarmlink.formation_step import landing_spot

    # a above b (same north/east), c beside them 1 m east, d far: each works out its own spot
    # from the same positions.
    ids = ("a", "b", "c", "d")
    pos = np.array([[0.0, 0.0, -8.0], [0.0, 0.0, -5.0], [0.0, 5.0, -6.0], [30.0, 0.0, -5.0]])
    clearance = 2.0
    spots = []
    for k, vid in enumerate(ids):
        others = [j for j in range(4) if j != k]
        spot = landing_spot(pos[k], vid, pos[others], tuple(ids[j] for j in others), clearance)
        spots.append(pos[k] if spot is None else spot)
        if spot is not None:
            assert spot[2] == pos[k, 2]  # height kept
    spots = np.array(spots)
    # The stacked pair parts along north (the lower id north), by the whole clearance.
    assert spots[0, 0] == pytest.approx(1.0) and spots[1, 0] == pytest.approx(-1.0)
    assert np.linalg.norm(spots[0, :2] - spots[1, :2]) == pytest.approx(clearance)
    # c and d were clear of everyone: they land where they are.
    np.testing.assert_array_equal(spots[2:], pos[2:])
    assert landing_spot(pos[3], "d", pos[:3], ids[:3], clearance) is None
    assert landing_spot(pos[0], "a", np.zeros((0, 3)), (), clearance) is None
