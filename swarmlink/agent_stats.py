"""What one agent counts of its flight, and the exit line it reports it in.

``AgentStats`` holds the counters the agent and its loop keep (phase entries and times, CPU
per phase and per part of the formation work, ticks, late ticks, reactions); ``exit_line``
is ``Agent.summary``: those counters and the agent's outcome as the dict the CLI prints as
one JSON line, which ``run_result`` and ``run_summary`` read back (its keys are their interface).

Rules: no I/O, no logging, no transport. It reads the process's CPU time and peak RSS, and an
agent's public attributes; it never changes the agent.
"""

from __future__ import annotations

import resource
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .agent_machine import Agent

__all__ = ["AgentStats", "exit_line"]


@dataclass
class AgentStats:
    """What one agent counted of its flight, per phase: its exit line's figures."""

    phase_started_s: dict[str, float] = field(default_factory=dict)
    """When the agent first entered each phase [s from its start]."""
    phase_last_started_s: dict[str, float] = field(default_factory=dict)
    """When it last entered each phase: a swarm that rings loses ``converged`` and enters it
    again, and only the last entry is the convergence that held."""
    phase_entries: dict[str, int] = field(default_factory=dict)
    phase_cpu_s: dict[str, float] = field(default_factory=dict)
    phase_cpu_since_s: float = 0.0
    """The process's CPU time (``time.process_time``) when the current phase was entered."""
    ticks: int = 0
    reactions: int = 0
    shed_episodes: int = 0
    """How often the agent began shedding its reactions (``agent_runner.ReactionShedding``)."""
    shed_s: float = 0.0
    """How long it shed them in all [s]."""
    late_ticks: int = 0
    """Ticks whose work ended after the next tick was due (a missed deadline)."""
    worst_tick_ms: float = 0.0
    """The latest any tick's work ended after its scheduled time [ms]."""
    phase_ticks: dict[str, int] = field(default_factory=dict)
    """Ticks due per phase (the phase each began in), ticks never run included."""
    phase_late_ticks: dict[str, int] = field(default_factory=dict)
    """``late_ticks`` per phase, so that formation flight can be told from the rest."""

    formation_part_cpu_s: dict[str, float] = field(default_factory=dict)
    """CPU seconds of the thread that did it, per part of the work in formation flight
    (formation, converged, holding): ``mavlink_in`` (reading the vehicle's telemetry),
    ``law`` (the formation step), ``mavlink_out`` (sending the setpoint) and ``bus_publish``
    (encoding and putting our state on Zenoh). The rest of the process's CPU is Zenoh's own
    threads and the agent's bookkeeping (``bench/bench_swarm.py`` prints both)."""

    def add_part(self, part: str, cpu_s: float) -> None:
        self.formation_part_cpu_s[part] = self.formation_part_cpu_s.get(part, 0.0) + cpu_s

    def count_tick(self, phase: str, late: bool, skipped: int) -> None:
        """One tick run in ``phase`` (late or not), and ``skipped`` never run before it."""
        self.phase_ticks[phase] = self.phase_ticks.get(phase, 0) + 1 + skipped
        self.phase_late_ticks[phase] = self.phase_late_ticks.get(phase, 0) + int(late) + skipped

    def phase_cpu(self, phase: str) -> dict[str, float]:
        """CPU seconds of this process (all threads, Zenoh's included) per phase, so far."""
        cpu = dict(self.phase_cpu_s)
        current = cpu.get(phase, 0.0) + time.process_time() - self.phase_cpu_since_s
        cpu[phase] = round(current, 3)
        return cpu


def exit_line(agent: Agent) -> dict[str, object]:
    """The agent's closing figures (printed as one JSON line by the CLI)."""
    return {
        "vehicle": agent.vehicle_id,
        "final_phase": agent.phase.value,
        "failure": agent.failure,
        "phase_started_s": dict(agent.stats.phase_started_s),
        "phase_last_started_s": dict(agent.stats.phase_last_started_s),
        "phase_entries": dict(agent.stats.phase_entries),
        "started_since_epoch_s": (None if agent.epoch_s is None
                                  else round(agent.started_s - agent.epoch_s, 3)),
        "dropped": dict(agent.bus.dropped),
        "ticks": agent.stats.ticks,
        "late_ticks": agent.stats.late_ticks,
        "phase_ticks": dict(agent.stats.phase_ticks),
        "phase_late_ticks": dict(agent.stats.phase_late_ticks),
        "formation_part_cpu_s": {k: round(v, 4) for k, v in
                                 sorted(agent.stats.formation_part_cpu_s.items())},
        "worst_tick_ms": round(agent.stats.worst_tick_ms, 3),
        "reactions": agent.stats.reactions,
        "reactions_shed": {"episodes": agent.stats.shed_episodes, "s": round(agent.stats.shed_s, 3)},
        "setpoints": agent.link.setpoints_sent,
        "cpu_s": round(time.process_time(), 3),
        "phase_cpu_s": agent.stats.phase_cpu(agent.phase.value),
        "max_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1),
        "exit_code": agent.exit_code,
        "forced_disarm": agent.forced_disarm,
        **agent.view.exit_fields(),
    }
