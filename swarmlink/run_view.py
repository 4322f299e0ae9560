"""What ``run_mission`` reports while it runs: the live view's figures and the ``RunView``.

Owns ``VehicleStatus`` and ``SwarmStatus`` (what the monitor knows at one tick), ``RunView``
(where progress goes: ``cli.py`` implements it, the only module that prints) and ``_NullView``
(the view of a caller that gave none).

Rules: types only: it must not print, log, compute or import the run's other modules.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

__all__ = ["RunView", "SwarmStatus", "VehicleStatus"]


@dataclass(frozen=True)
class VehicleStatus:
    """One vehicle in the live view."""

    id: str
    phase: str
    """The phase it last reported, ``-`` before its first state."""
    mode: str
    """The autopilot's flight mode from the ground truth (mock or SIH), ``-`` when unknown."""
    pos_ned_m: tuple[float, float, float] | None
    """The position it last reported [m; mission frame NED]."""
    speed_m_s: float | None
    fresh_neighbours: int
    """Graph neighbours whose states the monitor holds fresh."""
    neighbours: int
    degraded: bool
    exit_code: int | None
    """The agent process's exit code once it exited (negative: killed by that signal)."""


@dataclass(frozen=True)
class SwarmStatus:
    """What the monitor knows at one tick, for the live view."""

    elapsed_s: float
    """Since launch [s]."""
    lyapunov: float | None
    """The swarm's V (sum of every latest ``v_share``); None until every agent reported."""
    vehicles: tuple[VehicleStatus, ...]


class RunView(Protocol):
    """Where ``run_mission`` reports progress; ``cli.py`` implements it (it alone prints)."""

    def status(self, status: SwarmStatus) -> None:
        """Called at every monitor tick."""

    def event(self, text: str) -> None:
        """A transition worth a line: a process started or exited, a stop and its reason."""


class _NullView:
    def status(self, status: SwarmStatus) -> None:
        pass

    def event(self, text: str) -> None:
        pass
