"""Spheres to avoid: which one is ahead of an agent, and the bearing of its rim.

Owns the geometry of the paper's obstacle avoidance (Section IV-B, Fig. 2a) in 3-D: obstacles
and, when ``avoidance.agent_radius`` > 0, other vehicles are spheres (already inflated by the
margin); a sphere is *ahead* of agent i when p_i is within the trigger distance of its surface
and the direction of travel points into the cone of rays that hit it. The rim bearing h^d is the
unit vector from p_i to the sphere's rim in the plane of the direction of travel and the centre,
on the side of the direction of travel (the tangent nearest to it).

Also owns the neighbour search that turns "every other vehicle" into a short list of nearby
pairs (a uniform grid, O(n) for bounded density) so 1000-vehicle swarms never test all pairs.

Rules: pure numpy, no I/O, no clock, no logging. Arrays are NED metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = [
    "SphereSet",
    "RimHits",
    "empty_spheres",
    "obstacle_spheres",
    "agent_spheres",
    "concat_spheres",
    "slice_at_altitude",
    "pairs_within",
    "rim_hits",
    "sphere_offsets",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

_EPS = 1e-12
_EAST = np.array([0.0, 1.0, 0.0])


@dataclass(frozen=True)
class SphereSet:
    """Candidate spheres, each paired with the agent that must avoid it.

    One agent may appear many times (one row per obstacle or nearby vehicle).
    """

    agent: IntArray
    """(k,) int64 index of the agent this row concerns."""
    center_ned_m: FloatArray
    """(k, 3) float64 [m; NED] sphere centre."""
    radius_m: FloatArray
    """(k,) float64 [m] inflated radius (true radius + margin)."""
    keep_out_m: FloatArray | None = None
    """(k,) float64 [m] true radius, never to be entered (the inflated radius less the margin);
    None means ``radius_m``."""
    moving: BoolArray | None = None
    """(k,) the sphere is another vehicle, which brakes too; None means none is."""

    def __len__(self) -> int:
        return int(self.agent.shape[0])

    def keep_out(self) -> FloatArray:
        """``keep_out_m``, filled."""
        return self.radius_m if self.keep_out_m is None else self.keep_out_m

    def moving_rows(self) -> BoolArray:
        """``moving``, filled."""
        return np.zeros(len(self), dtype=bool) if self.moving is None else self.moving


def empty_spheres() -> SphereSet:
    """A set with no spheres."""
    return SphereSet(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0))


def obstacle_spheres(
    n_agents: int, centers_ned_m: npt.ArrayLike, radii_m: npt.ArrayLike, margin_m: float
) -> SphereSet:
    """Every obstacle for every agent: (n_agents * K) rows, radii inflated by ``margin_m``."""
    c = np.asarray(centers_ned_m, dtype=np.float64).reshape(-1, 3)
    true_r = np.asarray(radii_m, dtype=np.float64).reshape(-1)
    k = len(true_r)
    if k == 0 or n_agents == 0:
        return empty_spheres()
    agent = np.repeat(np.arange(n_agents, dtype=np.int64), k)
    return SphereSet(agent, np.tile(c, (n_agents, 1)), np.tile(true_r + margin_m, n_agents),
                     np.tile(true_r, n_agents), np.zeros(n_agents * k, dtype=bool))


def agent_spheres(
    query_index: IntArray,
    other_pos_ned_m: FloatArray,
    other_index: IntArray,
    radius_m: float,
    *,
    keep_out_m: float | None = None,
    query_down_m: FloatArray | None = None,
) -> SphereSet:
    """Spheres of radius ``radius_m`` around other vehicles, one row per (query, other) pair.

    ``keep_out_m`` is the distance between centres that must never be crossed (the vehicle's
    own radius; ``radius_m`` when None): ``radius_m`` adds the margin to it.

    With ``query_down_m`` (planar flight) each sphere is centred at its querying agent's own
    altitude instead: a vertical cylinder, so a vehicle slightly above or below still counts
    with its full radius and every rim bearing stays horizontal.
    """
    center = np.take(np.asarray(other_pos_ned_m, dtype=np.float64), other_index, axis=0)
    if query_down_m is not None:
        center[:, 2] = np.asarray(query_down_m, dtype=np.float64).take(query_index)
    k = len(query_index)
    return SphereSet(
        np.asarray(query_index, dtype=np.int64), center, np.full(k, float(radius_m)),
        np.full(k, float(radius_m if keep_out_m is None else keep_out_m)), np.ones(k, dtype=bool),
    )


def concat_spheres(*sets: SphereSet) -> SphereSet:
    """Rows of all ``sets`` in order."""
    sets = tuple(s for s in sets if len(s))
    if not sets:
        return empty_spheres()
    if len(sets) == 1:
        return sets[0]
    return SphereSet(
        np.concatenate([s.agent for s in sets]),
        np.concatenate([s.center_ned_m for s in sets]),
        np.concatenate([s.radius_m for s in sets]),
        np.concatenate([s.keep_out() for s in sets]),
        np.concatenate([s.moving_rows() for s in sets]),
    )


def slice_at_altitude(spheres: SphereSet, pos_ned_m: FloatArray) -> SphereSet:
    """For planar flight: each sphere becomes its circle at the agent's own altitude.

    A vehicle that only moves north/east meets a sphere as the disc where the sphere cuts its
    horizontal plane; spheres that miss the plane are dropped. The result has no vertical
    offsets, so every rim bearing is horizontal.
    """
    if not len(spheres):
        return spheres
    own_down = np.asarray(pos_ned_m, dtype=np.float64)[:, 2].take(spheres.agent)
    dz = spheres.center_ned_m[:, 2] - own_down
    keep = np.abs(dz) < spheres.radius_m
    center = np.compress(keep, spheres.center_ned_m, axis=0)
    center[:, 2] = own_down[keep]
    radius = np.sqrt(spheres.radius_m[keep] ** 2 - dz[keep] ** 2)
    keep_out = np.sqrt(np.maximum(spheres.keep_out()[keep] ** 2 - dz[keep] ** 2, 0.0))
    return SphereSet(spheres.agent[keep], center, radius, keep_out, spheres.moving_rows()[keep])


def pairs_within(
    pos_a_ned_m: FloatArray,
    pos_b_ned_m: FloatArray,
    cutoff_m: float,
    *,
    same_set: bool,
    unique: bool = False,
) -> tuple[IntArray, IntArray, FloatArray]:
    """All pairs (a, b) with |pos_a[a] - pos_b[b]| < cutoff_m, found with a uniform grid.

    Args:
        pos_a_ned_m: (na, 3) query positions.
        pos_b_ned_m: (nb, 3) candidate positions.
        cutoff_m: > 0 search radius.
        same_set: the two arrays are the same agents; pairs (i, i) are dropped and both
            (i, j) and (j, i) are returned.
        unique: with ``same_set``, return each unordered pair once (either direction); this
            probes only half of the neighbouring cells and costs about half as much.

    Returns:
        (ia, ib, distance) arrays of equal length.
    """
    a = np.asarray(pos_a_ned_m, dtype=np.float64)
    b = np.asarray(pos_b_ned_m, dtype=np.float64)
    if len(a) == 0 or len(b) == 0 or cutoff_m <= 0:
        z = np.zeros(0, np.int64)
        return z, z, np.zeros(0)
    cell = float(cutoff_m)
    lo = np.minimum(a.min(axis=0), b.min(axis=0))
    cb = np.floor((b - lo) / cell).astype(np.int64)
    ca = np.floor((a - lo) / cell).astype(np.int64)
    span = np.maximum(cb.max(axis=0), ca.max(axis=0)) + 3
    # Linear cell ids with a one-cell border so that neighbour offsets never wrap around.
    mult = np.array([span[1] * span[2], span[2], 1], dtype=np.int64)
    key_b = (cb + 1) @ mult
    order = np.argsort(key_b, kind="stable")
    sorted_keys = key_b[order]
    key_a = (ca + 1) @ mult
    # Probe only along axes the points spread over: a planar swarm needs 9 cells, not 27.
    spread = [(-1, 0, 1) if span[axis] > 3 else (0,) for axis in range(3)]
    cells = [(dx, dy, dz) for dx in spread[0] for dy in spread[1] for dz in spread[2]]
    half = same_set and unique
    if half:
        # Cell pairs are symmetric: keep the zero offset and the lexicographically positive ones.
        cells = [c for c in cells if c >= (0, 0, 0)]
    offsets = np.array(cells, dtype=np.int64) @ mult
    probe = key_a[:, None] + offsets[None, :]
    start = np.searchsorted(sorted_keys, probe, side="left").ravel()
    stop = np.searchsorted(sorted_keys, probe, side="right").ravel()
    counts = stop - start
    total = int(counts.sum())
    if total == 0:
        z = np.zeros(0, np.int64)
        return z, z, np.zeros(0)
    ia = np.repeat(np.repeat(np.arange(len(a), dtype=np.int64), offsets.size), counts)
    # Position within each run: a global arange minus the run's starting offset.
    run_start = np.repeat(np.cumsum(counts) - counts, counts)
    ib = order[np.repeat(start, counts) + np.arange(total) - run_start]
    diff = a.take(ia, axis=0) - b.take(ib, axis=0)
    dist = np.sqrt(np.einsum("ij,ij->i", diff, diff))
    keep = dist < cutoff_m
    if half:
        # Within one cell each pair appears twice: keep i < j there (the zero offset is first).
        in_cell = np.repeat(np.tile(np.arange(offsets.size) == 0, len(a)), counts)
        keep &= ~in_cell | (ia < ib)
    elif same_set:
        keep &= ia != ib
    return ia[keep], ib[keep], dist[keep]


@dataclass(frozen=True)
class RimHits:
    """What each candidate sphere means for its agent, for one direction of travel."""

    ahead: BoolArray
    """(k,) the sphere is within the trigger distance and the direction points into its cone."""
    inside: BoolArray
    """(k,) the agent is already inside the inflated sphere (within the margin)."""
    surface_distance_m: FloatArray
    """(k,) distance from the agent to the inflated surface (negative inside)."""
    rim_bearing: FloatArray
    """(k, 3) unit h^d toward the rim, in the plane of the direction and the centre (rows
    that are ahead; zero elsewhere)."""


def sphere_offsets(pos_ned_m: FloatArray, spheres: SphereSet) -> tuple[FloatArray, FloatArray]:
    """Per row: u = centre - p_i (its agent's position) and |u|.

    The geometry every per-row test starts from; the law computes it once per step and hands
    it to ``rim_hits`` and the approach cap instead of each deriving it again.
    """
    u = spheres.center_ned_m - np.asarray(pos_ned_m, dtype=np.float64).take(spheres.agent, axis=0)
    return u, np.sqrt(np.einsum("ij,ij->i", u, u))


def rim_hits(
    pos_ned_m: FloatArray,
    direction: FloatArray,
    spheres: SphereSet,
    trigger_distance_m: float,
    *,
    offsets: tuple[FloatArray, FloatArray] | None = None,
) -> RimHits:
    """Test every candidate sphere against its agent's direction of travel.

    A sphere of inflated radius R at distance D from p_i subtends the cone of half-angle
    alpha = asin(R / D) about u = centre - p_i. The direction d is in the cone when
    angle(d, u) < alpha. The rim bearing is h^d = cos(alpha) u/|u| + sin(alpha) w/|w| with
    w = d - (d.u) u/|u|^2: the tangent ray in the plane of d and u on d's side, so
    angle(h^d, d) = alpha - angle(d, u) < alpha < 90 deg (the condition of Theorem 1(b)).
    When d points exactly at the centre the rim is taken to the right in the horizontal plane
    (east when heading north). Inside the inflated sphere (D <= R) alpha is 90 deg: the rim
    bearing is the tangent of the centre direction, so moving along it never gets closer.

    Args:
        pos_ned_m: (n, 3) agent positions.
        direction: (n, 3) direction of travel per agent (need not be unit; zero = not moving).
        spheres: candidate spheres (k rows).
        trigger_distance_m: > 0.
        offsets: ``sphere_offsets(pos_ned_m, spheres)`` if already computed (the same arrays
            either way).

    Returns:
        per-row ``RimHits``.
    """
    k = len(spheres)
    pos_ned_m = np.asarray(pos_ned_m, dtype=np.float64)
    direction = np.asarray(direction, dtype=np.float64)
    u, dist = sphere_offsets(pos_ned_m, spheres) if offsets is None else offsets
    surface = dist - spheres.radius_m
    ahead = np.zeros(k, dtype=bool)
    # The rim bearing is only filled for rows that are ahead: the law never reads the others.
    rim = np.zeros((k, 3))
    inside = surface <= 0.0
    idx = (surface < trigger_distance_m).nonzero()[0]
    if idx.size:
        d = direction.take(spheres.agent.take(idx), axis=0)
        d_norm = np.sqrt(np.einsum("ij,ij->i", d, d))
        inv_dist = 1.0 / np.maximum(dist[idx], _EPS)
        # cos(angle(d, u)) > cos(alpha)  <=>  d.u / (|d| |u|) > sqrt(1 - (R/|u|)^2)
        u_near = u.take(idx, axis=0)
        cos_angle = np.einsum("ij,ij->i", d, u_near) * inv_dist / np.where(d_norm > _EPS, d_norm, 1.0)
        sin_alpha = np.minimum(spheres.radius_m[idx] * inv_dist, 1.0)
        cos_alpha = np.sqrt(1.0 - sin_alpha * sin_alpha)
        hit = (d_norm > _EPS) & (cos_angle > cos_alpha)
        sel = hit.nonzero()[0]
        if sel.size:
            rows = idx[sel]
            ahead[rows] = True
            u_hat = u_near.take(sel, axis=0) * inv_dist[sel, None]
            d_hat = d.take(sel, axis=0) / d_norm[sel, None]
            w = d_hat - cos_angle[sel, None] * u_hat
            w_norm = np.sqrt(np.einsum("ij,ij->i", w, w))
            w_hat = w / np.maximum(w_norm, 1e-300)[:, None]
            straight = (w_norm <= 1e-9).nonzero()[0]
            if straight.size:
                # Straight at the centre: turn right in the horizontal plane, i.e. down x u.
                u_s = u_hat[straight]
                right = np.stack([-u_s[:, 1], u_s[:, 0], np.zeros(straight.size)], axis=1)
                right_norm = np.sqrt(np.einsum("ij,ij->i", right, right))
                w_hat[straight] = np.where(
                    (right_norm > 1e-9)[:, None],
                    right / np.maximum(right_norm, 1e-300)[:, None],
                    _EAST,
                )
            rim[rows] = cos_alpha[sel, None] * u_hat + sin_alpha[sel, None] * w_hat
    return RimHits(ahead, inside, surface, rim)
