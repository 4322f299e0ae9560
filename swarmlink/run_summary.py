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

__all__ = ["Account", "FORMATION_FLIGHT", "MonitorGaps", "MonitorView", "TICKS_LATE_HINT_FRACTION",
           "TICKS_LATE_HINT_MS", "agents_account", "formation_time_s", "held_time_s",
           "late_ticks_hint", "tick_account"]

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


FORMATION_FLIGHT = ("formation", "converged", "holding")
"""The phases of formation flight, where the law steers each setpoint (``agent_machine``)."""

TICKS_LATE_HINT_FRACTION = 0.01
"""A failed run whose agents ran more of their ticks late than this says the machine was
short of CPU (issue 15's bar: under 1 % late in formation flight)."""

TICKS_LATE_HINT_MS = 500.0
"""... as does one whose worst tick ended this late [ms]: half of PX4's offboard-loss timeout
(COM_OF_LOSS_T, 1 s), so a setpoint gap near the one that trips the failsafe."""


def tick_account(lines: Mapping[str, Mapping[str, Any]]) -> dict[str, Any] | None:
    """The agents' control ticks, from their exit lines: how many were due, how many ended
    after the next was due or never ran, over the whole flight and in formation flight; the
    vehicle with the largest share of its ticks late (None when none was); and the most any
    tick that ran ended after it was due [ms]. None when no agent left a line."""
    if not lines:
        return None
    ticks = late = formation_ticks = formation_late = 0
    worst_ms, most_late, most_late_share = 0.0, None, 0.0
    for vid, line in lines.items():
        own_ticks, own_late = _count(line.get("ticks")), _count(line.get("late_ticks"))
        ticks += own_ticks
        late += own_late
        if own_ticks and own_late / own_ticks > most_late_share:
            most_late, most_late_share = vid, own_late / own_ticks
        per_phase, late_per_phase = line.get("phase_ticks"), line.get("phase_late_ticks")
        for phase in FORMATION_FLIGHT:
            if isinstance(per_phase, Mapping):
                formation_ticks += _count(per_phase.get(phase))
            if isinstance(late_per_phase, Mapping):
                formation_late += _count(late_per_phase.get(phase))
        worst = line.get("worst_tick_ms")
        if _finite(worst):
            worst_ms = max(worst_ms, float(worst))  # type: ignore[arg-type]
    most = lines[most_late] if most_late is not None else {}
    return {"ticks": ticks, "late": late, "formation_ticks": formation_ticks,
            "formation_late": formation_late, "worst_ms": round(worst_ms, 1),
            "most_late": None if most_late is None else {
                "vehicle": most_late, "ticks": _count(most.get("ticks")),
                "late": _count(most.get("late_ticks"))}}


def late_ticks_hint(ticks: Mapping[str, Any] | None, vehicles: int, rate_hz: float, *,
                    may_share_processes: bool) -> str | None:
    """What to do after a failed run whose agents fell behind their ticks (``tick_account``),
    or None when they kept up: a setpoint stream with gaps is what PX4's offboard-loss failsafe
    answers, and a machine short of CPU is what makes one. ``may_share_processes``: one agent
    process per vehicle, simulated vehicles (sharing is for simulating a large swarm)."""
    if not ticks or not ticks["ticks"]:
        return None
    late = ticks["late"] / ticks["ticks"]
    in_formation = (ticks["formation_late"] / ticks["formation_ticks"]
                    if ticks["formation_ticks"] else 0.0)
    if max(late, in_formation) <= TICKS_LATE_HINT_FRACTION and ticks["worst_ms"] < TICKS_LATE_HINT_MS:
        return None
    most = ticks["most_late"]
    most_text = (f", most on {most['vehicle']}: {most['late']} of {most['ticks']}"
                 if most else "")
    return (f"the agents fell behind their {rate_hz:g} Hz control ticks ({100.0 * late:.1f} % "
            f"late, {100.0 * in_formation:.1f} % in formation flight{most_text}; the slowest "
            f"that ran ended {ticks['worst_ms']:.0f} ms after it was due), as they do on a "
            f"machine short of CPU (or when an agent is paused): fly fewer than {vehicles} "
            "vehicles or close other work"
            + (", or share agent processes (--vehicles-per-process 10)" if may_share_processes
               else ""))


def _count(value: object) -> int:
    return value if isinstance(value, int) and not isinstance(value, bool) and value > 0 else 0


def _finite(x: object) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _floats(value: object, n: int) -> list[float] | None:
    if isinstance(value, list) and len(value) == n and all(_finite(x) for x in value):
        return [float(x) for x in value]
    return None
