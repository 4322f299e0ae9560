"""What a flown mission leaves behind: the CSV trace and the PNG plot.

Owns the trace format (``t,id,north,east,down,v_north,v_east,v_down,V``, one row per vehicle per
tick) and the figure in the spirit of the paper's Figs. 3 and 5: top view of the trajectories with
the obstacles and the target formation, V(t) on a log scale, and every vehicle's speed(t).

Rules: writes only the files it is given; never prints. Both ``swarmlink sim`` and
``swarmlink run`` call it with a ``Trajectory``.
"""

from __future__ import annotations

import csv
import os
from typing import IO

import numpy as np
import numpy.typing as npt

from .mission import Mission
from .sim import Trajectory

__all__ = ["TRACE_COLUMNS", "write_trace", "write_plot", "aligned_targets"]

TRACE_COLUMNS = ("t", "id", "north", "east", "down", "v_north", "v_east", "v_down", "V")

FloatArray = npt.NDArray[np.float64]


def write_trace(stream: IO[str], trajectory: Trajectory) -> int:
    """Write the trace CSV to an open text stream; returns the number of data rows."""
    writer = csv.writer(stream, lineterminator="\n")
    writer.writerow(TRACE_COLUMNS)
    rows = 0
    for t, pos, vel, lyap in zip(
        trajectory.times_s, trajectory.pos_ned_m, trajectory.vel_ned_m_s, trajectory.lyapunov
    ):
        t_text = f"{t:.3f}"
        v_text = f"{lyap:.6g}"
        for i, vid in enumerate(trajectory.ids):
            p, v = pos[i], vel[i]
            writer.writerow(
                (
                    t_text, vid,
                    f"{p[0]:.4f}", f"{p[1]:.4f}", f"{p[2]:.4f}",
                    f"{v[0]:.4f}", f"{v[1]:.4f}", f"{v[2]:.4f}",
                    v_text,
                )
            )
            rows += 1
    return rows


def aligned_targets(mission: Mission, final_pos: FloatArray) -> FloatArray | None:
    """The target formation placed where the swarm ended, for drawing (None for consensus).

    Every task here is blind to translation, and the distance task also to rotation and
    reflection: the targets are moved onto the final centroid, and for distance tasks turned
    (and mirrored, if that fits better) onto the final positions by orthogonal Procrustes, in
    the horizontal plane for planar missions.
    """
    if mission.control.task == "consensus":
        return None
    targets = mission.targets_ned_m()
    t0 = targets - targets.mean(axis=0)
    centroid = final_pos.mean(axis=0)
    if mission.control.task == "distance":
        dim = 2 if mission.planar else 3
        a = t0[:, :dim]
        b = (final_pos - centroid)[:, :dim]
        u, _, vt = np.linalg.svd(a.T @ b)
        t0 = t0.copy()
        t0[:, :dim] = a @ (u @ vt)
    placed: FloatArray = t0 + centroid
    return placed


def write_plot(path: str | os.PathLike[str], mission: Mission, trajectory: Trajectory, title: str) -> None:
    """Draw the top view, V(t) and speed(t) into a PNG at ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    times = np.asarray(trajectory.times_s)
    pos = np.stack(trajectory.pos_ned_m)  # (T, n, 3)
    vel = np.stack(trajectory.vel_ned_m_s)
    lyap = np.asarray(trajectory.lyapunov)
    n = pos.shape[1]

    fig = plt.figure(figsize=(12, 6.5), dpi=100)
    grid = fig.add_gridspec(2, 2, width_ratios=(1.25, 1.0))
    top = fig.add_subplot(grid[:, 0])
    ax_v = fig.add_subplot(grid[0, 1])
    ax_s = fig.add_subplot(grid[1, 1])

    show_labels = n <= 12
    colors = plt.get_cmap("tab10" if n <= 10 else "viridis")
    for i in range(n):
        color = colors(i % 10) if n <= 10 else colors(i / max(n - 1, 1))
        # Top view: east to the right, north up, as on a map.
        top.plot(pos[:, i, 1], pos[:, i, 0], "-", lw=1.2 if n <= 50 else 0.5, color=color,
                 label=trajectory.ids[i] if show_labels else None)
        top.plot(pos[0, i, 1], pos[0, i, 0], "o", ms=5 if n <= 50 else 2, mfc="none", color=color)
        top.plot(pos[-1, i, 1], pos[-1, i, 0], "o", ms=5 if n <= 50 else 2, color=color)
    for obstacle in mission.obstacles:
        c = obstacle.center_ned_m
        top.add_patch(Circle((c[1], c[0]), obstacle.radius_m, color="0.35", alpha=0.6))
        top.add_patch(Circle((c[1], c[0]), obstacle.radius_m + mission.avoidance.margin_m,
                             fill=False, ls="--", color="0.35"))
    target = aligned_targets(mission, pos[-1])
    if target is not None:
        top.plot(target[:, 1], target[:, 0], "x", color="k", ms=8 if n <= 50 else 3,
                 label="target formation")
        edges = mission.edge_array()
        if len(edges) <= 200:
            for i, j in edges.tolist():
                top.plot([target[i, 1], target[j, 1]], [target[i, 0], target[j, 0]],
                         ":", color="k", lw=0.6)
    top.set_xlabel("east [m]")
    top.set_ylabel("north [m]")
    top.set_aspect("equal", adjustable="datalim")
    top.grid(True, alpha=0.3)
    top.set_title("trajectories (top view)")
    if show_labels or target is not None:
        top.legend(loc="best", fontsize=8)

    ax_v.semilogy(times, np.maximum(lyap, 1e-12), color="C3")
    ax_v.axhline(mission.convergence.tolerance, ls="--", color="0.5", lw=0.8, label="tolerance")
    ax_v.set_ylabel("V")
    ax_v.grid(True, which="both", alpha=0.3)
    ax_v.legend(loc="best", fontsize=8)
    ax_v.set_title("Lyapunov function")

    speed = np.linalg.norm(vel, axis=2)
    if n <= 50:
        for i in range(n):
            ax_s.plot(times, speed[:, i], lw=1.0, label=trajectory.ids[i] if show_labels else None)
    else:
        ax_s.plot(times, speed.max(axis=1), lw=1.0, label="max")
        ax_s.plot(times, np.median(speed, axis=1), lw=1.0, label="median")
    ax_s.axhline(mission.control.max_speed_m_s, ls="--", color="0.5", lw=0.8, label="max_speed")
    ax_s.set_xlabel("t [s]")
    ax_s.set_ylabel("speed [m/s]")
    ax_s.grid(True, alpha=0.3)
    ax_s.legend(loc="best", fontsize=8)
    ax_s.set_title("speed")

    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(os.fspath(path), format="png")
    plt.close(fig)
