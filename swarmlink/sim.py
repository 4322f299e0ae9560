"""The offline closed loop: fly a mission with the real control law and ideal vehicles.

Owns the sampled loop that ``swarmlink sim`` runs: at ``rate_hz`` every agent's command is
computed from the current positions by the same ``control`` calls the agents make; each command
is held for one period (zero-order hold) and the kinematics between ticks are integrated
exactly (straight lines for single integrators, circular arcs for unicycles). It stops when
V < tolerance (converged) or at ``timeout_s``.

The vehicles are ideal: they fly the command at once, and every agent knows every position
exactly. Real PX4 lags a velocity setpoint by ~0.6 s and estimates its position with errors of
tenths of a metre; the mock models both (``mock-vehicle --kinematics px4``, the default), and
``swarmlink run --kinematics ideal`` flies the mock as this simulator assumes.

Rules: no network, no printing; progress goes to an optional callback. Wall-clock time is not
read here except by the caller's progress callback.

Neighbour search for agent avoidance uses a Verlet list: pairs within ``reach + skin`` are found
with the grid of ``obstacles.pairs_within`` every few ticks, chosen so that no pair can close
the skin between rebuilds (two agents approach at most at 2 nu_max); each tick then only filters
that short list.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from .control.law import Command, approach_reach_m, compute_command, initial_blend
from .control.obstacles import (
    SphereSet,
    agent_spheres,
    concat_spheres,
    empty_spheres,
    pairs_within,
    slice_at_altitude,
    sphere_offsets,
)
from .control.params import agent_reach_m, law_params  # re-exported: sim.law_params is public
from .control.tasks import EdgeTerms, formation_gradient, prepare_edges
from .mission import Mission

__all__ = [
    "SimProgress", "SimResult", "Trajectory", "SwarmModel", "simulate", "agent_reach_m", "law_params",
]

FloatArray = npt.NDArray[np.float64]

# Neighbour lists reach at least this far (plus the skin). The least inter-agent distance is
# exact whenever it falls below it; small swarms are measured over all pairs every tick.
_MIN_DISTANCE_CUTOFF_M = 2.0
_EXACT_PAIRS_UP_TO = 64
# How often the neighbour lists are rebuilt; the skin grows with it (2 nu_max per second).
_REBUILD_PERIOD_S = 1.0


@dataclass(frozen=True)
class SimProgress:
    """A snapshot handed to the progress callback."""

    time_s: float
    lyapunov: float
    max_speed_m_s: float
    timeout_s: float


@dataclass
class Trajectory:
    """Every tick's state, kept only when asked for (trace or plot)."""

    ids: tuple[str, ...]
    times_s: list[float] = field(default_factory=list)
    pos_ned_m: list[FloatArray] = field(default_factory=list)
    """per tick (n, 3) positions at the start of the tick."""
    vel_ned_m_s: list[FloatArray] = field(default_factory=list)
    """per tick (n, 3) velocity held during the tick."""
    lyapunov: list[float] = field(default_factory=list)


@dataclass(frozen=True)
class SimResult:
    """The outcome of a simulated mission; ``summary()`` is the JSON contract of ``sim --json``."""

    converged: bool
    time_s: float
    final_lyapunov: float
    max_speed_m_s: float
    min_obstacle_clearance_m: float | None
    min_inter_agent_distance_m: float
    final_positions_ned_m: dict[str, list[float]]
    ticks: int
    trajectory: Trajectory | None

    def summary(self) -> dict[str, object]:
        """The dictionary printed by ``swarmlink sim --json`` (field names are a contract)."""
        return {
            "converged": self.converged,
            "time_s": round(self.time_s, 6),
            "final_V": self.final_lyapunov,
            "max_speed": self.max_speed_m_s,
            "min_obstacle_clearance": self.min_obstacle_clearance_m,
            "min_inter_agent_distance": self.min_inter_agent_distance_m,
            "final_positions": self.final_positions_ned_m,
        }


class SwarmModel:
    """The whole swarm's law, evaluated for all agents at once (the simulator's view).

    Holds what is constant over a mission (edge terms, obstacle spheres, law constants) and the
    Verlet list of nearby vehicles; ``command`` is one control tick.
    """

    def __init__(self, mission: Mission) -> None:
        self.mission = mission
        self.n = len(mission.vehicles)
        self.planar = mission.planar
        self.dim = 2 if mission.planar else 3
        self.gain = mission.control.gain
        self.params = law_params(mission)
        self.dt_s = 1.0 / mission.control.rate_hz
        self.terms: EdgeTerms = prepare_edges(
            mission.control.task, mission.targets_ned_m()[:, : self.dim], mission.edge_array()
        )
        av = mission.avoidance
        self.obstacle_centers_ned_m = np.array(
            [o.center_ned_m for o in mission.obstacles], dtype=np.float64
        ).reshape(-1, 3)
        self.obstacle_radii_m = np.array([o.radius_m for o in mission.obstacles], dtype=np.float64)
        self.obstacle_inflated_m = self.obstacle_radii_m + av.margin_m
        self.agent_sphere_radius_m = av.agent_radius_m + av.margin_m if av.agent_radius_m > 0 else 0.0
        self.agent_reach_m = agent_reach_m(mission, self.params)
        self.pair_cutoff_m = max(self.agent_reach_m, _MIN_DISTANCE_CUTOFF_M)
        # An obstacle matters once its inflated surface is within the trigger distance, or its
        # true surface within the approach cap's reach.
        largest = float(self.obstacle_inflated_m.max()) if len(self.obstacle_inflated_m) else 0.0
        largest_true = float(self.obstacle_radii_m.max()) if len(self.obstacle_radii_m) else 0.0
        self.obstacle_cutoff_m = max(av.trigger_distance_m + largest,
                                     largest_true + approach_reach_m(self.params, moving=False))
        vmax = mission.control.max_speed_m_s
        rebuild_period_s = max(self.dt_s, _REBUILD_PERIOD_S)
        self.rebuild_every = max(1, int(rebuild_period_s / self.dt_s))
        # Between rebuilds a pair closes at most 2 vmax per second (plus one tick of slack).
        self.skin_m = 2.0 * vmax * (self.rebuild_every + 1) * self.dt_s
        self._pairs: tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]] | None = None
        self._obstacle_pairs: tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]] = (
            np.zeros(0, np.int64), np.zeros(0, np.int64))
        self._obstacle_rows = empty_spheres()
        self._tick = 0
        # Least distance over every listed pair at the last tick (>= the true least; equal
        # whenever the true least is below pair_cutoff_m).
        self.list_min_distance_m = math.inf

    def _rebuild(self, pos: FloatArray) -> None:
        # Each unordered pair once; both directions are restored per tick.
        ia, ib, _ = pairs_within(pos, pos, self.pair_cutoff_m + self.skin_m, same_set=True,
                                 unique=True)
        self._pairs = (ia, ib)
        if len(self.obstacle_radii_m):
            ia_o, io, _ = pairs_within(pos, self.obstacle_centers_ned_m,
                                       self.obstacle_cutoff_m + self.skin_m, same_set=False)
            self._obstacle_pairs = (ia_o, io)
            # The approach cap keeps off the true surface, as the agents' spheres do.
            self._obstacle_rows = SphereSet(ia_o, self.obstacle_centers_ned_m[io],
                                            self.obstacle_inflated_m[io],
                                            keep_out_m=self.obstacle_radii_m[io])

    def obstacle_pairs(self) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
        """(agent, obstacle) index pairs that may matter until the next rebuild."""
        return self._obstacle_pairs

    def _near(self, pos: FloatArray) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], FloatArray,
                                               list[FloatArray]]:
        """Unordered pairs (i, j) closer than ``pair_cutoff_m``: i, j, distance and the columns
        (north, east, down) of p_i - p_j."""
        if self._pairs is None or self._tick % self.rebuild_every == 0:
            self._rebuild(pos)
        assert self._pairs is not None
        ia, ib = self._pairs
        diff = [pos[:, axis].take(ia) - pos[:, axis].take(ib) for axis in range(3)]
        # |d|^2 added up as einsum("ij,ij->i") adds three columns (law._toward): the same bits.
        dist2 = (diff[0] * diff[0] + diff[2] * diff[2]) + diff[1] * diff[1]
        self.list_min_distance_m = math.sqrt(float(dist2.min())) if dist2.size else math.inf
        keep = np.flatnonzero(dist2 < self.pair_cutoff_m * self.pair_cutoff_m)
        return ia[keep], ib[keep], np.sqrt(dist2[keep]), [d.take(keep) for d in diff]

    def near_pairs(self, pos: FloatArray) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], FloatArray]:
        """Ordered pairs (i, j), i != j, closer than ``pair_cutoff_m``, with their distances."""
        ia, ib, dist, _ = self._near(pos)
        return np.concatenate([ia, ib]), np.concatenate([ib, ia]), np.concatenate([dist, dist])

    def spheres(self, pos: FloatArray, ia: npt.NDArray[np.int64], ib: npt.NDArray[np.int64], dist: FloatArray) -> SphereSet:
        """Obstacles plus, with agent avoidance, every vehicle within reach of each agent."""
        others = empty_spheres()
        if self.agent_sphere_radius_m > 0:
            close = dist < self.agent_reach_m
            others = agent_spheres(ia[close], pos, ib[close], self.agent_sphere_radius_m,
                                   keep_out_m=self.mission.avoidance.agent_radius_m,
                                   query_down_m=pos[:, 2] if self.planar else None)
        obstacles = self._obstacle_rows
        if self.planar and len(obstacles):
            obstacles = slice_at_altitude(obstacles, pos)
        return concat_spheres(obstacles, others)

    def _spheres_and_offsets(
        self, pos: FloatArray, ia: npt.NDArray[np.int64], ib: npt.NDArray[np.int64],
        dist: FloatArray, diff: list[FloatArray],
    ) -> tuple[SphereSet, tuple[FloatArray, FloatArray] | None]:
        """``spheres`` for the unordered pairs of ``_near`` (the same rows in the same order:
        the obstacles', then (i, j) for every pair, then (j, i)), with each row's offset from
        its agent (``obstacles.sphere_offsets``) taken from the pair differences it already
        has: the same arrays, bit for bit, built in place instead of derived and joined."""
        obstacles = self._obstacle_rows
        if self.planar and len(obstacles):
            obstacles = slice_at_altitude(obstacles, pos)
        if self.agent_sphere_radius_m <= 0:
            return obstacles, None
        close = dist < self.agent_reach_m
        if not close.all():
            keep = close.nonzero()[0]
            ia, ib, dist, diff = ia[keep], ib[keep], dist[keep], [d[keep] for d in diff]
        m, k0 = len(ia), len(obstacles)
        if not m:
            return obstacles, None
        size = k0 + 2 * m
        agent = np.empty(size, dtype=np.int64)
        center = np.empty((size, 3))
        radius = np.full(size, self.agent_sphere_radius_m)
        keep_out = np.full(size, self.mission.avoidance.agent_radius_m)
        moving = np.ones(size, dtype=bool)
        u = np.empty((size, 3))
        norm = np.empty(size)
        if k0:
            agent[:k0] = obstacles.agent
            center[:k0] = obstacles.center_ned_m
            radius[:k0] = obstacles.radius_m
            keep_out[:k0] = obstacles.keep_out()
            moving[:k0] = obstacles.moving_rows()
            u[:k0], norm[:k0] = sphere_offsets(pos, obstacles)
        # Row (i, j) avoids a sphere on p_j (agent_spheres: planar ones at p_i's altitude);
        # its offset p_j - p_i is -(p_i - p_j) exactly, and row (j, i)'s is p_i - p_j.
        first, second = slice(k0, k0 + m), slice(k0 + m, size)
        agent[first], agent[second] = ia, ib
        np.take(pos, ib, axis=0, out=center[first])
        np.take(pos, ia, axis=0, out=center[second])
        for axis in range(2 if self.planar else 3):
            np.negative(diff[axis], out=u[first, axis])
            u[second, axis] = diff[axis]
        if self.planar:
            center[first, 2] = pos[:, 2].take(ia)
            center[second, 2] = pos[:, 2].take(ib)
            u[k0:, 2] = 0.0
            # (n n + 0) + e e is n n + e e exactly.
            dist = np.sqrt(diff[0] * diff[0] + diff[1] * diff[1])
        norm[first] = dist
        norm[second] = dist
        return SphereSet(agent, center, radius, keep_out, moving), (u, norm)

    def command(
        self, pos: FloatArray, yaw: FloatArray, blend: FloatArray,
        vel_actual: FloatArray | None = None,
    ) -> tuple[Command, float, FloatArray]:
        """One control tick for all agents: (command, V, near-pair distances).

        ``vel_actual`` is how the vehicles move now (an ideal integrator: the last command).
        """
        flow, v_share = formation_gradient(self.terms, pos[:, : self.dim], self.gain)
        if self.planar:
            flow = np.column_stack([flow, np.zeros(self.n)])
        ia, ib, dist, diff = self._near(pos)
        spheres, offsets = self._spheres_and_offsets(pos, ia, ib, dist, diff)
        cmd = compute_command(flow, pos, yaw, blend, spheres, self.params, self.dt_s, vel_actual,
                              offsets=offsets)
        self._tick += 1
        return cmd, float(v_share.sum()), np.concatenate([dist, dist])


def _integrate(
    pos: FloatArray, yaw: FloatArray, cmd: Command, dt: float, unicycle: bool
) -> tuple[FloatArray, FloatArray]:
    """Exact motion over one held period."""
    if not unicycle:
        return pos + cmd.vel_ned_m_s * dt, yaw
    v = cmd.forward_speed_m_s
    w = cmd.yaw_rate_rad_s
    new_yaw = yaw + w * dt
    turning = np.abs(w) > 1e-9
    safe_w = np.where(turning, w, 1.0)
    dn = np.where(turning, v / safe_w * (np.sin(new_yaw) - np.sin(yaw)), v * np.cos(yaw) * dt)
    de = np.where(turning, -v / safe_w * (np.cos(new_yaw) - np.cos(yaw)), v * np.sin(yaw) * dt)
    new_pos = pos.copy()
    new_pos[:, 0] += dn
    new_pos[:, 1] += de
    new_pos[:, 2] += cmd.vel_ned_m_s[:, 2] * dt
    return new_pos, np.mod(new_yaw + np.pi, 2.0 * np.pi) - np.pi


def _segment_clearance(
    p0: FloatArray, p1: FloatArray, centers: FloatArray, radii: FloatArray
) -> float:
    """Least distance from segments p0[k]->p1[k] to spheres (centers[k], radii[k]); < 0 inside."""
    if len(p0) == 0:
        return math.inf
    # Segments are short (one tick); only pairs already within 1 m of the surface can set a
    # new minimum below that, the rest are bounded by their end points.
    rel = centers - p0
    ends = np.sqrt(np.einsum("ij,ij->i", rel, rel)) - radii
    near = np.flatnonzero(ends < 1.0)
    if near.size == 0:
        return float(ends.min())
    p0, p1 = np.take(p0, near, axis=0), np.take(p1, near, axis=0)
    centers, radii = np.take(centers, near, axis=0), np.take(radii, near)
    seg = p1 - p0
    seg_len2 = np.einsum("ij,ij->i", seg, seg)
    t = np.einsum("ij,ij->i", centers - p0, seg) / np.where(seg_len2 > 0, seg_len2, 1.0)
    closest = p0 + np.clip(t, 0.0, 1.0)[:, None] * seg
    return float((np.linalg.norm(centers - closest, axis=1) - radii).min())


def _all_obstacles_clearance(pos: FloatArray, centers: FloatArray, radii: FloatArray) -> float:
    """Least distance from any position to any true obstacle surface (chunked)."""
    best = math.inf
    for start in range(0, len(pos), 256):
        d = np.linalg.norm(pos[start : start + 256, None, :] - centers[None, :, :], axis=2) - radii
        best = min(best, float(d.min()))
    return best


def _all_pairs_min(pos: FloatArray) -> float:
    """Least distance over all pairs, in chunks so 1000+ agents stay within memory."""
    n = len(pos)
    best = math.inf
    for start in range(0, n, 256):
        block = pos[start : start + 256]
        d = np.linalg.norm(block[:, None, :] - pos[None, :, :], axis=2)
        rows = np.arange(len(block))
        d[rows, start + rows] = np.inf
        best = min(best, float(d.min()))
    return best


def simulate(
    mission: Mission,
    *,
    record: bool = False,
    progress: Callable[[SimProgress], None] | None = None,
    progress_every_s: float = 1.0,
) -> SimResult:
    """Fly ``mission`` from its starts until V < tolerance or the timeout.

    Args:
        mission: a validated mission.
        record: keep every tick's positions, velocities and V (for ``--trace`` / ``--plot``).
        progress: called about every ``progress_every_s`` of simulated time.

    Returns:
        the ``SimResult``; ``time_s`` is the simulated time at which V first fell below the
        tolerance (or the timeout).
    """
    model = SwarmModel(mission)
    dt = model.dt_s
    n = model.n
    pos = mission.starts_ned_m().copy()
    yaw = np.array([v.heading_rad for v in mission.vehicles], dtype=np.float64)
    blend = initial_blend(n)
    tolerance = mission.convergence.tolerance
    timeout_s = mission.convergence.timeout_s
    max_ticks = int(math.ceil(timeout_s / dt - 1e-9))
    unicycle = model.params.unicycle
    trajectory = Trajectory(mission.ids) if record else None

    centers = model.obstacle_centers_ned_m
    radii = model.obstacle_radii_m
    clearance = _all_obstacles_clearance(pos, centers, radii) if len(radii) else None
    min_pair = _all_pairs_min(pos) if n > 1 else math.inf
    exact_pairs = 1 < n <= _EXACT_PAIRS_UP_TO
    max_speed = 0.0
    next_progress = 0.0
    converged = False
    tick = 0
    lyap = math.inf
    held: FloatArray | None = None
    while True:
        t = tick * dt
        cmd, lyap, _ = model.command(pos, yaw, blend, held)
        held = cmd.vel_ned_m_s
        if exact_pairs:
            min_pair = min(min_pair, _all_pairs_min(pos))
        else:
            min_pair = min(min_pair, model.list_min_distance_m)
        if progress is not None and t >= next_progress:
            progress(SimProgress(t, lyap, max_speed, timeout_s))
            next_progress += progress_every_s
        if lyap < tolerance:
            converged = True
            break
        if tick >= max_ticks:
            break
        speed = math.sqrt(float(np.einsum("ij,ij->i", cmd.vel_ned_m_s, cmd.vel_ned_m_s).max()))
        max_speed = max(max_speed, speed)
        if trajectory is not None:
            trajectory.times_s.append(t)
            trajectory.pos_ned_m.append(pos)
            trajectory.vel_ned_m_s.append(cmd.vel_ned_m_s)
            trajectory.lyapunov.append(lyap)
        new_pos, yaw = _integrate(pos, yaw, cmd, dt, unicycle)
        if clearance is not None:
            # Only pairs in the neighbour list can come near; the others stay beyond its cutoff.
            ia_o, io = model.obstacle_pairs()
            clearance = min(clearance, _segment_clearance(
                np.take(pos, ia_o, axis=0), np.take(new_pos, ia_o, axis=0),
                np.take(centers, io, axis=0), np.take(radii, io)))
        pos = new_pos
        blend = cmd.blend
        tick += 1
    if trajectory is not None:
        trajectory.times_s.append(tick * dt)
        trajectory.pos_ned_m.append(pos)
        trajectory.vel_ned_m_s.append(np.zeros_like(pos))
        trajectory.lyapunov.append(lyap)
    if clearance is not None:
        clearance = min(clearance, _all_obstacles_clearance(pos, centers, radii))
    if n > 1:
        min_pair = min(min_pair, _all_pairs_min(pos))
    final = {vid: [float(x) for x in pos[i]] for i, vid in enumerate(mission.ids)}
    return SimResult(
        converged=converged,
        time_s=tick * dt,
        final_lyapunov=lyap,
        max_speed_m_s=max_speed,
        min_obstacle_clearance_m=clearance,
        min_inter_agent_distance_m=min_pair,
        final_positions_ned_m=final,
        ticks=tick,
        trajectory=trajectory,
    )
