"""The run summary's figures from the agents' own accounts, and how blind the monitor was.

The launcher's monitor hears the swarm over the bus like any agent; cut off, it sees nothing,
and a summary built on its view alone once said "converged" with the start positions as the
final ones. So the summary takes each agent's exit line (``agent_view.py``): its phase times,
its final position and share of V, the least clearance and separation it saw. The monitor's
view fills in only for an agent that left no line (it was killed), and ``monitor_gaps_s``
says how long the monitor itself could not see every vehicle. All of these are what the
vehicles reported; the truth file's figures (``truth.py``) are the safety claims.

Rules: no I/O, no clock.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from .transport.zenoh_bus import PeerBus, ReceivedState

__all__ = ["Account", "MonitorGaps", "MonitorView", "agents_account", "formation_time_s",
           "held_time_s"]

_ENDED = ("landed", "aborted")
_ENDED_FLIGHT = ("landing", "aborted")


class MonitorGaps:
    """How long the monitor lacked a fresh state of a vehicle whose agent was running and had
    not landed, counted from when it first heard every vehicle [s]."""

    def __init__(self, ids: Sequence[str], stale_after_s: float) -> None:
        self._ids = tuple(ids)
        self._stale_after_s = stale_after_s
        self._last_s: float | None = None
        self._all_heard = False
        self.total_s = 0.0

    def sample(self, now_s: float, snap: Mapping[str, ReceivedState], mono_s: float,
               bus: PeerBus, running: Mapping[str, bool]) -> None:
        """One monitor tick: ``snap`` its states, ``running`` whose agent process is alive."""
        dt_s = 0.0 if self._last_s is None else now_s - self._last_s
        self._last_s = now_s
        self._all_heard = self._all_heard or len(snap) == len(self._ids)
        if not self._all_heard:
            return
        if any(running[vid] and snap[vid].state.phase not in _ENDED
               and not bus.is_fresh(vid, mono_s, self._stale_after_s) for vid in self._ids):
            self.total_s += dt_s


@dataclass(frozen=True)
class MonitorView:
    """What the monitor itself saw (None / inf / nan where it saw nothing)."""

    final_pos_ned_m: npt.NDArray[np.float64] | None
    """(n, 3) at its last sample with every vehicle in formation flight."""
    final_v: float
    last_v: float
    clearance_m: float | None
    min_pair_m: float
    max_speed_m_s: float = 0.0
    """Over its samples with every vehicle in formation flight."""


@dataclass(frozen=True)
class Account:
    final_v: float | None
    final_positions: dict[str, list[float]]
    clearance_m: float | None
    separation_m: float | None
    max_speed_m_s: float


def agents_account(ids: Sequence[str], lines: Mapping[str, Mapping[str, Any]],
                   monitor: MonitorView) -> Account:
    """The summary's final V, final positions, least clearance and least separation.

    Final V is the sum of the agents' last shares in formation flight when every agent gave
    one, else the monitor's. Positions are each agent's own, the monitor's for an agent
    without a line. The least clearance and separation are the least any agent or the monitor
    saw, the highest speed in formation flight the highest any of them saw.
    """
    final_positions: dict[str, list[float]] = {}
    for i, vid in enumerate(ids):
        pos = _floats(lines.get(vid, {}).get("final_pos_ned_m"), 3)
        if pos is None and monitor.final_pos_ned_m is not None:
            pos = [float(x) for x in monitor.final_pos_ned_m[i]]
        if pos is not None:
            final_positions[vid] = pos
    shares = [lines.get(vid, {}).get("final_V_share") for vid in ids]
    final_v: float | None
    if all(_finite(x) for x in shares):
        final_v = math.fsum(float(x) for x in shares if isinstance(x, (int, float)))
    else:
        final_v = next((v for v in (monitor.final_v, monitor.last_v) if math.isfinite(v)), None)

    def least(field: str, seen_by_monitor: float | None) -> float | None:
        seen = [float(line[field]) for line in lines.values() if _finite(line.get(field))]
        if _finite(seen_by_monitor):
            seen.append(float(seen_by_monitor))  # type: ignore[arg-type]
        return min(seen) if seen else None

    speeds = [float(line["max_speed_m_s"]) for line in lines.values()
              if _finite(line.get("max_speed_m_s"))]
    return Account(final_v, final_positions,
                   least("min_obstacle_clearance_m", monitor.clearance_m),
                   least("min_separation_m", monitor.min_pair_m),
                   max([monitor.max_speed_m_s, *speeds]))


def formation_time_s(entered: Mapping[str, Mapping[str, float]],
                     monitor_formation_last_s: float | None) -> float:
    """From the formation's start to the swarm's convergence, by the agents' own phase times.

    ``entered``: per vehicle, the run-clock time it first entered each phase. The start is the
    first vehicle's entry into formation (the barrier releases them together; an agent
    restarted later enters again, later); the end is the last vehicle's first convergence
    when every vehicle converged, else the first landing or abort, else the monitor's last
    formation sample."""
    starts = [e["formation"] for e in entered.values() if "formation" in e]
    if not starts:
        return 0.0
    start = min(starts)
    if entered and all("converged" in e for e in entered.values()):
        return max(max(e["converged"] for e in entered.values()) - start, 0.0)
    ends = [e[p] for e in entered.values() for p in _ENDED_FLIGHT if p in e]
    if ends:
        return max(min(ends) - start, 0.0)
    if monitor_formation_last_s is None:
        return 0.0
    return max(monitor_formation_last_s - start, 0.0)


def held_time_s(entered: Mapping[str, Mapping[str, float]],
                last_entered: Mapping[str, Mapping[str, float]]) -> float | None:
    """From the formation's start to the convergence that held: the last vehicle's *last* entry
    into ``converged`` (``last_entered``, same clock as ``entered``), or None unless every
    vehicle converged. It equals ``formation_time_s`` when no vehicle lost the hold's band and
    converged again; a ringing swarm's first convergence comes earlier than the one it lands on.
    A vehicle with no last entry on record counts by its first."""
    starts = [e["formation"] for e in entered.values() if "formation" in e]
    if not starts or not entered or not all("converged" in e for e in entered.values()):
        return None
    ends = [max(e["converged"], last_entered.get(vid, {}).get("converged", e["converged"]))
            for vid, e in entered.items()]
    return max(max(ends) - min(starts), 0.0)


def _finite(x: object) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _floats(value: object, n: int) -> list[float] | None:
    if isinstance(value, list) and len(value) == n and all(_finite(x) for x in value):
        return [float(x) for x in value]
    return None
