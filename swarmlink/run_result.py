"""The outcome of a run: ``RunResult``, and the summary it carries, with the run's verdict.

Owns ``RunResult`` and ``_result``, which assembles the summary (the JSON contract of
``swarmlink run --json``; what each key measures is in ``launcher.py``'s docstring) from each
agent's exit line (``_agent_exit_line``, also what tells the monitor that an agent died without
a word), the monitor's record (``run_metrics``), the truth file and the flight logs, and gives
the verdict (``ok``) and the failure. The figures from the agents' accounts are
``run_summary.py``'s, the true safety figures ``truth.py``'s: used here, not repeated.

Rules: it reads the run folder and never writes; it must not print (``cli.py`` alone prints),
start or stop a process, or use the bus beyond reading its drop counters.
"""

from __future__ import annotations

import json
import math
import signal
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .flight_log import read_positions
from .mission import Mission
from .processes import ChildProcess
from .run_metrics import _Metrics, _Stop
from .run_options import RunOptions, vehicle_endpoints
from .run_summary import MonitorView, agents_account, formation_time_s, held_time_s, tick_account
from .sim import Trajectory
from .transport.zenoh_bus import PeerBus
from .truth import estimate_error, estimate_warning, read_truth, truth_breach, truth_safety

__all__ = ["RunResult"]


@dataclass
class RunResult:
    """The outcome of a run; ``summary`` is the JSON contract of ``swarmlink run --json``."""

    summary: dict[str, object]
    ok: bool
    """Converged, and every agent landed and exited 0."""
    failure: str | None
    """Why the run failed or was stopped (None when it did not)."""
    run_dir: Path
    trajectory: Trajectory | None
    landed: bool
    agent_failures: dict[str, str] = field(default_factory=dict)
    """Per agent, the ``failure`` text of its exit line, when it gave one."""


def _agent_exit_line(path: Path | None, vehicle_id: str) -> dict[str, Any] | None:
    """The agent's JSON exit line for ``vehicle_id`` (the last JSON object on its process's
    stdout naming that ``vehicle``), if it printed one."""
    if path is None:
        return None
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return None
    for line in reversed(lines):
        try:
            value = json.loads(line)
        except ValueError:
            continue
        if isinstance(value, dict) and value.get("vehicle") == vehicle_id:
            return value
    return None


def _result(mission: Mission, metrics: _Metrics, agents: dict[str, ChildProcess],
            seen_phases: dict[str, dict[str, float]], bus: PeerBus, stop: _Stop,
            run_dir: Path, options: RunOptions, truth: Path,
            restarted: Counter[str], monitor_gaps_s: float) -> RunResult:
    ids = mission.ids
    sysids = [s for _, s in vehicle_endpoints(mission, options)]
    tracks = read_truth(truth) if options.vehicle_kind != "external" else None
    phases: dict[str, float] = {}
    dropped: dict[str, int] = dict(bus.dropped)
    vehicles: dict[str, dict[str, object]] = {}
    all_converged = True
    landed = True
    failures: dict[str, str] = {}
    agents_in = Counter(id(c) for c in agents.values())
    lines: dict[str, dict[str, Any]] = {}
    entered_by_vehicle: dict[str, dict[str, float]] = {}
    last_entered_by_vehicle: dict[str, dict[str, float]] = {}
    converged_entries = 0
    for vid in ids:
        child = agents[vid]
        line = _agent_exit_line(child.out_path, vid)
        if line is not None:
            lines[vid] = line
        entered: dict[str, float] = dict(seen_phases[vid])
        final_phase = "unknown"
        if line is not None:
            started = line.get("phase_started_s")
            # The agent's phase times count from its own start, which comes after its imports
            # and set-up (0.5-1.5 s after the launcher spawned it): put them on the run's clock
            # by the start it reports on it, as the truth and the flight logs are.
            base = line.get("started_since_epoch_s")
            base_s = float(base) if isinstance(base, (int, float)) and not isinstance(base, bool) \
                and math.isfinite(base) else child.started_s
            if isinstance(started, dict):
                entered = {str(p): base_s + float(s) for p, s in started.items()
                           if isinstance(s, (int, float))}
            last_started = line.get("phase_last_started_s")
            if isinstance(last_started, dict):
                last_entered_by_vehicle[vid] = {str(p): base_s + float(s)
                                                for p, s in last_started.items()
                                                if isinstance(s, (int, float))}
            entries = (line.get("phase_entries") or {}).get("converged")
            if isinstance(entries, int) and not isinstance(entries, bool):
                converged_entries = max(converged_entries, entries)
            for reason, count in (line.get("dropped") or {}).items():
                if isinstance(count, int):
                    dropped[str(reason)] = dropped.get(str(reason), 0) + count
            final_phase = str(line.get("final_phase", final_phase))
            if line.get("failure"):
                failures[vid] = str(line["failure"])
        elif seen_phases[vid]:
            final_phase = max(seen_phases[vid].items(), key=lambda kv: kv[1])[0]
        entered_by_vehicle[vid] = entered
        for phase, t_s in entered.items():
            phases[phase] = max(phases.get(phase, -math.inf), round(t_s, 3))
        code = child.exit_code if child.exit_code is not None else -1
        if line is not None and agents_in[id(child)] > 1 and child.exit_code is not None \
                and isinstance(line.get("exit_code"), int):
            code = int(line["exit_code"])  # the process's code is the worst of its vehicles'
        elif (line is not None and child.interrupted and code == -signal.SIGINT
                and isinstance(line.get("exit_code"), int)):
            # Our SIGINT reached an agent that had already finished and printed its verdict
            # (it was exiting on its own when the stop began): its own exit code is the truth.
            code = int(line["exit_code"])
        # What the truth last said of the vehicle (None: nothing sees it, or no truth of it).
        track = tracks.get(sysids[mission.index_of(vid)]) if tracks is not None else None
        # Disarmed, and down: PX4's land detector says so, or (after a forced disarm, which it
        # may never follow) the vehicle is truly within 0.5 m of where it booted.
        down = (not bool(track.armed[-1]) and (bool(track.landed[-1]) or abs(
            float(track.pos_ned_m[-1, 2] - track.pos_ned_m[0, 2])) < 0.5)
                ) if track is not None else None
        vehicles[vid] = {"exit_code": code, "final_phase": final_phase,
                         "restarts": restarted[vid], "landed_disarmed": down,
                         "forced_disarm": bool(line is not None and line.get("forced_disarm"))}
        all_converged = all_converged and "converged" in entered
        landed = landed and code == 0 and final_phase == "landed" and down is not False

    # The agents' own accounts first (their phase times, positions and the least clearance and
    # separation each saw); the monitor's view only where an agent left none (it was killed).
    converged = all_converged if lines else metrics.converged_at_s is not None or all_converged
    own = agents_account(mission.ids, lines, MonitorView(
        metrics.final_pos, metrics.final_v, metrics.last_v, metrics.clearance, metrics.min_pair,
        metrics.max_speed))
    held = held_time_s(entered_by_vehicle, last_entered_by_vehicle) if converged else None
    summary: dict[str, object] = {
        "converged": converged,
        "time_s": round(formation_time_s(entered_by_vehicle, metrics.formation_last_s), 6),
        "held_time_s": (None if held is None else round(held, 6)),
        "converged_entries": converged_entries,
        "final_V": own.final_v,
        "final_error_m": (None if own.final_v is None
                          else round(mission.formation_error_m(own.final_v), 6)),
        "max_speed": own.max_speed_m_s,
        "min_obstacle_clearance": own.clearance_m,
        "min_inter_agent_distance": own.separation_m,
        "final_positions": own.final_positions,
        "monitor_gaps_s": round(monitor_gaps_s, 1),
        "ticks": tick_account(lines),
        "no_exit_line": [vid for vid in ids if vid not in lines],
        "phases": dict(sorted(phases.items(), key=lambda kv: kv[1])),
        "dropped": dropped,
        "vehicles": vehicles,
        "truth": (truth_safety(tracks, sysids, metrics.centers, metrics.radii)
                  if tracks is not None else None),
    }
    if isinstance(summary["truth"], dict):
        # What the agents steered on against where the vehicles were: the guard's margin holds
        # only while the estimates err by less than avoidance.position_error.
        errors = {vid: estimate_error(tracks[sysids[mission.index_of(vid)]],
                                      *read_positions(run_dir / f"flight-{vid}.csv"))
                  if sysids[mission.index_of(vid)] in tracks else None for vid in ids}
        summary["truth"]["estimate_error"] = errors
        guarded = bool(mission.obstacles) or mission.avoidance.agent_radius_m > 0
        summary["truth"]["estimate_warning"] = estimate_warning(
            errors, mission.avoidance.position_error_m, planar=mission.spheres_met_level(),
            vertical_position_error_m=mission.avoidance.vertical_position_error_m
        ) if guarded else None
    breach = truth_breach(summary["truth"], mission.avoidance.agent_radius_m)
    ok = converged and landed and not stop.failed and breach is None
    # The run's verdict, as its exit code gives it: "converged" alone may be true on a run that
    # failed later (a vehicle that did not land, or one the truth saw inside a sphere).
    summary["ok"] = ok
    failure = stop.reason
    if failure is None and not ok:
        failure = breach or ("the swarm did not converge" if not converged
                             else "not every agent landed and exited 0")
    return RunResult(summary=summary, ok=ok, failure=failure, run_dir=run_dir,
                     trajectory=metrics.trajectory if options.record else None, landed=landed,
                     agent_failures=failures)
