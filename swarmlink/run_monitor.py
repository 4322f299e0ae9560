"""The monitor of a run: it watches the swarm over Zenoh until the run is over, and stops it.

Owns ``_monitor``: at ``MONITOR_RATE_HZ`` it samples every agent's latest state from its own
bus session (into ``run_metrics._Metrics``, the live ``SwarmStatus`` and
``run_summary.MonitorGaps``), follows the flight modes in the truth file (``_TruthTail``, for
display only), has an agent that died without a word started again (``_AgentSupervisor``),
and decides when the run stops and why: an agent that failed, or died once too often; a
vehicle process that exited; every agent landed but still running; Ctrl-C or SIGTERM
(``_SignalFlag``: a second one kills at once) or ``should_stop``; the overall timeout
(``_overall_timeout_s``), unless a converged swarm holds. A stop asks every agent to land
(SIGINT) and gives them the highest vehicle's landing (``_stop_grace_s``); then every child is
stopped and what the monitor gathered goes to ``run_result._result``.

Rules: it must not print (the ``RunView`` gets statuses and events; ``cli.py`` alone prints;
a restart is also logged, on the ``swarmlink.launcher`` logger as before the split), boot a
vehicle, fly anything or speak MAVLink.
"""

from __future__ import annotations

import json
import logging
import math
import signal
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from types import FrameType
from typing import Any, Final

import numpy as np

from .clock import MonotonicClock, RateLoop
from .mission import Mission
from .phases import landing_allowance_s
from .processes import ChildProcess, ProcessRegistry
from .run_metrics import _Metrics, _Stop
from .run_options import RunOptions, vehicle_endpoints
from .run_result import RunResult, _agent_exit_line, _result
from .run_startup import _AgentSupervisor, _stop_all
from .run_summary import MonitorGaps
from .run_view import RunView, SwarmStatus, VehicleStatus
from .sim import Trajectory
from .transport.zenoh_bus import PeerBus

__all__ = ["MONITOR_RATE_HZ", "TRUTH_SETTLE_S"]

log = logging.getLogger("swarmlink.launcher")  # its name before the split: log lines unchanged


MONITOR_RATE_HZ: Final = 10.0
"""How often the monitor samples the swarm (live view, trace, metrics)."""

TRUTH_SETTLE_S: Final = 2.5
"""At the end of a run, how long the truth may take to show the vehicles disarmed [s]."""
_LANDED_EXIT_S: Final = 20.0  # every agent reports landed: the processes should be gone by then


class _TruthTail:
    """Reads new lines of the mock's truth file: the latest mode per sysid (for display only)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.offset = 0
        self.pending = b""
        self.modes: dict[int, str] = {}

    def update(self) -> None:
        try:
            with open(self.path, "rb") as f:
                f.seek(self.offset)
                data = f.read()
        except OSError:
            return
        self.offset += len(data)
        lines = (self.pending + data).split(b"\n")
        self.pending = lines.pop()
        for line in lines[-400:]:
            try:
                entry = json.loads(line)
                mode = entry["mode"]
                if not entry.get("armed", True):
                    mode += " disarmed"
                self.modes[int(entry["sysid"])] = str(mode)
            except (ValueError, KeyError, TypeError):
                continue


def _neighbour_lists(mission: Mission) -> list[list[int]]:
    nbrs: list[list[int]] = [[] for _ in mission.vehicles]
    for i, j in mission.edges:
        nbrs[i].append(j)
        nbrs[j].append(i)
    return nbrs


def _overall_timeout_s(mission: Mission, options: RunOptions) -> float:
    return (options.startup_allowance_s + mission.convergence.timeout_s
            + mission.convergence.hold_s + options.landing_allowance_s)


def _landing_s(mission: Mission) -> float:
    """What the highest vehicle's landing may take (``phases.landing_allowance_s``), plus 10 s."""
    heights = [-v.start_ned_m[2] for v in mission.vehicles] + [
        -v.target_ned_m[2] for v in mission.vehicles if v.target_ned_m is not None]
    return landing_allowance_s(max(heights)) + 10.0


def _stop_grace_s(mission: Mission, options: RunOptions) -> float:
    """How long agents get to land after a stop: enough for the highest one's descent."""
    return max(options.stop_grace_s, _landing_s(mission))


class _SignalFlag:
    """SIGINT / SIGTERM set a flag instead of raising (main thread only); restored on exit."""

    def __init__(self) -> None:
        self.count = 0
        self.previous: dict[int, Any] = {}

    def __enter__(self) -> _SignalFlag:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self.previous[sig] = signal.signal(sig, self._on_signal)
        return self

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        self.count += 1

    def __exit__(self, *exc_info: object) -> None:
        for sig, handler in self.previous.items():
            signal.signal(sig, handler)


def _monitor(mission: Mission, options: RunOptions, view: RunView, bus: PeerBus,
             processes: ProcessRegistry, agents: dict[str, ChildProcess],
             vehicle_procs: Sequence[ChildProcess],
             truth: Path, signals: _SignalFlag, should_stop: Callable[[], bool] | None,
             t0: float, run_dir: Path, supervisor: _AgentSupervisor) -> RunResult:
    clock = MonotonicClock()
    ids = mission.ids
    n = len(ids)
    index = {vid: i for i, vid in enumerate(ids)}
    nbrs = _neighbour_lists(mission)
    stale_after_s = mission.network.stale_after_s
    metrics = _Metrics(
        n=n, tolerance=mission.convergence.tolerance, record=options.record,
        trajectory=Trajectory(ids),
        centers=np.array([o.center_ned_m for o in mission.obstacles],
                         dtype=np.float64).reshape(-1, 3),
        radii=np.array([o.radius_m for o in mission.obstacles], dtype=np.float64),
    )
    seen_phases: dict[str, dict[str, float]] = {vid: {} for vid in ids}
    tail = _TruthTail(truth) if vehicle_procs else None
    sysid_of = {vid: sysid for vid, (_, sysid) in zip(ids, vehicle_endpoints(mission, options))}
    deadline_s = _overall_timeout_s(mission, options)
    stop = _Stop()
    kill_now = False
    landed_since_s: float | None = None
    gaps = MonitorGaps(ids, stale_after_s)
    loop = RateLoop(MONITOR_RATE_HZ, clock)

    def converged_yet() -> bool:
        return metrics.converged_at_s is not None or all(
            "converged" in seen_phases[vid] for vid in ids)

    def begin_stop(reason: str, failed: bool, now_s: float) -> None:
        if stop.reason is None:
            stop.reason, stop.failed, stop.since_s = reason, failed, now_s
            view.event(f"stopping: {reason}; asking the agents to land")
            for child in {id(c): c for c in agents.values()}.values():  # once per process
                if child.name not in supervisor.landers:  # a lander is landing already
                    processes.signal(child, signal.SIGINT)

    while True:
        tick_s = loop.wait_next()
        now_s = tick_s - t0
        snap = bus.snapshot()
        mono = clock.monotonic_s()
        for vid, got in snap.items():
            seen_phases[vid].setdefault(got.state.phase, now_s)
        if len(snap) == n:
            states = [snap[vid].state for vid in ids]
            pos = np.array([s.pos_ned_m for s in states], dtype=np.float64)
            vel = np.array([s.vel_ned_m_s for s in states], dtype=np.float64)
            v_sum = float(sum(s.v_share for s in states))
            metrics.sample(now_s, pos, vel, v_sum, [s.phase for s in states])
            lyap: float | None = v_sum
        else:
            lyap = None
        gaps.sample(now_s, snap, mono, bus, {vid: agents[vid].exit_code is None for vid in ids})
        if tail is not None:
            tail.update()
        vehicles = []
        for vid in ids:
            received = snap.get(vid)
            child = agents[vid]
            code = processes.poll(child)
            fresh = sum(1 for j in nbrs[index[vid]]
                        if bus.is_fresh(ids[j], mono, stale_after_s))
            phase = received.state.phase if received is not None else "-"
            vehicles.append(VehicleStatus(
                id=vid, phase=phase,
                mode=tail.modes.get(sysid_of[vid], "-") if tail is not None else "-",
                pos_ned_m=received.state.pos_ned_m if received is not None else None,
                speed_m_s=(math.hypot(*received.state.vel_ned_m_s)
                           if received is not None else None),
                fresh_neighbours=fresh, neighbours=len(nbrs[index[vid]]),
                degraded=received.state.degraded if received is not None else False,
                exit_code=code,
            ))
        view.status(SwarmStatus(now_s, lyap, tuple(vehicles)))

        # Processes: an agent that died without a word is started again (bounded), then its
        # vehicles are landed and everyone stops; one that failed and said why (it has landed
        # its vehicle), or a dead mock, stops everyone; all agents gone ends the run.
        for vid, child in list(agents.items()):
            code = child.exit_code
            if code is None or code == 0 or stop.reason is not None or agents[vid] is not child:
                continue
            line = _agent_exit_line(child.out_path, vid)
            if line is None and child.name not in supervisor.landers:
                again = supervisor.can_restart(child)
                new = supervisor.restart(child) if again else supervisor.land(child)
                for v in supervisor.vehicles_of(new):
                    agents[v] = new
                flown = ", ".join(supervisor.vehicles_of(new))
                if again:
                    said = (f"agent {vid} died ({code}; log: {child.log_path}); starting it "
                            f"again ({supervisor.restarted[vid]} of {supervisor.restarts}): "
                            f"{flown} hold in PX4's offboard-loss action meanwhile, their "
                            "neighbours hover")
                    view.event(said)
                    log.warning("%s", said)  # also under --json, where the view is silent
                    continue
                begin_stop(f"agent {vid} died ({code}; log: {child.log_path}) after "
                           f"{supervisor.restarts} restarts; landing {flown}", True, now_s)
                continue
            why = f": {line['failure']}" if line and line.get("failure") else ""
            begin_stop(f"agent {vid} exited with {code}{why} (log: {child.log_path})",
                       True, now_s)
        for proc in vehicle_procs:
            if processes.poll(proc) is not None and stop.reason is None:
                what = ("the mock vehicle" if proc.name == "mock"
                        else f"PX4 instance {proc.name[4:]} (vehicle {ids[int(proc.name[4:])]})")
                begin_stop(f"{what} exited with {proc.exit_code} (log: "
                           f"{proc.out_path or proc.log_path})", True, now_s)
        if all(c.exit_code is not None for c in agents.values()):
            break
        running_landed = [vid for vid, c in agents.items() if c.exit_code is None
                          and vid in snap and snap[vid].state.phase == "landed"]
        if len(snap) == n and all(r.state.phase == "landed" for r in snap.values()):
            landed_since_s = now_s if landed_since_s is None else landed_since_s
            if now_s - landed_since_s > _LANDED_EXIT_S and stop.reason is None:
                begin_stop(f"agents {', '.join(running_landed)} landed but did not exit within "
                           f"{_LANDED_EXIT_S:g} s", False, now_s)
        else:
            landed_since_s = None
        if signals.count > stop.signals or (should_stop is not None and should_stop()):
            if stop.reason is not None and signals.count > stop.signals and stop.signals > 0:
                view.event("second interrupt: killing every process now")
                kill_now = True
                break
            stop.signals = signals.count
            # After convergence, a stop is how a holding swarm is meant to end: not a failure.
            begin_stop("interrupted", not converged_yet(), now_s)
        holding = mission.on_converged == "hold" and converged_yet()
        if now_s > deadline_s and stop.reason is None and not holding:
            begin_stop(f"timeout after {deadline_s:.0f} s (convergence.timeout_s "
                       f"{mission.convergence.timeout_s:g} s + start-up and landing allowances)",
                       True, now_s)
        if stop.since_s is not None and now_s - stop.since_s > _stop_grace_s(mission, options):
            view.event(f"agents still running {_stop_grace_s(mission, options):.0f} s after the "
                       "stop (their landing allowance): killing them; check the vehicles")
            kill_now = True
            break

    if tail is not None and not kill_now:
        # PX4 says "disarmed" in its 1 Hz HEARTBEAT only: give the truth up to that long (and
        # some) to catch up with what the agents saw, so the summary's landed_disarmed is not
        # the state of a second ago.
        settle_until = clock.monotonic_s() + TRUTH_SETTLE_S
        while clock.monotonic_s() < settle_until:
            tail.update()
            if all(tail.modes.get(s, "").endswith(" disarmed") for s in sysid_of.values()):
                break
            time.sleep(0.1)
    _stop_all(processes, 0.0 if kill_now else _stop_grace_s(mission, options))
    return _result(mission, metrics, agents, seen_phases, bus, stop, run_dir, options, truth,
                   supervisor.restarted, gaps.total_s)
