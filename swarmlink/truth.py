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

__all__ = ["TruthTrack", "read_truth", "truth_breach", "truth_safety"]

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
