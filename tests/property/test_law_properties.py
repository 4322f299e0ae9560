"""Properties of the law that must hold for every input (Hypothesis)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from swarmlink.control.law import LawParams, compute_command, initial_blend
from swarmlink.control.obstacles import concat_spheres, obstacle_spheres, agent_spheres, pairs_within
from swarmlink.control.tasks import TASKS, formation_gradient, prepare_edges

COORD = st.floats(-50, 50, allow_nan=False, allow_infinity=False)
N = 5
EDGES = np.array([[0, 1], [1, 2], [2, 3], [3, 4], [4, 0], [0, 2]])


def positions(n=N):
    return arrays(np.float64, (n, 3), elements=COORD)


def law_params(unicycle, vmax=1.0, planar=False, response_time_s=0.0):
    return LawParams(vmax, 3.0, 3.0, unicycle=unicycle, max_yaw_rate_rad_s=0.8,
                     plane_down_m=-5.0 if planar else None, response_time_s=response_time_s,
                     position_error_m=0.3 if response_time_s else 0.0)


def spheres_for(pos, centers, radii):
    """Obstacles (only those no agent is inside: the law is defined outside true spheres) and
    spheres around every nearby agent."""
    centers = np.asarray(centers, float).reshape(-1, 3)
    radii = np.asarray(radii, float)
    clear = np.linalg.norm(centers[:, None, :] - pos[None, :, :], axis=2).min(axis=1) > radii + 1e-6
    obstacles = obstacle_spheres(len(pos), centers[clear], radii[clear], margin_m=0.5)
    ia, ib, _ = pairs_within(pos, pos, 5.0, same_set=True)
    return concat_spheres(obstacles, agent_spheres(ia, pos, ib, 1.0))


@settings(max_examples=200, deadline=None)
@given(
    task=st.sampled_from(TASKS),
    pos=positions(),
    targets=positions(),
    centers=arrays(np.float64, (3, 3), elements=st.floats(-20, 20)),
    radii=arrays(np.float64, (3,), elements=st.floats(0.2, 5.0)),
    yaw=arrays(np.float64, (N,), elements=st.floats(-4, 4)),
    blend=arrays(np.float64, (N,), elements=st.floats(0, 1)),
    unicycle=st.booleans(),
    planar=st.booleans(),
    gain=st.floats(0.01, 10.0),
    response_time=st.sampled_from([0.0, 0.6]),
    actual=st.one_of(st.none(), arrays(np.float64, (N, 3), elements=st.floats(-2, 2))),
    follows=st.booleans(),
)
def test_speed_limit_flow_alignment_and_finiteness(task, pos, targets, centers, radii, yaw, blend,
                                                   unicycle, planar, gain, response_time, actual,
                                                   follows):
    if task == "bearing" and np.any(np.linalg.norm(targets[EDGES[:, 0]] - targets[EDGES[:, 1]], axis=1) == 0):
        targets = targets + np.arange(N)[:, None]
    flow, _ = formation_gradient(prepare_edges(task, targets, EDGES), pos, gain)
    params = law_params(unicycle, planar=planar, response_time_s=response_time)
    # ``follows``: the vehicles were last told to fly what they fly (the simulator's case).
    cmd = compute_command(flow, pos, yaw, blend, spheres_for(pos, centers, radii), params, 0.05,
                          actual, vel_commanded_ned=actual if follows else None)
    speed = np.linalg.norm(cmd.vel_ned_m_s, axis=1)
    assert np.all(np.isfinite(cmd.vel_ned_m_s)) and np.all(np.isfinite(cmd.yaw_rate_rad_s))
    assert np.all(speed <= params.max_speed_m_s * (1 + 1e-9))
    assert np.all(np.abs(cmd.yaw_rate_rad_s) <= 0.8 + 1e-12)
    assert np.all((cmd.blend >= 0) & (cmd.blend <= 1))
    # Every term of V' = -sum f_i . p_i' is <= 0 (the horizontal/formation part).
    f_used = flow.copy()
    if planar:
        f_used[:, 2] = 0.0
    horizontal_power = np.einsum("ij,ij->i", f_used[:, :2], cmd.vel_ned_m_s[:, :2])
    if not planar:
        horizontal_power = np.einsum("ij,ij->i", f_used, cmd.vel_ned_m_s)
    assert np.all(horizontal_power >= -1e-9 * (1 + np.linalg.norm(flow, axis=1)))
    if not unicycle:
        # angle(h_i, f_i) < 90 deg whenever the agent moves with f_i != 0.
        moving = (speed > 1e-9) & (np.linalg.norm(f_used, axis=1) > 1e-9) & (not planar)
        assert np.all(np.einsum("ij,ij->i", f_used, cmd.vel_ned_m_s)[moving] > 0)


# Coordinates on a 1/1024 m lattice and whole-metre shifts: every sum and difference is exact in
# float64, so a translated swarm presents the law with bit-identical relative geometry and any
# difference in the answer can only come from a dependence on absolute position.
LATTICE = st.integers(-50 * 1024, 50 * 1024).map(lambda k: k / 1024)


@settings(max_examples=100, deadline=None)
@given(task=st.sampled_from(TASKS), pos=arrays(np.float64, (N, 3), elements=LATTICE),
       targets=positions(),
       shift=arrays(np.float64, (3,), elements=st.integers(-1000, 1000).map(float)),
       centers=arrays(np.float64, (2, 3), elements=LATTICE), unicycle=st.booleans())
def test_translating_everything_leaves_the_commands_unchanged(task, pos, targets, shift, centers, unicycle):
    targets = targets + np.arange(N)[:, None] * 0.1
    terms = prepare_edges(task, targets, EDGES)
    params = law_params(unicycle)
    yaw, blend = np.zeros(N), initial_blend(N)
    f1, _ = formation_gradient(terms, pos)
    c1 = compute_command(f1, pos, yaw, blend, spheres_for(pos, centers, [1.0, 2.0]), params, 0.05)
    f2, _ = formation_gradient(terms, pos + shift)
    c2 = compute_command(f2, pos + shift, yaw, blend, spheres_for(pos + shift, centers + shift, [1.0, 2.0]), params, 0.05)
    scale = 1e-6 * (1 + np.abs(f1).max())
    np.testing.assert_allclose(c1.vel_ned_m_s, c2.vel_ned_m_s, atol=scale)
    np.testing.assert_allclose(c1.yaw_rate_rad_s, c2.yaw_rate_rad_s, atol=scale)


@settings(max_examples=100, deadline=None)
@given(task=st.sampled_from(TASKS), pos=positions(), targets=positions(), data=st.data())
def test_edge_order_and_direction_do_not_matter(task, pos, targets, data):
    targets = targets + np.arange(N)[:, None] * 0.1
    perm = data.draw(st.permutations(range(len(EDGES))))
    flip = data.draw(arrays(np.bool_, (len(EDGES),)))
    edges = EDGES[list(perm)]
    edges = np.where(flip[:, None], edges[:, ::-1], edges)
    f1, s1 = formation_gradient(prepare_edges(task, targets, EDGES), pos)
    f2, s2 = formation_gradient(prepare_edges(task, targets, edges), pos)
    np.testing.assert_allclose(f1, f2, atol=1e-9 * (1 + np.abs(f1).max()))
    np.testing.assert_allclose(s1, s2, rtol=1e-9, atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(task=st.sampled_from(["relative_position", "distance", "bearing"]), targets=positions(),
       shift=arrays(np.float64, (3,), elements=st.floats(-100, 100)), unicycle=st.booleans())
def test_agents_already_in_formation_get_a_zero_command(task, targets, shift, unicycle):
    targets = targets + np.arange(N)[:, None] * 0.5
    flow, _ = formation_gradient(prepare_edges(task, targets, EDGES), targets + shift)
    cmd = compute_command(flow, targets + shift, np.zeros(N), initial_blend(N),
                          obstacle_spheres(N, np.zeros((0, 3)), [], 0.5), law_params(unicycle), 0.05)
    np.testing.assert_allclose(cmd.vel_ned_m_s, 0.0, atol=1e-6)


@settings(max_examples=100, deadline=None)
@given(a=arrays(np.float64, st.tuples(st.integers(1, 60), st.just(3)), elements=st.floats(-30, 30)),
       b=arrays(np.float64, st.tuples(st.integers(1, 60), st.just(3)), elements=st.floats(-30, 30)),
       cutoff=st.floats(0.5, 20.0), same=st.booleans(), planar=st.booleans())
def test_grid_neighbour_search_finds_exactly_the_brute_force_pairs(a, b, cutoff, same, planar):
    """Also the unique (half-shell) search: every unordered pair exactly once."""
    if planar:
        a[:, 2] = -5.0
        b[:, 2] = -5.0
    if same:
        b = a
    ia, ib, dist = pairs_within(a, b, cutoff, same_set=same)
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    expect = d < cutoff
    if same:
        np.fill_diagonal(expect, False)
    got = np.zeros_like(expect)
    got[ia, ib] = True
    assert (got == expect).all()
    assert len(ia) == int(expect.sum())  # no pair twice
    np.testing.assert_allclose(dist, d[ia, ib])
    if same:
        ua, ub, _ = pairs_within(a, a, cutoff, same_set=True, unique=True)
        once = np.zeros_like(expect)
        once[ua, ub] = True
        assert ((once | once.T) == expect).all()
        assert len(ua) == int(expect.sum()) // 2
