"""The law's constants for a mission, shared by the simulator and the agents.

Owns the map from a mission's settings to ``LawParams`` and to how far another vehicle's
sphere can reach, so that ``sim.py`` and the agents (``agent_machine.py``) fly the same constants.

Rules: pure, no I/O. The mission is read by attribute only; ``swarmlink.mission`` is imported
for typing alone, because at run time ``control/`` imports nothing from the rest of the package.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .law import LawParams, approach_reach_m

if TYPE_CHECKING:
    from ..mission import Mission

__all__ = ["agent_reach_m", "law_params"]


def law_params(mission: Mission) -> LawParams:
    """The law's constants for a mission."""
    c = mission.control
    a = mission.avoidance
    return LawParams(
        max_speed_m_s=c.max_speed_m_s,
        trigger_distance_m=a.trigger_distance_m,
        blend_rate_per_s=a.blend_rate_per_s,
        unicycle=c.kinematics == "unicycle",
        max_yaw_rate_rad_s=c.max_yaw_rate_rad_s,
        plane_down_m=mission.plane_down_m(),
        response_time_s=a.response_time_s,
        position_error_m=a.position_error_m,
        vertical_position_error_m=a.vertical_error_m,
        period_s=1.0 / c.rate_hz,
    )


def agent_reach_m(mission: Mission, params: LawParams) -> float:
    """How near another vehicle must be for its sphere to matter (0 without agent avoidance):
    within the trigger distance of its inflated sphere, or the approach cap's reach of its
    true one."""
    av = mission.avoidance
    if av.agent_radius_m <= 0:
        return 0.0
    return max(av.trigger_distance_m + av.agent_radius_m + av.margin_m,
               av.agent_radius_m + approach_reach_m(params, moving=True))
