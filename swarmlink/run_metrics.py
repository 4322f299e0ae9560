"""What the monitor keeps of a run for its result: the figures of the sampled states and the stop.

Owns ``_Metrics`` (accumulated at every monitor tick from the states the agents reported:
the trajectory when recorded, the least obstacle clearance and separation, and over formation
flight only the final V and positions, the top speed and when V first fell below the
tolerance) and ``_Stop`` (why and since when the run is stopping, and whether that is a
failure). ``run_monitor`` fills them in, ``run_result`` makes the summary of them.

Rules: no I/O, no clock, no logging; the figures are the reported ones, never ground truth
(``truth.py``). It must not import the run's other modules.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt

from .sim import Trajectory

__all__ = ["FORMATION_PHASES"]


FORMATION_PHASES: Final = frozenset({"formation", "converged"})

FloatArray = npt.NDArray[np.float64]


@dataclass
class _Metrics:
    """What the monitor accumulates from the reported states."""

    n: int
    tolerance: float
    record: bool
    trajectory: Trajectory
    centers: FloatArray
    radii: FloatArray
    formation_start_s: float | None = None
    formation_last_s: float | None = None
    converged_at_s: float | None = None
    final_v: float = math.inf
    last_v: float = math.inf
    """The latest V sampled in any phase (the summary's fallback when formation never began)."""
    final_pos: FloatArray | None = None
    max_speed: float = 0.0
    clearance: float | None = None
    min_pair: float = math.inf

    def sample(self, t_s: float, pos: FloatArray, vel: FloatArray, lyap: float,
               phases: Sequence[str]) -> None:
        self.last_v = lyap
        if self.record:
            self.trajectory.times_s.append(t_s)
            self.trajectory.pos_ned_m.append(pos)
            self.trajectory.vel_ned_m_s.append(vel)
            self.trajectory.lyapunov.append(lyap)
        if len(self.radii):
            d = np.linalg.norm(pos[:, None, :] - self.centers[None, :, :], axis=2) - self.radii
            self.clearance = min(self.clearance if self.clearance is not None else math.inf,
                                 float(d.min()))
        if self.n > 1:
            d = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=2)
            d[np.arange(self.n), np.arange(self.n)] = np.inf
            self.min_pair = min(self.min_pair, float(d.min()))
        if all(p in FORMATION_PHASES for p in phases):
            if self.formation_start_s is None:
                self.formation_start_s = t_s
            self.formation_last_s = t_s
            self.final_v = lyap
            self.final_pos = pos
            self.max_speed = max(self.max_speed, float(np.linalg.norm(vel, axis=1).max()))
            if self.converged_at_s is None and lyap < self.tolerance:
                self.converged_at_s = t_s


@dataclass
class _Stop:
    """Why and since when the run is stopping."""

    reason: str | None = None
    since_s: float | None = None
    failed: bool = False
    signals: int = 0
