"""Graph and framework checks the preflight runs before anything flies.

Owns: connectivity of the interaction graph, infinitesimal distance rigidity and infinitesimal
bearing rigidity of a target framework, and the largest eigenvalue of the Hessian of V at the
target (which decides whether the sampled control loop is stable).

Rules: pure numpy, no I/O, no logging. Frameworks are given as ``pos (n, d)`` with d = 2 for
planar missions (north, east) and d = 3 otherwise; ``edges (m, 2)`` are undirected index pairs.

Why these checks: Assumption 1(c) of the paper (f = 0 only at e = 0 near the target) holds for
consensus and relative-position tasks iff the graph is connected, for the distance task when the
target framework is infinitesimally distance rigid (Example 3), and for the bearing task when it
is infinitesimally bearing rigid (Example 4). Without it the swarm can stop in a wrong shape.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from .tasks import TASKS, hessian_vector_product, prepare_edges

__all__ = [
    "connected_components",
    "is_connected",
    "distance_rigidity_matrix",
    "bearing_rigidity_matrix",
    "distance_rigidity_rank",
    "required_distance_rank",
    "bearing_rigidity_rank",
    "required_bearing_rank",
    "is_distance_rigid",
    "is_bearing_rigid",
    "hessian_max_eigenvalue",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

# Relative tolerance of numerical rank decisions; frameworks are first scaled to unit size, so
# this is independent of whether the formation spans 1 m or 1 km.
_RANK_RTOL = 1e-9


def _as_edges(edges: npt.ArrayLike) -> IntArray:
    arr = np.asarray(edges, dtype=np.int64)
    return arr.reshape(-1, 2)


def connected_components(n_agents: int, edges: npt.ArrayLike) -> list[list[int]]:
    """The vertex sets of the connected components, each sorted, in order of their least vertex.

    Union-find with path halving; O(m alpha(n)).
    """
    parent = list(range(n_agents))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for i, j in _as_edges(edges).tolist():
        ri, rj = find(i), find(j)
        if ri != rj:
            parent[ri] = rj
    groups: dict[int, list[int]] = {}
    for i in range(n_agents):
        groups.setdefault(find(i), []).append(i)
    return sorted(groups.values())


def is_connected(n_agents: int, edges: npt.ArrayLike) -> bool:
    """Whether the undirected graph on ``n_agents`` vertices with ``edges (m, 2)`` is connected."""
    return n_agents <= 1 or len(connected_components(n_agents, edges)) == 1


def _unit_scaled(pos: npt.ArrayLike) -> FloatArray:
    p = np.asarray(pos, dtype=np.float64)
    p = p - p.mean(axis=0)
    scale = float(np.max(np.linalg.norm(p, axis=1))) if len(p) else 0.0
    scaled: FloatArray = p / scale if scale > 0 else p
    return scaled


def _rank(matrix: FloatArray) -> int:
    if matrix.size == 0:
        return 0
    sv = np.linalg.svd(matrix, compute_uv=False)
    if sv.size == 0 or sv[0] == 0.0:
        return 0
    return int(np.sum(sv > _RANK_RTOL * max(matrix.shape) * sv[0]))


def distance_rigidity_matrix(pos: npt.ArrayLike, edges: npt.ArrayLike) -> FloatArray:
    """The distance rigidity matrix R (m, d*n): row k has (p_i - p_j)^T at i and -(p_i - p_j)^T at j.

    Its null space holds the infinitesimal motions that keep every edge length (the Jacobian of
    the edge errors e_k of Example 3, up to the factor 2).
    """
    p = np.asarray(pos, dtype=np.float64)
    e = _as_edges(edges)
    n, d = p.shape
    r = np.zeros((len(e), d * n))
    delta = p[e[:, 0]] - p[e[:, 1]]
    rows = np.arange(len(e))
    for axis in range(d):
        r[rows, e[:, 0] * d + axis] = delta[:, axis]
        r[rows, e[:, 1] * d + axis] = -delta[:, axis]
    return r


def bearing_rigidity_matrix(pos: npt.ArrayLike, edges: npt.ArrayLike) -> FloatArray:
    """The bearing rigidity matrix (m*d, d*n): block row k is P_g/|p_j - p_i| (e_i - e_j)^T ⊗ I.

    Raises:
        ValueError: an edge joins two coincident points (its bearing is undefined).
    """
    p = np.asarray(pos, dtype=np.float64)
    e = _as_edges(edges)
    n, d = p.shape
    r = np.zeros((len(e) * d, d * n))
    for k, (i, j) in enumerate(e.tolist()):
        delta = p[j] - p[i]
        length = float(np.linalg.norm(delta))
        if length == 0.0:
            raise ValueError(f"edge ({i}, {j}) joins coincident points; its bearing is undefined")
        g = delta / length
        block = (np.eye(d) - np.outer(g, g)) / length
        r[k * d:(k + 1) * d, i * d:(i + 1) * d] = -block
        r[k * d:(k + 1) * d, j * d:(j + 1) * d] = block
    return r


def required_distance_rank(n_agents: int, dim: int) -> int:
    """Rank of R for an infinitesimally rigid framework of n points in R^dim.

    d*n - d(d+1)/2 once the points can span R^d (n >= d + 1); a simplex of fewer points is rigid
    with every pair joined, rank n(n-1)/2.
    """
    if n_agents <= dim + 1:
        return n_agents * (n_agents - 1) // 2
    return dim * n_agents - dim * (dim + 1) // 2


def required_bearing_rank(n_agents: int, dim: int) -> int:
    """Rank of the bearing rigidity matrix when only translations and scaling are free: d*n - d - 1."""
    return max(dim * n_agents - dim - 1, 0)


def distance_rigidity_rank(pos: npt.ArrayLike, edges: npt.ArrayLike) -> int:
    """Numerical rank of the distance rigidity matrix of the unit-scaled framework."""
    return _rank(distance_rigidity_matrix(_unit_scaled(pos), edges))


def bearing_rigidity_rank(pos: npt.ArrayLike, edges: npt.ArrayLike) -> int:
    """Numerical rank of the bearing rigidity matrix of the unit-scaled framework."""
    return _rank(bearing_rigidity_matrix(_unit_scaled(pos), edges))


def is_distance_rigid(pos: npt.ArrayLike, edges: npt.ArrayLike) -> bool:
    """Whether the framework ``pos (n, d)`` with ``edges`` is infinitesimally distance rigid in R^d."""
    p = np.asarray(pos, dtype=np.float64)
    n, d = p.shape
    return distance_rigidity_rank(p, edges) == required_distance_rank(n, d)


def is_bearing_rigid(pos: npt.ArrayLike, edges: npt.ArrayLike) -> bool:
    """Whether the framework ``pos (n, d)`` with ``edges`` is infinitesimally bearing rigid in R^d."""
    p = np.asarray(pos, dtype=np.float64)
    n, d = p.shape
    return bearing_rigidity_rank(p, edges) == required_bearing_rank(n, d)


def hessian_max_eigenvalue(
    task: str,
    targets_ned_m: npt.ArrayLike,
    edges: npt.ArrayLike,
    planar: bool,
    *,
    max_iterations: int = 3000,
    rtol: float = 1e-5,
) -> float:
    """Largest eigenvalue of the Hessian of V at the target formation (control gain excluded).

    The sampled loop with zero-order hold moves p+ = p + T k f(p); near the target
    f ≈ -H (p - p*), so p+ - p* ≈ (I - T k H)(p - p*), which diverges when T k λmax(H) > 2 and
    overshoots when it exceeds 1. Saturation only lowers the effective gain, so this test is
    conservative.

    The Hessian is never formed: Lanczos iteration on the PSD operator H, with the matrix-vector
    product computed edge by edge, costs O(m) per iteration and works for thousands of agents.
    For consensus and relative position H = L ⊗ I does not depend on positions; for those tasks
    ``targets_ned_m`` may be the starts.

    Args:
        task: one of ``TASKS``.
        targets_ned_m: (n, 3) float64 [m; mission NED] target positions.
        edges: (m, 2) int undirected edges.
        planar: evaluate in north/east only (the planar law leaves the vertical channel alone).
    """
    if task not in TASKS:
        raise ValueError(f"task must be one of {', '.join(TASKS)}; got {task!r}")
    p = np.asarray(targets_ned_m, dtype=np.float64)
    if planar:
        p = p[:, :2]
    e = _as_edges(edges)
    if len(e) == 0:
        return 0.0
    terms = prepare_edges(task, p, e)
    x = np.random.default_rng(12345).standard_normal(p.shape)
    return _lanczos_max(lambda v: hessian_vector_product(terms, p, v), x,
                        min(max_iterations, x.size), rtol)


def _lanczos_max(matvec: Callable[[FloatArray], FloatArray], start: FloatArray, steps: int,
                 rtol: float) -> float:
    """The largest eigenvalue of a symmetric PSD operator: Lanczos with full
    reorthogonalisation, stopped when a step raises the largest Ritz value (which only grows
    toward lambda_max) by less than ``rtol`` of it, or the Krylov space is invariant (then it
    is exact).

    Why not power iteration: its error shrinks like (lambda_2 / lambda_1)^k, and a ring of a
    thousand vehicles has lambda_2 / lambda_1 = 0.99999: power iteration took 1 632 products
    (0.15 s of a 1000-vehicle mission's validation) to 3.99942, Lanczos takes 50 to 3.99905
    (lambda_max is 4), because the Ritz value converges at the Chebyshev rate, sqrt(gap)
    instead of the gap."""
    basis = np.empty((steps + 1, start.size))
    norm = float(np.linalg.norm(start))
    if norm == 0.0:
        return 0.0
    basis[0] = start.ravel() / norm
    alphas: list[float] = []
    betas: list[float] = []
    estimate = 0.0
    for j in range(steps):
        w = matvec(basis[j].reshape(start.shape)).ravel()
        alpha = float(basis[j] @ w)
        alphas.append(alpha)
        # Full reorthogonalisation, twice (Gram-Schmidt's second pass keeps the basis
        # orthonormal to rounding, so no spurious copies of lambda_max appear).
        for _ in range(2):
            w -= basis[:j + 1].T @ (basis[:j + 1] @ w)
        beta = float(np.linalg.norm(w))
        ritz = _tridiagonal_max(alphas, betas)
        if beta <= 1e-12 * max(abs(ritz), 1e-300):
            return max(ritz, 0.0)  # an invariant subspace: ritz is an eigenvalue exactly
        # The Ritz value only grows toward lambda_max; stop once a step adds less than rtol.
        if j > 0 and ritz - estimate <= rtol * max(abs(ritz), 1e-300):
            return max(ritz, 0.0)
        estimate = ritz
        betas.append(beta)
        basis[j + 1] = w / beta
    return max(estimate, 0.0)


def _tridiagonal_max(alphas: list[float], betas: list[float]) -> float:
    """The largest eigenvalue of the symmetric tridiagonal matrix with diagonal ``alphas`` and
    off-diagonal ``betas`` (one shorter)."""
    k = len(alphas)
    t = np.diag(np.asarray(alphas))
    if k > 1:
        off = np.asarray(betas[:k - 1])
        t += np.diag(off, 1) + np.diag(off, -1)
    return float(np.linalg.eigvalsh(t)[-1])
