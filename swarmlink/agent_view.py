"""What one agent saw of its flight, for its exit line: the figures the run's summary is built on.

The launcher's monitor hears the swarm over the same bus as the agents, and sees nothing while
it is cut off: a summary built only from its view once called a run converged with the start
positions as its final ones. So each agent keeps its own account, from its own vehicle's
positions (as the vehicle reports them) and the states it heard, and prints it on exit
(``Agent.summary``); ``run_result._result`` combines them. Ground truth (the mock's truth file,
SIH's state) is read separately: these are the agents' beliefs, never safety claims.

Rules: pure numpy, no I/O, no clock.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

__all__ = ["AgentView"]

FloatArray = npt.NDArray[np.float64]


class AgentView:
    """The least clearance and separation an agent saw, and where the formation left it.

    Args:
        obstacle_centers_ned_m: (k, 3) the mission's obstacles [m; NED].
        obstacle_radii_m: (k,) their true radii [m] (clearance is to the true surface).
    """

    def __init__(self, obstacle_centers_ned_m: npt.ArrayLike, obstacle_radii_m: npt.ArrayLike) -> None:
        self._centers = np.asarray(obstacle_centers_ned_m, dtype=np.float64).reshape(-1, 3)
        self._radii = np.asarray(obstacle_radii_m, dtype=np.float64).reshape(-1)
        self.min_obstacle_clearance_m = math.inf
        """Least distance from our reported position to an obstacle's true surface [m]."""
        self.min_separation_m = math.inf
        """Least distance from our reported position to another vehicle's last state [m]."""
        self.closest_vehicle: str | None = None
        """Whom ``min_separation_m`` was measured to."""
        self.formation_pos_ned_m: FloatArray | None = None
        """Our position at the last step of formation flight (formation, converged, holding)."""
        self.formation_v_share: float | None = None
        """Our share of V at that step."""
        self.formation_max_speed_m_s: float | None = None
        """The highest speed our vehicle reported in formation flight [m/s]."""

    def own_position(self, pos_ned_m: FloatArray) -> None:
        """A reported position of our vehicle (any phase: take-off and landing count too)."""
        if len(self._radii):
            gap = np.sqrt(np.einsum("ij,ij->i", self._centers - pos_ned_m,
                                    self._centers - pos_ned_m)) - self._radii
            self.min_obstacle_clearance_m = min(self.min_obstacle_clearance_m, float(gap.min()))

    def others(self, pos_ned_m: FloatArray, ids: tuple[str, ...], others_ned_m: FloatArray) -> None:
        """Our position and the last known positions (k, 3) of the vehicles ``ids``."""
        if not ids:
            return
        offset = others_ned_m - pos_ned_m
        dist = np.sqrt(np.einsum("ij,ij->i", offset, offset))
        k = int(np.argmin(dist))
        if dist[k] < self.min_separation_m:
            self.min_separation_m = float(dist[k])
            self.closest_vehicle = ids[k]

    def formation_step(self, pos_ned_m: FloatArray, v_share: float, vel_ned_m_s: FloatArray) -> None:
        """Where we were, our share of V and how fast we moved, at a step of formation flight."""
        self.formation_pos_ned_m = np.array(pos_ned_m, dtype=np.float64)
        self.formation_v_share = float(v_share)
        speed = math.sqrt(float(np.dot(vel_ned_m_s, vel_ned_m_s)))
        if self.formation_max_speed_m_s is None or speed > self.formation_max_speed_m_s:
            self.formation_max_speed_m_s = speed

    def exit_fields(self) -> dict[str, object]:
        """The exit line's fields (None where nothing was seen: no obstacles, nobody heard)."""
        pos = self.formation_pos_ned_m
        return {
            "final_pos_ned_m": None if pos is None else [round(float(x), 4) for x in pos],
            "final_V_share": self.formation_v_share,
            "max_speed_m_s": (None if self.formation_max_speed_m_s is None
                              else round(self.formation_max_speed_m_s, 4)),
            "min_obstacle_clearance_m": _finite_or_none(self.min_obstacle_clearance_m),
            "min_separation_m": _finite_or_none(self.min_separation_m),
            "closest_vehicle": self.closest_vehicle,
        }


def _finite_or_none(x: float) -> float | None:
    return round(x, 4) if math.isfinite(x) else None
