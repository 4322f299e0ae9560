"""The lead (control/law.py, "Lead"): the flow evaluated at p + tau v with v from the setpoints
(control/motion.py ``LagModel``), so that vehicles which lag their setpoints converge without
overshoot, and vehicles which do not lag are not thrown into oscillation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from swarmlink.control.law import initial_blend
from swarmlink.control.motion import LagModel
from swarmlink.control.obstacles import empty_spheres
from swarmlink.formation_step import Star, formation_step, lead_positions, local_share
from swarmlink.mission import load_mission
from swarmlink.sim import law_params

MISSIONS = Path(__file__).resolve().parents[2] / "missions"


def test_the_lag_model_is_the_exact_solution_of_a_first_order_lag_under_held_setpoints():
    model = LagModel(0.6)
    setpoints = [(0.0, [1.0, 0.0, -0.5]), (0.7, [0.0, 2.0, 0.0]), (1.05, [-1.0, 0.0, 0.0])]
    # Euler on tau v' = u - v with a step far below tau.
    v, u, t, dt = np.zeros(3), np.zeros(3), 0.0, 1e-5
    times = iter(setpoints + [(2.0, None)])
    when, cmd = next(times)
    checked = 0
    while t < 2.0 - dt / 2:
        if t >= when - dt / 2:
            model.command(when, np.array(cmd))
            u = np.array(cmd)
            when, cmd = next(times)
            if cmd is None:
                when = 10.0
        v = v + dt / 0.6 * (u - v)
        t += dt
        if abs(t - round(t, 1)) < dt / 2 and round(t, 1) in (0.3, 0.9, 1.5, 2.0):
            np.testing.assert_allclose(model.velocity(t), v, atol=1e-4)
            checked += 1
    assert checked == 4
    assert np.array_equal(LagModel(0.6).velocity(5.0), np.zeros(3))  # no setpoint yet


def fly(mission_name: str, *, vehicle_lag_s: float, lead: bool, seconds: float = 30.0):
    """The mission's vehicles (one without obstacles: the shape is the subject), each a
    first-order lag ``vehicle_lag_s`` on its velocity, every agent stepping at the mission's
    rate on the others' present states. Returns V at the lead positions and at the positions,
    every step, and the vehicles' speeds."""
    mission = load_mission(MISSIONS / f"{mission_name}.yaml")
    params = law_params(mission)
    n = len(mission.ids)
    edges = [tuple(int(x) for x in e) for e in mission.edge_array().tolist()]
    stars = []
    for i in range(n):
        mine = [b if a == i else a for a, b in edges if i in (a, b)]
        stars.append((Star.of(mission.control.task, tuple(mission.ids[j] for j in mine),
                              mission.targets_ned_m()[[i, *mine]], 3), mine))
    lead_s = params.response_time_s if lead else 0.0
    models = [LagModel(lead_s) for _ in range(n)]
    blends = [initial_blend(1) for _ in range(n)]
    pos = mission.starts_ned_m().astype(np.float64)
    vel = np.zeros((n, 3))
    dt = params.period_s
    none = empty_spheres()
    v_lead, v_pos, speeds = [], [], []
    for step in range(int(seconds / dt)):
        now = step * dt
        model_vel = np.array([m.velocity(now) for m in models])
        cmds, share_lead, share_pos = [], 0.0, 0.0
        for i, (star, mine) in enumerate(stars):
            out = formation_step(star, pos[i], 0.0, pos[mine], none, params, mission.control.gain,
                                 blends[i], dt, lead_s=lead_s, own_vel_ned_m_s=model_vel[i],
                                 neighbour_vel_ned_m_s=model_vel[mine])
            blends[i] = out.command.blend
            cmds.append(out.command.vel_ned_m_s[0])
            share_lead += local_share(star, lead_positions(pos[i], model_vel[i], lead_s),
                                      lead_positions(pos[mine], model_vel[mine], lead_s),
                                      mission.control.gain)
            # The step reports V where the vehicles are: convergence is judged there.
            share_pos += out.v_share
            assert out.v_share == local_share(star, pos[i], pos[mine], mission.control.gain)
        v_lead.append(share_lead)
        v_pos.append(share_pos)
        for i, c in enumerate(cmds):
            models[i].command(now, c)
        # The vehicles: exact first-order lag over the step (or none), then the positions.
        cmd = np.array(cmds)
        if vehicle_lag_s > 0:
            decay = np.exp(-dt / vehicle_lag_s)
            new_vel = cmd + (vel - cmd) * decay
            pos = pos + cmd * dt + (vel - cmd) * vehicle_lag_s * (1 - decay)
            vel = new_vel
        else:
            vel = cmd
            pos = pos + cmd * dt
        speeds.append(np.linalg.norm(vel, axis=1).max())
    return np.array(v_lead), np.array(v_pos), np.array(speeds)


def test_with_the_lead_v_of_the_lead_positions_never_rises_on_vehicles_that_lag_as_modelled():
    v_lead, _v_pos, _ = fly("distance-3d", vehicle_lag_s=0.6, lead=True)
    rises = np.diff(v_lead)
    # z' = u exactly, so V(z)' <= 0 holds as on the paper's integrator (sampled: up to the
    # step's second-order term).
    assert rises.max() <= 1e-6 * v_lead[0], rises.max()
    assert v_lead[-1] < 1e-4 * v_lead[0]


def test_without_the_lead_the_same_lagging_vehicles_overshoot_and_v_rises():
    _, v_pos, _ = fly("distance-3d", vehicle_lag_s=0.6, lead=False)
    assert np.diff(v_pos).max() > 1e-3 * v_pos[0]


def test_the_lead_does_not_make_vehicles_that_do_not_lag_oscillate():
    # A measured velocity would close command -> velocity -> command within one step, gain
    # tau |df/dp| > 1 on this graph; the model's velocity does not.
    v_lead, v_pos, speeds = fly("distance-3d", vehicle_lag_s=0.0, lead=True)
    assert v_pos[-1] < 1e-4 * v_pos[0]
    assert speeds[-20:].max() < 0.01
