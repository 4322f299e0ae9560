"""Ground-truth files: reading them, and the safety figures a run's summary takes from them.

A truth file is JSON lines, one true vehicle state per line in the mission frame (written by the
mock's ``--truth`` and by ``transport/px4_truth.py`` for PX4 SITL SIH; format in that module's
docstring). Pure: reads a file, computes with numpy, knows nothing of processes or networks.
Truncated or malformed lines (a file still being written) are skipped.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

__all__ = ["TruthTrack", "estimate_error", "estimate_warning", "read_truth", "truth_breach",
           "truth_safety"]

FloatArray = npt.NDArray[np.float64]
_PAIR_GRID_S = 0.1
"""Vehicles are compared with each other on a common grid of this period (linear interpolation
between their samples: the mock writes 10 Hz, SIH 25 Hz)."""


@dataclass(frozen=True)
class TruthTrack:
    """One vehicle's true states, in time order."""

    times_s: FloatArray
    """(T,) [s; the writer's clock]."""
    pos_ned_m: FloatArray
    """(T, 3) [m; mission frame NED]."""
    armed: npt.NDArray[np.bool_]
    landed: npt.NDArray[np.bool_]


def read_truth(path: Path) -> dict[int, TruthTrack]:
    """Every vehicle's track in the truth file at ``path``, by sysid (empty if unreadable)."""
    rows: dict[int, list[tuple[float, float, float, float, bool, bool]]] = {}
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return {}
    for line in text.splitlines():
        try:
            e = json.loads(line)
            row = (float(e["t"]), float(e["north"]), float(e["east"]), float(e["down"]),
                   bool(e["armed"]), bool(e["landed"]))
            sysid = int(e["sysid"])
        except (ValueError, KeyError, TypeError):
            continue
        if all(math.isfinite(x) for x in row[:4]):
            rows.setdefault(sysid, []).append(row)
    tracks = {}
    for sysid, got in rows.items():
        got.sort(key=lambda r: r[0])
        a = np.array([r[:4] for r in got], dtype=np.float64)
        tracks[sysid] = TruthTrack(a[:, 0], a[:, 1:4], np.array([r[4] for r in got]),
                                   np.array([r[5] for r in got]))
    return tracks


def truth_safety(tracks: dict[int, TruthTrack], sysids: Sequence[int],
                 centers_ned_m: FloatArray, radii_m: FloatArray) -> dict[str, object]:
    """The least true clearance to an obstacle's surface and the least true distance between two
    vehicles over the whole file, and how many states they come from.

    Args:
        tracks: from ``read_truth``.
        sysids: the swarm's vehicles; a missing one makes the figures None (cannot be judged).
        centers_ned_m: (K, 3) obstacle centres [m; mission frame NED]; radii_m: (K,) [m].

    Returns:
        ``{"min_obstacle_clearance": m or None, "min_inter_agent_distance": m or None,
        "samples": states read}``; clearance is None without obstacles.
    """
    have = [tracks[s] for s in sysids if s in tracks and len(tracks[s].times_s)]
    samples = sum(len(t.times_s) for t in have)
    if len(have) != len(sysids):
        return {"min_obstacle_clearance": None, "min_inter_agent_distance": None,
                "samples": samples}
    clearance: float | None = None
    if len(radii_m):
        clearance = min(
            float((np.linalg.norm(t.pos_ned_m[:, None, :] - centers_ned_m[None], axis=2)
                   - radii_m).min()) for t in have)
    closest: float | None = None
    if len(have) > 1:
        start = max(float(t.times_s[0]) for t in have)
        end = min(float(t.times_s[-1]) for t in have)
        if end >= start:
            grid = np.arange(start, end + 1e-9, _PAIR_GRID_S)
            pos = np.stack([np.column_stack([np.interp(grid, t.times_s, t.pos_ned_m[:, a])
                                             for a in range(3)]) for t in have], axis=1)
            n = len(have)
            chunk = max(1, 2_000_000 // (n * n))  # bound the (T, n, n) distance block in memory
            closest = math.inf
            for i in range(0, len(grid), chunk):
                p = pos[i:i + chunk]
                d = np.linalg.norm(p[:, :, None, :] - p[:, None, :, :], axis=3)
                d[:, np.arange(n), np.arange(n)] = np.inf
                closest = min(closest, float(d.min()))
    return {"min_obstacle_clearance": clearance, "min_inter_agent_distance": closest,
            "samples": samples}


def truth_breach(safety: object, agent_radius_m: float) -> str | None:
    """What ``truth_safety``'s figures show that no flight may do, or None: a vehicle inside
    an obstacle, or two vehicles closer than ``avoidance.agent_radius``. A run that did so
    fails, whatever the agents believed (they judge on PX4's estimates, 0.1-0.5 m off)."""
    if not isinstance(safety, dict):
        return None  # no truth: nothing to judge on
    clearance = safety.get("min_obstacle_clearance")
    if isinstance(clearance, (int, float)) and clearance < 0:
        return (f"by the ground truth a vehicle went {-clearance:.2f} m inside an obstacle "
                "(summary truth.min_obstacle_clearance): the agents steer on the vehicles' "
                "position estimates; give the mission more avoidance.margin or "
                "avoidance.position_error")
    closest = safety.get("min_inter_agent_distance")
    if agent_radius_m > 0 and isinstance(closest, (int, float)) and closest < agent_radius_m:
        return (f"by the ground truth two vehicles came within {closest:.2f} m of each other, "
                f"inside avoidance.agent_radius {agent_radius_m:g} m (summary "
                "truth.min_inter_agent_distance): give the mission more avoidance.margin")
    return None


def estimate_error(track: TruthTrack, times_s: FloatArray, believed_ned_m: FloatArray
                   ) -> dict[str, float | int] | None:
    """How far one vehicle's position estimate (what its agent steered on: its flight log) was
    from the truth, horizontally and vertically: ``{"horizontal_p99", "horizontal_max",
    "vertical_p99", "vertical_max": m, "samples": n}``, or None when no estimate falls within
    the truth's time span.

    The truth is interpolated at each estimate's time (both files count s since the launch).
    The truth is stamped when it arrives (SIH: 25 Hz), so at speed v the figures include up to
    v / 25 s of sampling offset; the 99th percentile is the figure to set
    ``avoidance.position_error`` from, the maximum what the worst moment was."""
    if len(track.times_s) < 2 or not len(times_s):
        return None
    inside = (times_s >= track.times_s[0]) & (times_s <= track.times_s[-1])
    if not np.any(inside):
        return None
    t = times_s[inside]
    true = np.column_stack([np.interp(t, track.times_s, track.pos_ned_m[:, a]) for a in range(3)])
    off = believed_ned_m[inside] - true
    horizontal = np.hypot(off[:, 0], off[:, 1])
    vertical = np.abs(off[:, 2])
    return {"horizontal_p99": round(float(np.percentile(horizontal, 99)), 3),
            "horizontal_max": round(float(horizontal.max()), 3),
            "vertical_p99": round(float(np.percentile(vertical, 99)), 3),
            "vertical_max": round(float(vertical.max()), 3),
            "samples": int(len(t))}


def estimate_warning(errors: dict[str, dict[str, float | int] | None], position_error_m: float,
                     *, planar: bool, vertical_position_error_m: float | None = None) -> str | None:
    """A warning when a vehicle's estimate was further off the truth (99th percentile) than
    ``avoidance.position_error`` (horizontally) or ``vertical_position_error`` (in height),
    which the guard assumes it never is, or None. The vertical error counts only on 3-D
    missions: on a planar one every obstacle is met on the plane (validate), so an error off it
    only moves a vehicle away from a sphere's centre."""
    bounds = {"horizontal": position_error_m}
    if not planar:
        bounds["vertical"] = (position_error_m if vertical_position_error_m is None
                              else vertical_position_error_m)
    worst: tuple[float, str, str] | None = None
    for vid, e in errors.items():
        if e is None:
            continue
        for axis, bound in bounds.items():
            value = float(e[f"{axis}_p99"])
            if value > bound and (worst is None or value - bound > worst[0] - bounds[worst[2]]):
                worst = (value, vid, axis)
    if worst is None:
        return None
    value, vid, axis = worst
    key = "position_error" if axis == "horizontal" else "vertical_position_error"
    # Centimetres, unless that rounds the excess away (0.753 against 0.75 says "0.753").
    shown = f"{value:.2f}" if round(value, 2) > bounds[axis] else f"{value:.3f}"
    return (f"by the ground truth {vid}'s position estimate was {shown} m off {axis}ly "
            f"(99th percentile; summary truth.estimate_error), more than avoidance.{key} "
            f"{bounds[axis]:g} m, which the obstacle and vehicle guard assume it never is: set "
            f"{key} to at least {math.ceil(value * 10) / 10:g} m (and margin above it, as "
            "validate says) for these vehicles")
