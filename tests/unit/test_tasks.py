"""The four tasks' gradient flows against V, and the properties the agents rely on."""

from __future__ import annotations

import numpy as np
import pytest

from swarmlink.control.tasks import TASKS, formation_gradient, lyapunov, prepare_edges

RNG = np.random.default_rng(7)
EDGES = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [0, 2], [1, 4], [4, 3]])


def _numeric_gradient(terms, pos, step=1e-6):
    grad = np.zeros_like(pos)
    for idx in np.ndindex(pos.shape):
        up, down = pos.copy(), pos.copy()
        up[idx] += step
        down[idx] -= step
        grad[idx] = (lyapunov(terms, up) - lyapunov(terms, down)) / (2 * step)
    return grad


@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("dim", [2, 3])
def test_flow_is_minus_the_gradient_of_v(task, dim):
    targets = RNG.uniform(-5, 5, (5, dim))
    pos = RNG.uniform(-5, 5, (5, dim))
    terms = prepare_edges(task, targets, EDGES)
    f, _ = formation_gradient(terms, pos)
    np.testing.assert_allclose(f, -_numeric_gradient(terms, pos), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("task", TASKS)
def test_gain_scales_the_flow_not_v(task):
    targets = RNG.uniform(-5, 5, (5, 3))
    pos = RNG.uniform(-5, 5, (5, 3))
    terms = prepare_edges(task, targets, EDGES)
    f1, s1 = formation_gradient(terms, pos)
    f3, s3 = formation_gradient(terms, pos, gain=3.0)
    np.testing.assert_allclose(f3, 3.0 * f1)
    np.testing.assert_allclose(s3, s1)


@pytest.mark.parametrize("task", TASKS)
def test_shares_add_up_to_v_and_flows_cancel(task):
    targets = RNG.uniform(-5, 5, (5, 3))
    pos = RNG.uniform(-5, 5, (5, 3))
    terms = prepare_edges(task, targets, EDGES)
    f, shares = formation_gradient(terms, pos)
    assert shares.sum() == pytest.approx(lyapunov(terms, pos))
    # Every edge pushes its two ends equally and oppositely: the centroid never drifts.
    np.testing.assert_allclose(f.sum(axis=0), 0.0, atol=1e-9)


def test_paper_examples_in_closed_form():
    """f_i of Examples 1-4 written out for agent 0 of a small graph."""
    p = RNG.uniform(-3, 3, (3, 3))
    t = RNG.uniform(-3, 3, (3, 3))
    edges = np.array([[0, 1], [0, 2]])
    f = {task: formation_gradient(prepare_edges(task, t, edges), p)[0][0] for task in TASKS}
    nbrs = (1, 2)
    np.testing.assert_allclose(f["consensus"], sum(p[j] - p[0] for j in nbrs))
    np.testing.assert_allclose(
        f["relative_position"], sum((p[j] - p[0]) - (t[j] - t[0]) for j in nbrs)
    )
    np.testing.assert_allclose(
        f["distance"],
        sum((np.sum((p[0] - p[j]) ** 2) - np.sum((t[0] - t[j]) ** 2)) * (p[j] - p[0]) for j in nbrs),
    )
    expected = np.zeros(3)
    for j in nbrs:
        g = (t[j] - t[0]) / np.linalg.norm(t[j] - t[0])
        expected += (np.eye(3) - np.outer(g, g)) @ (p[j] - p[0])
    np.testing.assert_allclose(f["bearing"], expected)


def test_v_matches_the_papers_ordered_pair_sums():
    p = RNG.uniform(-3, 3, (4, 3))
    t = RNG.uniform(-3, 3, (4, 3))
    edges = np.array([[0, 1], [1, 2], [2, 3]])
    ordered = [(i, j) for i, j in edges.tolist()] + [(j, i) for i, j in edges.tolist()]
    expect = {
        "consensus": 0.25 * sum(np.sum((p[i] - p[j]) ** 2) for i, j in ordered),
        "relative_position": 0.25
        * sum(np.sum(((p[i] - p[j]) - (t[i] - t[j])) ** 2) for i, j in ordered),
        "distance": 0.125
        * sum((np.sum((p[i] - p[j]) ** 2) - np.sum((t[i] - t[j]) ** 2)) ** 2 for i, j in ordered),
    }
    pg = []
    for i, j in ordered:
        g = (t[j] - t[i]) / np.linalg.norm(t[j] - t[i])
        pg.append(np.sum(((np.eye(3) - np.outer(g, g)) @ (p[i] - p[j])) ** 2))
    expect["bearing"] = 0.25 * sum(pg)
    for task, value in expect.items():
        assert lyapunov(prepare_edges(task, t, edges), p) == pytest.approx(value)


@pytest.mark.parametrize("task", ["relative_position", "distance", "bearing"])
def test_target_formation_moved_is_still_an_equilibrium(task):
    targets = RNG.uniform(-5, 5, (5, 3))
    shifted = targets + np.array([10.0, -3.0, 2.0])
    if task == "bearing":
        shifted = 2.5 * targets + np.array([1.0, 2.0, 3.0])  # bearings are blind to scale too
    if task == "distance":
        angle = 0.7
        rot = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
        shifted = targets @ rot.T + 4.0
    terms = prepare_edges(task, targets, EDGES)
    f, shares = formation_gradient(terms, shifted)
    np.testing.assert_allclose(f, 0.0, atol=1e-9)
    assert shares.sum() == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("task", TASKS)
def test_an_agent_alone_with_its_neighbours_gets_the_swarms_answer(task):
    """The agent process evaluates a star of edges to its neighbours: same f_i as the swarm."""
    targets = RNG.uniform(-5, 5, (5, 3))
    pos = RNG.uniform(-5, 5, (5, 3))
    f_all, shares_all = formation_gradient(prepare_edges(task, targets, EDGES), pos)
    for i in range(5):
        nbrs = sorted({j for a, b in EDGES.tolist() for j in (a, b) if i in (a, b) and j != i})
        local = [i] + nbrs
        star = np.array([[0, k] for k in range(1, len(local))])
        f_loc, shares_loc = formation_gradient(prepare_edges(task, targets[local], star), pos[local])
        np.testing.assert_allclose(f_loc[0], f_all[i], atol=1e-12)
        assert shares_loc[0] == pytest.approx(shares_all[i])


def test_bearing_edge_between_coincident_targets_is_refused():
    with pytest.raises(ValueError, match="coincident targets"):
        prepare_edges("bearing", np.zeros((2, 3)), [[0, 1]])


def test_unknown_task_is_refused():
    with pytest.raises(ValueError, match="task must be one of"):
        prepare_edges("flocking", np.zeros((2, 3)), [[0, 1]])


@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("dim", [2, 3])
def test_small_and_large_swarms_get_the_same_flow_and_shares(task, dim):
    # Small problems (an agent and its neighbours) use the incidence matrix, large ones
    # gathers and bincounts: the same sums, so the same answer to rounding.
    n = 40
    edges = np.array([[k, (k + 1) % n] for k in range(n)] + [[k, (k + 7) % n] for k in range(0, n, 3)])
    targets = RNG.uniform(-20, 20, (n, dim))
    pos = RNG.uniform(-20, 20, (n, dim))
    large = prepare_edges(task, targets, edges)
    assert large.incidence is None, "this swarm is meant to take the bincount path"
    f_large, s_large = formation_gradient(large, pos, gain=1.7)
    for agent in (0, 5, 39):
        incident = np.flatnonzero((edges == agent).any(axis=1))
        members = np.unique(np.concatenate([[agent], edges[incident].ravel()]))
        local = np.searchsorted(members, edges[incident])
        small = prepare_edges(task, targets[members], local)
        assert small.incidence is not None
        f_small, s_small = formation_gradient(small, pos[members], gain=1.7)
        k = int(np.searchsorted(members, agent))
        np.testing.assert_allclose(f_small[k], f_large[agent], rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(s_small[k], s_large[agent], rtol=1e-12, atol=1e-9)
