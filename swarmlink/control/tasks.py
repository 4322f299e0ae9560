"""Coordination tasks: the gradient flow f_i = -dV/dp_i and the Lyapunov function V.

Owns the four tasks of the paper's Examples 1-4, computed edge by edge and vectorised over
agents, so one call serves the whole swarm (the simulator) or one agent and its neighbours (an
agent process, which passes itself as index 0 and a star of edges to its neighbours).

Rules: pure numpy, no I/O, no clock, no logging. Positions are (n, d) metres, d = 2 (planar,
north/east) or 3 (NED); edges are undirected index pairs (m, 2).

With the paper's sums over ordered pairs (each undirected edge twice), per undirected edge
k = (i, j), δ = p_i - p_j, δ* = p*_i - p*_j:

    consensus          V_k = 1/2 |δ|^2                     f_i += -δ            (Example 1)
    relative_position  V_k = 1/2 |δ - δ*|^2                f_i += -(δ - δ*)     (Example 2)
    distance           V_k = 1/4 (|δ|^2 - l_k^2)^2         f_i += -(|δ|^2 - l_k^2) δ   (Example 3)
    bearing            V_k = 1/2 |P_g δ|^2, g = -δ*/|δ*|   f_i += -P_g δ        (Example 4)

and f_j receives the opposite of f_i's term. V = sum_k V_k; each agent's *share* of V is half of
every incident edge's V_k, so the shares add up to V and an agent can report its own.
"""

from __future__ import annotations

from typing import Final

import numpy as np
import numpy.typing as npt

__all__ = [
    "TASKS",
    "EdgeTerms",
    "prepare_edges",
    "formation_gradient",
    "lyapunov",
    "hessian_vector_product",
    "error_weight",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

TASKS: Final = ("consensus", "relative_position", "distance", "bearing")
"""Coordination tasks, each with its Lyapunov function V (paper Examples 1-4)."""

DENSE_INCIDENCE_MAX: Final = 1024
"""Largest n * m for which ``formation_gradient`` uses the incidence matrix: a few matrix
products instead of a dozen gathers and bincounts. Each numpy call costs an agent, which runs
the law once per neighbour message with cold caches, several microseconds whatever its size;
for a whole swarm the dense matrix would cost O(n m) instead of O(m)."""


class EdgeTerms:
    """The per-edge constants of a task, precomputed once from the target formation.

    Attributes:
        task: the task name.
        edges: (m, 2) int64 undirected edges (i, j).
        offset: (m, d) δ*_k = p*_i - p*_j (relative_position), else empty.
        length_sq: (m,) l_k^2 = |p*_i - p*_j|^2 (distance), else empty.
        projector: (m, d, d) P_g for the target bearing of each edge (bearing), else empty.
        incidence: (m, n) D with D[k, i] = 1, D[k, j] = -1 for edge k = (i, j), kept only for
            small problems (n * m <= ``DENSE_INCIDENCE_MAX``, an agent and its neighbours);
            else None. See ``formation_gradient``.
        share: (n, m) 1/2 |D|^T (half of each incident edge's V_k per agent), with ``incidence``.
    """

    __slots__ = ("task", "edges", "offset", "length_sq", "projector", "incidence", "share")

    def __init__(
        self,
        task: str,
        edges: IntArray,
        offset: FloatArray,
        length_sq: FloatArray,
        projector: FloatArray,
        n_agents: int | None = None,
    ) -> None:
        self.task = task
        self.edges = edges
        self.offset = offset
        self.length_sq = length_sq
        self.projector = projector
        self.incidence: FloatArray | None = None
        self.share: FloatArray | None = None
        m = len(edges)
        if n_agents is not None and 0 < n_agents * m <= DENSE_INCIDENCE_MAX:
            incidence = np.zeros((m, n_agents))
            rows = np.arange(m)
            incidence[rows, edges[:, 0]] = 1.0
            incidence[rows, edges[:, 1]] = -1.0
            self.incidence = incidence
            self.share = np.ascontiguousarray(0.5 * np.abs(incidence).T)


def error_weight(task: str, targets: npt.ArrayLike, edges: npt.ArrayLike) -> float:
    """w with V ~= w e^2, e being the formation error in metres: the RMS over edges of how far
    each edge is off (its offset vector for consensus and relative_position, its sideways offset
    for bearing, its length error for distance, where the RMS is weighted by l_k^2).

    From the table above to first order: V_k = e_k^2 / 2 for the first three, and
    V_k = 1/4 (2 l_k e_k)^2 = l_k^2 e_k^2 for distance. So w = m / 2, or sum_k l_k^2.
    """
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    if task == "distance":
        t = np.asarray(targets, dtype=np.float64)
        delta_star = t[e[:, 0]] - t[e[:, 1]]
        return float(np.einsum("ij,ij->", delta_star, delta_star))
    return 0.5 * len(e)


def prepare_edges(task: str, targets: npt.ArrayLike, edges: npt.ArrayLike) -> EdgeTerms:
    """Precompute the target-dependent constants of every edge.

    Args:
        task: one of ``TASKS``.
        targets: (n, d) float64 [m] target positions (ignored by consensus; may be the starts).
        edges: (m, 2) int undirected edges.

    Raises:
        ValueError: unknown task, or a bearing edge joins coincident targets.
    """
    if task not in TASKS:
        raise ValueError(f"task must be one of {', '.join(TASKS)}; got {task!r}")
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    t = np.asarray(targets, dtype=np.float64)
    d = t.shape[1]
    empty = np.zeros((0,))
    offset = np.zeros((0, d))
    length_sq = empty
    projector = np.zeros((0, d, d))
    delta_star = t[e[:, 0]] - t[e[:, 1]]
    if task == "relative_position":
        offset = delta_star
    elif task == "distance":
        length_sq = np.einsum("ij,ij->i", delta_star, delta_star)
    elif task == "bearing":
        norms = np.linalg.norm(delta_star, axis=1)
        if (norms == 0.0).any():
            k = int(np.argmax(norms == 0.0))
            raise ValueError(f"bearing edge {tuple(e[k].tolist())} joins coincident targets")
        g = delta_star / norms[:, None]
        projector = np.eye(d)[None, :, :] - g[:, :, None] * g[:, None, :]
    return EdgeTerms(task, e, offset, length_sq, projector, n_agents=t.shape[0])


def _edge_deltas(terms: EdgeTerms, pos: FloatArray) -> FloatArray:
    """(m, d) δ_k = p_i - p_j per edge k = (i, j)."""
    if terms.incidence is not None and terms.incidence.shape[1] == len(pos):
        return terms.incidence @ pos
    e = terms.edges
    # ndarray.take on rows is several times faster than fancy indexing (hot path).
    return pos.take(e[:, 0], axis=0) - pos.take(e[:, 1], axis=0)


def _edge_force_and_energy(terms: EdgeTerms, pos: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Per edge: the term w_k added to f_j (and subtracted from f_i), and V_k."""
    delta = _edge_deltas(terms, pos)
    task = terms.task
    if task == "consensus":
        w = delta
        energy = 0.5 * np.einsum("ij,ij->i", delta, delta)
    elif task == "relative_position":
        w = delta - terms.offset
        energy = 0.5 * np.einsum("ij,ij->i", w, w)
    elif task == "distance":
        s = np.einsum("ij,ij->i", delta, delta) - terms.length_sq
        w = s[:, None] * delta
        energy = 0.25 * s * s
    else:  # bearing
        w = np.einsum("kab,kb->ka", terms.projector, delta)
        energy = 0.5 * np.einsum("ij,ij->i", w, w)
    return w, energy


def _scatter(n: int, e: IntArray, w: FloatArray) -> FloatArray:
    """out_i = -sum_{k: e_k=(i,.)} w_k + sum_{k: e_k=(.,i)} w_k, with bincount (faster than add.at)."""
    d = w.shape[1]
    out = np.empty((n, d))
    for axis in range(d):
        out[:, axis] = np.bincount(e[:, 1], weights=w[:, axis], minlength=n) - np.bincount(
            e[:, 0], weights=w[:, axis], minlength=n
        )
    return out


def formation_gradient(
    terms: EdgeTerms, pos: npt.ArrayLike, gain: float = 1.0
) -> tuple[FloatArray, FloatArray]:
    """The gradient flow of every agent and every agent's share of V.

    Args:
        terms: from ``prepare_edges`` for the same agent indexing.
        pos: (n, d) float64 [m] current positions.
        gain: k > 0; the flow returned is k f_i (V is not scaled).

    Returns:
        f: (n, d) float64 [m/s] k f_i = -k dV/dp_i.
        v_share: (n,) float64 [m^2, or m^4 for distance] half of each incident edge's V_k.
    """
    p = np.asarray(pos, dtype=np.float64)
    n = p.shape[0]
    e = terms.edges
    if len(e) == 0:
        return np.zeros_like(p), np.zeros(n)
    w, energy = _edge_force_and_energy(terms, p)
    if terms.incidence is not None and terms.share is not None and terms.incidence.shape[1] == n:
        # f = -D^T w and shares = 1/2 |D|^T V: the same sums as below, as two matrix products.
        f = (-gain) * (terms.incidence.T @ w)
        return f, terms.share @ energy
    f = _scatter(n, e, w)
    if gain != 1.0:
        f *= gain
    half = 0.5 * energy
    v_share: FloatArray = np.bincount(e[:, 0], weights=half, minlength=n).astype(np.float64)
    v_share += np.bincount(e[:, 1], weights=half, minlength=n)
    return f, v_share


def lyapunov(terms: EdgeTerms, pos: npt.ArrayLike) -> float:
    """V(p) for the task: the sum of every edge's V_k."""
    p = np.asarray(pos, dtype=np.float64)
    if len(terms.edges) == 0:
        return 0.0
    return float(np.sum(_edge_force_and_energy(terms, p)[1]))


def hessian_vector_product(terms: EdgeTerms, targets: FloatArray, x: FloatArray) -> FloatArray:
    """H x with H the Hessian of V at the target formation, computed edge by edge.

    consensus / relative_position: H = L ⊗ I.  distance (at e = 0): H = 2 R^T R with R the
    distance rigidity matrix.  bearing: H = sum_k (e_i - e_j)(e_i - e_j)^T ⊗ P_gk.
    """
    task = terms.task
    e = terms.edges
    dx = x[e[:, 0]] - x[e[:, 1]]
    if task in ("consensus", "relative_position"):
        w = dx
    elif task == "distance":
        delta = targets[e[:, 0]] - targets[e[:, 1]]
        w = 2.0 * np.einsum("ij,ij->i", delta, dx)[:, None] * delta
    else:
        w = np.einsum("kab,kb->ka", terms.projector, dx)
    # (H x)_i = +sum w over edges where i is first, -sum where i is second: minus _scatter.
    return -_scatter(x.shape[0], e, w)
