"""Whole-mission checks (layer 3 of ``swarmlink.mission``): the rules no single field settles.

This module owns the checks that judge the parsed sections together, in the order
``_check_formation`` runs them: a connected graph; for distance and bearing tasks, distinct
neighbouring targets and an infinitesimally (distance or bearing) rigid target formation;
starts and targets outside the obstacles inflated by ``avoidance.margin``; the sampled loop
``gain * lambda_max / rate_hz`` (the discrete loop ``p+ = p + (gain / rate_hz) f`` diverges at 2
and overshoots from 1) and the lagged loop (``LAGGED_LOOP_RINGS``, ``lagged_damping_ratio``);
close starts (``close_pairs``); a unicycle mission that is not planar. It also owns the margin a
mission needs (``governing_error_m``, ``needed_margin_m``), which ``_check_margin_step`` warns
about. The math lives in ``swarmlink.control.rigidity``; the summary quotes these numbers
(``swarmlink.mission_summary``), so a threshold is defined here once.

It gets sections already checked field by field (``swarmlink.mission_schema``) and the YAML tree
only to find the line to blame: it must not check a field's type, sign or default again, build
the ``Mission``, or word the summary; nor read files, fly, open sockets, look at clocks, log or
print. It imports ``mission_types`` and ``mission_schema``, never ``mission_summary`` or
``swarmlink.mission``. Its ``_`` names are shared with the other ``mission_*`` modules and
``swarmlink.mission`` only.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np

from swarmlink.control.rigidity import (
    bearing_rigidity_rank,
    connected_components,
    distance_rigidity_rank,
    hessian_max_eigenvalue,
    is_bearing_rigid,
    is_connected,
    is_distance_rigid,
    required_bearing_rank,
    required_distance_rank,
)
from swarmlink.checks import Checker, show_vec
from swarmlink.mission_schema import _abbreviate, _VehicleLines
from swarmlink.mission_types import (
    _PLANAR_TOL_M,
    AvoidanceConfig,
    ControlConfig,
    Obstacle,
    VehicleSpec,
    _FloatArray,
)
from swarmlink.yaml_lines import LineDict

__all__ = [
    "LAGGED_LOOP_RINGS",
    "close_pairs",
    "governing_error_m",
    "lagged_damping_ratio",
    "needed_margin_m",
]

_COINCIDENT_TOL_M = 1e-6


class _Rigidity(NamedTuple):
    """How a task's target formation must be rigid, and the test of it (control/rigidity.py)."""

    kind: str
    is_rigid: Callable[[_FloatArray, _FloatArray], bool]
    rank: Callable[[_FloatArray, _FloatArray], int]
    required_rank: Callable[[int, int], int]


_RIGIDITY = {
    "distance": _Rigidity("infinitesimally rigid", is_distance_rigid, distance_rigidity_rank,
                          required_distance_rank),
    "bearing": _Rigidity("infinitesimally bearing rigid", is_bearing_rigid, bearing_rigidity_rank,
                         required_bearing_rank),
}
_MIN_START_SPACING_M = 0.5
_MAX_LISTED = 5  # close-start pairs listed one by one before they are counted


# --------------------------------------------------------------------------------------------
# Layer 3: whole-mission checks.


def governing_error_m(avoidance: AvoidanceConfig, *, level: bool) -> float:
    """The position error a sphere can be approached with: the horizontal one when every
    sphere is met level (a planar mission whose obstacles are centred on its plane: the
    direction to each centre has no down part), else the larger of the two."""
    if level:
        return avoidance.position_error_m
    return max(avoidance.position_error_m, avoidance.vertical_error_m)


def needed_margin_m(control: ControlConfig, avoidance: AvoidanceConfig, *,
                    level: bool = False) -> float:
    """The margin a mission needs: the position error (``governing_error_m``), plus one
    control step at max_speed (the distance a vehicle covers before the law sees it has
    crossed into the margin)."""
    return governing_error_m(avoidance, level=level) + control.max_speed_m_s / control.rate_hz


def _check_margin_step(ck: Checker, root: LineDict, control: ControlConfig,
                       avoidance: AvoidanceConfig, has_obstacles: bool, level: bool) -> None:
    """Warn when the margin is thinner than the position error plus one sampled step."""
    if not has_obstacles and avoidance.agent_radius_m <= 0:
        return
    step = control.max_speed_m_s / control.rate_hz
    needed = needed_margin_m(control, avoidance, level=level)
    if avoidance.margin_m >= needed:
        return
    section = root.get("avoidance")
    if isinstance(section, LineDict) and "margin" in section.key_lines:
        line = section.key_lines["margin"]
    else:
        line = root.key_lines.get("avoidance", root.key_lines.get("control", 1))
    ck.warn(line, "avoidance.margin",
            f"{avoidance.margin_m:g} m is less than this mission needs: avoidance."
            f"{_error_name(avoidance, level)} "
            f"{governing_error_m(avoidance, level=level):g} m + one control step "
            f"(max_speed/rate_hz = {step:.3g} m) = {needed:.3g} m, so a vehicle whose estimate "
            f"is that far off may touch an obstacle; raise margin to {needed:.3g} m, or lower "
            f"max_speed or {_error_name(avoidance, level)}")


def _error_name(avoidance: AvoidanceConfig, level: bool) -> str:
    """The key that sets ``governing_error_m``."""
    return ("vertical_position_error" if not level
            and avoidance.vertical_error_m > avoidance.position_error_m else "position_error")


#: gain*lambda_max*(response_time + 1/rate_hz) from which ``validate`` warns. The stiffest mode
#: of the flow, K = gain*lambda_max, behind a first-order lag tau (PX4's response, plus one
#: control period) is tau s^2 + s + K = 0: damping ratio 1 / (2 sqrt(K tau)), 0.22 here. The
#: limit is where the measurements put it, on the PX4-like mock: a 10-vehicle relative-position
#: ring (lambda_max 4, tau 0.65 s) held its formation with commands of 0.10, 0.16 and 0.35 m/s
#: (median, last 10 s) at 1.3, 2.6 and 3.9, and flew a limit cycle at max_speed (2 m/s) for
#: over two minutes at 5.2; paper-fig5's unicycles (4.87) converge in 4.5-5.5 s, and on PX4
#: SITL a lower gain (3.9) did not make them faster (12.5-20.4 s against 8.1-17.3 s).
LAGGED_LOOP_RINGS = 5.0


def lagged_damping_ratio(lagged_loop: float) -> float:
    """The damping ratio of the flow's stiffest mode behind the vehicle's lag, from
    K tau = gain*lambda_max*(response_time + 1/rate_hz) (``LAGGED_LOOP_RINGS``)."""
    return 1.0 / (2.0 * math.sqrt(lagged_loop)) if lagged_loop > 0 else math.inf


def _count(k: int, noun: str) -> str:
    return f"{k} {noun}" if k == 1 else f"{k} {noun}s"


def close_pairs(points: _FloatArray, within_m: float) -> list[tuple[int, int, float]]:
    """Every pair (i, j, distance), i < j, of ``points`` (n, 3) closer than ``within_m``, in
    (i, j) order. A sweep along the axis the points spread most on: only pairs within
    ``within_m`` on that axis are measured, so a swarm costs O(n log n) unless its vehicles
    crowd into one slab that thin."""
    n = len(points)
    if n < 2:
        return []
    axis = int(np.argmax(np.ptp(points, axis=0)))
    order = np.argsort(points[:, axis], kind="stable")
    along = points[order, axis]
    reach = np.searchsorted(along, along + within_m, side="left")  # candidates: order[a+1:reach[a]]
    counts = np.maximum(reach - np.arange(n) - 1, 0)
    if not counts.sum():
        return []
    a = np.repeat(np.arange(n), counts)
    b = a + 1 + (np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts))
    i, j = order[a], order[b]
    gap = np.linalg.norm(points[i] - points[j], axis=1)
    keep = gap < within_m
    i, j, gap = np.minimum(i, j)[keep], np.maximum(i, j)[keep], gap[keep]
    first = np.lexsort((j, i))
    return [(int(i[k]), int(j[k]), float(gap[k])) for k in first]


def _check_formation(
    ck: Checker, root: LineDict, control: ControlConfig, specs: Sequence[VehicleSpec],
    lines: Sequence[_VehicleLines], edges: tuple[tuple[int, int], ...],
    obstacles: Sequence[Obstacle], obstacle_lines: Sequence[int], avoidance: AvoidanceConfig,
) -> bool:
    """Run the whole-mission checks in order; return ``planar``."""
    n, task = len(specs), control.task
    ids = [v.id for v in specs]
    graph_line = root.key_lines["graph"]
    edge_array = np.array(edges, dtype=np.int64).reshape(-1, 2)
    starts = np.array([v.start_ned_m for v in specs], dtype=np.float64)
    if task == "consensus":
        pos = starts
    else:
        pos = np.array([v.target_ned_m for v in specs], dtype=np.float64)
    planar = bool(np.ptp(pos[:, 2]) <= _PLANAR_TOL_M)
    got_edges = f"{_count(len(edges), 'edge')} over {_count(n, 'vehicle')}"

    if not is_connected(n, edge_array):
        parts = connected_components(n, edge_array)
        shown = " | ".join("{" + _abbreviate([ids[i] for i in part], 4) + "}"
                           for part in parts[:4])
        more = f" | ... ({len(parts)} parts)" if len(parts) > 4 else ""
        ck.fail(graph_line, "graph",
                f"the graph is disconnected: {shown}{more}; every vehicle must be linked, "
                "directly or through others, to every other", got_edges)

    if task in ("distance", "bearing"):
        for i, j in edges:
            if np.linalg.norm(pos[i] - pos[j]) < _COINCIDENT_TOL_M:
                ck.fail(lines[j].target, f"vehicles[{j}].target",
                        f"coincides with the target of vehicles[{i}] ({ids[i]}), and the graph "
                        f"joins them; a {task} formation needs distinct targets for neighbours",
                        show_vec(pos[j]))
        d = 2 if planar else 3
        flat = pos[:, :d]
        rigidity = _RIGIDITY.get(task)
        if rigidity is not None and not rigidity.is_rigid(flat, edge_array):
            ck.fail(graph_line, "graph",
                    f"{task} formation is not {rigidity.kind} in {d}-D "
                    f"(rank {rigidity.rank(flat, edge_array)} of "
                    f"{rigidity.required_rank(n, d)} needed); add edges or change targets",
                    got_edges)

    if obstacles:
        centres = np.array([o.center_ned_m for o in obstacles], dtype=np.float64)
        keep_out = np.array([o.radius_m for o in obstacles]) + avoidance.margin_m
        # places[k, 0] is the start of vehicle k, places[k, 1] its target (NaN when ignored).
        places = np.stack([starts, starts * np.nan if task == "consensus" else pos], axis=1)
        gaps = np.linalg.norm(places[:, :, None, :] - centres[None, None, :, :], axis=3)
        inside = np.argwhere(gaps < keep_out)  # row-major: first vehicle, start before target
        if len(inside):
            k, which, o = (int(x) for x in inside[0])
            what = ("start", "target")[which]
            obstacle = obstacles[o]
            ck.fail((lines[k].start, lines[k].target)[which], f"vehicles[{k}].{what}",
                    f"is inside obstacles[{o}] (line {obstacle_lines[o]}: centre "
                    f"{show_vec(obstacle.center_ned_m)}, radius {obstacle.radius_m:g} m "
                    f"+ avoidance.margin {avoidance.margin_m:g} m = {keep_out[o]:g} m); move it out",
                    f"{gaps[k, which, o]:.3g} m from the centre")

    lam = hessian_max_eigenvalue(task, pos, edge_array, planar)
    loop = control.gain * lam / control.rate_hz
    cm: LineDict = root["control"]
    gain_line = cm.key_lines.get("gain", root.key_lines["control"])
    said = (f"gain*lambda_max/rate_hz = {control.gain:g}*{lam:.4g}/{control.rate_hz:g} "
            f"= {loop:.3g}")
    fix = (f"for a monotone approach (below 1) lower gain under {control.rate_hz / lam:.3g} "
           f"or raise rate_hz over {control.gain * lam:.3g}") if lam > 0 else ""
    if loop >= 2.0:
        ck.fail(gain_line, "control.gain",
                f"the sampled control loop diverges: {said} >= 2; {fix}", f"gain {control.gain:g}")
    if loop >= 1.0:
        ck.warn(gain_line, "control.gain",
                f"the sampled control loop overshoots: {said} >= 1, so vehicles oscillate "
                f"about the target before settling; {fix}")
    lag_s = avoidance.response_time_s + 1.0 / control.rate_hz
    lagged = control.gain * lam * lag_s
    if avoidance.response_time_s > 0 and lagged >= LAGGED_LOOP_RINGS:
        ck.warn(gain_line, "control.gain",
                f"on vehicles that lag their setpoints by avoidance.response_time the formation "
                f"rings about its target: gain*lambda_max*(response_time + 1/rate_hz) = "
                f"{control.gain:g}*{lam:.4g}*{lag_s:.3g} = {lagged:.3g} >= {LAGGED_LOOP_RINGS:g} "
                f"(damping ratio {lagged_damping_ratio(lagged):.2f}; on the PX4-like mock a "
                f"ring at 5.2 flew a limit cycle at max_speed); to settle, lower gain under "
                f"{LAGGED_LOOP_RINGS / (lam * lag_s):.3g}")

    spacing = max(_MIN_START_SPACING_M, 2.0 * avoidance.agent_radius_m)
    close = close_pairs(starts, spacing)
    for i, j, gap in close[:_MAX_LISTED]:
        why = (f"closer than 2*avoidance.agent_radius = {2 * avoidance.agent_radius_m:g} m, "
               "so the vehicles overlap" if gap < 2 * avoidance.agent_radius_m
               else f"closer than {_MIN_START_SPACING_M:g} m")
        ck.warn(lines[j].start, f"vehicles[{j}].start",
                f"{gap:.3g} m from the start of vehicles[{i}] ({ids[i]}); {why}")
    if len(close) > _MAX_LISTED:
        ck.warn(lines[close[_MAX_LISTED][1]].start, "vehicles",
                f"{len(close) - _MAX_LISTED} more pairs of starts closer than {spacing:g} m")

    if control.kinematics == "unicycle" and not planar:
        where = "starts" if task == "consensus" else "targets"
        ck.warn(root.key_lines["vehicles"], "vehicles",
                f"unicycle mission is not planar (the {where} have different down values); "
                "unicycles steer in the horizontal plane only, and down is flown as a plain "
                "integrator")
    return planar

