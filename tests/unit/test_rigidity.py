"""Connectivity, distance and bearing rigidity on known frameworks; the sampled-loop eigenvalue."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from swarmlink.control.rigidity import (
    hessian_max_eigenvalue,
    is_bearing_rigid,
    is_connected,
    is_distance_rigid,
)
from swarmlink.control.tasks import TASKS, formation_gradient, prepare_edges

TRIANGLE = np.array([[0.0, 0.0], [4.0, 0.0], [2.0, 3.0]])
SQUARE = np.array([[0.0, 0.0], [5.0, 0.0], [5.0, 5.0], [0.0, 5.0]])
CYCLE4 = [[0, 1], [1, 2], [2, 3], [3, 0]]
TETRA = np.array([[0.0, 0.0, 0.0], [6.0, 0.0, 0.0], [3.0, 5.196, 0.0], [3.0, 1.732, -4.899]])


def complete(n):
    return [list(e) for e in itertools.combinations(range(n), 2)]


def test_connectivity():
    assert is_connected(4, CYCLE4)
    assert not is_connected(4, [[0, 1], [2, 3]])
    assert not is_connected(3, [[0, 1]])
    assert is_connected(1, [])


@pytest.mark.parametrize(
    "pos, edges, rigid",
    [
        (TRIANGLE, complete(3), True),
        (TRIANGLE, [[0, 1], [1, 2]], False),          # a hinge
        (SQUARE, CYCLE4, False),                      # a square folds into a rhombus
        (SQUARE, CYCLE4 + [[0, 2]], True),            # a brace makes it rigid
        (np.array([[0.0, 0], [1, 0], [2, 0]]), complete(3), False),  # collinear: flexes sideways
        (TETRA, complete(4), True),
        (TETRA, complete(4)[:-1], False),
        (TETRA[:3], complete(3), True),               # a triangle in space
        (np.c_[SQUARE, np.zeros(4)], CYCLE4 + [[0, 2], [1, 3]], False),  # flat in 3-D: bends out of plane
    ],
)
def test_distance_rigidity(pos, edges, rigid):
    assert is_distance_rigid(pos, edges) is rigid


def test_distance_rigidity_is_blind_to_scale():
    assert is_distance_rigid(TRIANGLE * 1e4, complete(3))
    assert is_distance_rigid(TRIANGLE * 1e-3, complete(3))


@pytest.mark.parametrize(
    "pos, edges, rigid",
    [
        (TRIANGLE, complete(3), True),
        (TRIANGLE, [[0, 1], [1, 2]], False),          # a path: one edge stretches alone
        (SQUARE, CYCLE4, False),                      # a rectangle stretches keeping bearings
        (SQUARE, CYCLE4 + [[0, 2]], True),
        (TETRA, complete(4), True),
        (np.c_[SQUARE, np.zeros(4)], CYCLE4, False),
    ],
)
def test_bearing_rigidity(pos, edges, rigid):
    assert is_bearing_rigid(pos, edges) is rigid


def _dense_hessian(task, targets, edges, step=1e-5):
    terms = prepare_edges(task, targets, edges)
    x = targets.ravel()
    h = np.zeros((x.size, x.size))
    for k in range(x.size):
        up, down = x.copy(), x.copy()
        up[k] += step
        down[k] -= step
        f_up = formation_gradient(terms, up.reshape(targets.shape))[0].ravel()
        f_down = formation_gradient(terms, down.reshape(targets.shape))[0].ravel()
        h[:, k] = -(f_up - f_down) / (2 * step)
    return 0.5 * (h + h.T)


@pytest.mark.parametrize("task", TASKS)
def test_hessian_eigenvalue_matches_a_dense_finite_difference_hessian(task):
    rng = np.random.default_rng(3)
    targets = rng.uniform(-5, 5, (6, 3))
    edges = np.array(complete(6)[::2])
    expected = np.linalg.eigvalsh(_dense_hessian(task, targets, edges)).max()
    got = hessian_max_eigenvalue(task, targets, edges, planar=False)
    assert got == pytest.approx(expected, rel=1e-3)


def test_ring_laplacian_eigenvalue_of_a_thousand_agents():
    n = 1000
    edges = np.array([[i, (i + 1) % n] for i in range(n)])
    assert hessian_max_eigenvalue("consensus", np.zeros((n, 3)), edges, planar=True) == pytest.approx(4.0, rel=1e-3)
