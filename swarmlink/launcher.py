"""``swarmlink run``: one machine flies a whole mission with real processes.

Owns the processes of a run and the monitor that watches them. In order: an embedded Zenoh
router on a free loopback port; the vehicles, of one of three kinds: one ``mock-vehicle``
process hosting every vehicle (the default), one real PX4 SITL SIH instance per vehicle
(``px4_sitl=DIR``: see ``px4_sitl.py``; their true states recorded by
``transport/px4_truth.py``), or none (``mock=False``: vehicles already out there); one
``swarmlink agent`` process per vehicle; and a monitor session on the router that records what
the agents report, at ``MONITOR_RATE_HZ``. It must not print (``cli.py`` does, through a
``RunView``), fly anything itself, or talk MAVLink (``run_startup.py`` spots the mock's first HEARTBEAT
on each onboard port).

Ports follow PX4 SITL multi-vehicle: instance k's onboard (API) link sends to
``onboard_port_base + k`` (14540 + k) and, in the mock, listens on ``bind_port_base + k``
(14580 + k); vehicle k has system id k + 1. Agents get ``--mavlink udpin://127.0.0.1:(14540+k)
--sysid (k+1)``; with real vehicles, the mission's per-vehicle ``mavlink``/``sysid`` or the same
SITL defaults on ``0.0.0.0``.

Process hygiene. Every child runs in its own session (``start_new_session=True``), so a Ctrl-C
in the terminal reaches only the launcher, which then asks the agents to land (SIGINT), waits a
bounded time, and kills whatever is left by process group; the mock is stopped last, since the
agents land on it. SIGTERM is handled like Ctrl-C, a second one kills at once. The children's
PIDs are kept in ``pids.json`` of the run folder, next to their logs (``mock.log``,
``agent-ID.log`` with stderr, ``agent-ID.out`` with the agent's JSON exit line); the registry
that does this is ``processes.py``.

The bus is secure by default: the router, every agent and the monitor hold certificates of the
run's own throw-away CA (``credentials/`` in the run folder; or the mission's or
``--credentials`` folder), every link is mutual TLS, and each vehicle's certificate may speak
only for it (``transport/zenoh_security.py``). ``bus.json`` in the run folder says where the
router listens and where the credentials are, for a tool of your own to join.

What the summary measures (the reported positions, not ground truth, except ``truth``):

- ``converged``: V (the sum of every agent's latest ``v_share``) fell below the tolerance while
  every agent was in ``formation`` or ``converged``, or every agent reported ``converged``.
- ``time_s``: from the first agent's entry into formation to the last agent's first entry into
  ``converged``, by the agents' own phase times (``run_summary.formation_time_s``; without
  convergence, to the first landing or abort), comparable with ``swarmlink sim``.
- ``held_time_s``: from the same start to the convergence that held (the last vehicle's last
  entry into ``converged``; None unless the swarm converged), and ``converged_entries``: the
  most times one vehicle entered ``converged``. A swarm that rings about the tolerance loses
  the hold's band and converges again: its ``time_s`` is its first convergence, not the one
  it landed on.
- ``final_V``, ``final_positions``, ``max_speed``: over formation flight only (take-off and
  landing speeds are the autopilot's, not the law's); the last sample before landing.
- ``final_error_m``: the formation error final_V means, in metres (``Mission.formation_error_m``).
- ``min_obstacle_clearance``, ``min_inter_agent_distance``: over the whole recorded flight.
- ``phases``: per phase, when the last agent entered it [s from launch], from the agents' exit
  lines (or, for an agent that died, from what the monitor saw).
- ``truth``: the least true clearance and closest true pair over the whole truth file (the mock's
  or SIH's), or None when the vehicles give no truth (``mock=False``).
- ``ok``: the run's verdict, as the exit code says it (converged, every agent landed and exited 0,
  nothing failed).
- ``security``: ``bus`` (``mutual_tls`` or ``plain``), ``credentials`` (the folder, or None) and
  ``throwaway`` (the run made them).

Where it lives. This module keeps ``run_mission``, which puts a run together in the order
above, and every name that callers import from ``swarmlink.launcher`` (the CLI, tests, bench).
New code may import from here or from the home of a name:

- ``run_options.py``: ``RunOptions``, the port layout (``ONBOARD_PORT_BASE``,
  ``MOCK_BIND_PORT_BASE``, ``mock_bind_base``), ``vehicle_endpoints``, ``mission_home``,
  ``PX4_SITL_HOME``, ``MOCK_KINEMATICS`` and ``check_options``;
- ``run_argv.py``: the agents' and the mock's command lines, ``mock_kinematics``;
- ``run_startup.py``: ``run_credentials``, ``bus.json``, booting the mock or PX4 SITL, the
  agent supervisor (restarts, landers) and the final stop of every child;
- ``run_monitor.py``: the monitor (``MONITOR_RATE_HZ``, ``TRUTH_SETTLE_S``): the swarm's
  states over Zenoh, the stop and its reasons, the timeouts;
- ``run_metrics.py``: what the monitor keeps for the result (``FORMATION_PHASES``);
- ``run_result.py``: ``RunResult`` and the summary's assembly;
- ``run_view.py``: ``RunView``, ``SwarmStatus``, ``VehicleStatus`` (the live view);
- ``processes.py`` (the children's sessions, ``pids.json``) and ``run_summary.py`` (the
  summary's figures from the agents' accounts).

Only ``cli.py`` prints. None of these modules imports this one (no cycle); a test that
monkeypatches a name must patch it where it is used (its home module), not here.
"""

from __future__ import annotations

import contextlib
import tempfile
from collections.abc import Callable
from pathlib import Path

from .clock import MonotonicClock
from .errors import LaunchError, RunOptionsError  # re-exported: cli.py imports them from here
from .mission import Mission
from .processes import ChildProcess, ProcessRegistry
from .run_argv import _agent_argv, _agent_process_name, mock_kinematics
from .run_metrics import FORMATION_PHASES
from .run_monitor import MONITOR_RATE_HZ, TRUTH_SETTLE_S, _monitor, _SignalFlag
from .run_options import (
    MOCK_BIND_PORT_BASE,
    MOCK_KINEMATICS,
    ONBOARD_PORT_BASE,
    PX4_SITL_HOME,
    RunOptions,
    _agent_groups,
    _loopback,
    check_options,
    mission_home,
    mock_bind_base,
    vehicle_endpoints,
)
from .run_result import RunResult
from .run_startup import (
    AGENT_NICE,
    _AgentSupervisor,
    _start_mock,
    _start_px4,
    _stop_all,
    _truth_recorder,
    _write_bus_file,
    run_credentials,
)
from .run_view import RunView, SwarmStatus, VehicleStatus, _NullView
from .security.credentials import MONITOR_IDENTITY, ROUTER_IDENTITY
from .transport.zenoh_bus import PeerBus, Router, zenoh_config
from .transport.zenoh_security import BusSecurity

__all__ = [
    "PX4_SITL_HOME",
    "ONBOARD_PORT_BASE",
    "MOCK_BIND_PORT_BASE",
    "mock_bind_base",
    "MONITOR_RATE_HZ",
    "MOCK_KINEMATICS",
    "LaunchError",
    "RunOptionsError",
    "RunOptions",
    "VehicleStatus",
    "SwarmStatus",
    "RunView",
    "RunResult",
    "vehicle_endpoints",
    "check_options",
    "run_mission",
    # Defined here before the split, but not in its __all__ then:
    "FORMATION_PHASES",
    "TRUTH_SETTLE_S",
    "mission_home",
    "mock_kinematics",
    "run_credentials",
]


def run_mission(mission: Mission, options: RunOptions, *, view: RunView | None = None,
                should_stop: Callable[[], bool] | None = None) -> RunResult:
    """Fly ``mission`` with one agent process per vehicle (or per ``vehicles_per_process``) and watch it over Zenoh.

    Args:
        mission: a validated mission.
        options: ports, backend, mock or real vehicles, allowances.
        view: receives the live status and events (nothing is printed here).
        should_stop: polled every tick; True stops the run like Ctrl-C (for embedding).

    Returns:
        The result; ``ok`` is True only when the swarm converged and every agent landed and
        exited 0. Every child process has exited when this returns (or raises).

    Raises:
        RunOptionsError: the options cannot work for this mission (see ``check_options``).
        LaunchError: the run could not be set up (ports, the mock, the router).
    """
    view = view if view is not None else _NullView()
    check_options(mission, options)
    clock = MonotonicClock()
    t0 = clock.monotonic_s()
    if options.run_dir is not None:
        run_dir = Path(options.run_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
    else:
        run_dir = Path(tempfile.mkdtemp(prefix=f"swarmlink-run-{mission.name}-"))
    truth = Path(options.truth_path) if options.truth_path else run_dir / "truth.jsonl"
    processes = ProcessRegistry(run_dir, t0)
    ids = mission.ids
    with _SignalFlag() as signals, contextlib.ExitStack() as stack:
        try:
            credentials = run_credentials(mission, options, run_dir)
            security = (lambda identity: None) if credentials is None else (
                lambda identity: BusSecurity.of(credentials, identity, mission.name, ids))
            with Router(_loopback(credentials), config_file=options.zenoh_config,
                        security=security(ROUTER_IDENTITY)) as router:
                endpoint = router.endpoints[0]
                view.event(f"zenoh router on {endpoint}; run folder {run_dir}")
                _write_bus_file(run_dir, endpoint, credentials)
                view.event("plain bus (--insecure): anyone on this machine could speak for a "
                           "vehicle" if credentials is None else
                           f"mutual TLS and access control; credentials in {credentials.root}")
                vehicle_procs: list[ChildProcess] = []
                if options.vehicle_kind == "mock":
                    vehicle_procs.append(_start_mock(mission, options, processes, truth, view,
                                                     lambda: signals.count > 0))
                elif options.vehicle_kind == "px4-sitl":
                    recorder = stack.enter_context(_truth_recorder(mission, truth, t0))
                    vehicle_procs += _start_px4(mission, options, processes, recorder, run_dir,
                                                view, lambda: signals.count > 0)
                agents: dict[str, ChildProcess] = {}
                groups = _agent_groups(mission, options)
                supervisor = _AgentSupervisor(
                    processes, options.agent_restarts,
                    nice=AGENT_NICE if options.vehicle_kind != "external" else 0)
                for group in groups:
                    child = supervisor.start(_agent_process_name(group),
                                             _agent_argv(mission, options, group, endpoint,
                                                         run_dir, t0, credentials),
                                             [vid for vid, _, _ in group])
                    agents.update((vid, child) for vid, _, _ in group)
                view.event(f"started {len(agents)} agents" + (
                    f" in {len(groups)} processes" if len(groups) != len(agents) else ""))
                monitor_config = zenoh_config([endpoint], [_loopback(credentials)],
                                              options.zenoh_config,
                                              security=security(MONITOR_IDENTITY))
                with PeerBus(mission.name, None, config=monitor_config, clock=clock,
                             peers=ids) as bus:
                    result = _monitor(mission, options, view, bus, processes, agents,
                                      vehicle_procs, truth, signals, should_stop, t0, run_dir,
                                      supervisor)
                    result.summary["security"] = {
                        "bus": "plain" if credentials is None else "mutual_tls",
                        "credentials": None if credentials is None else str(credentials.root),
                        "throwaway": credentials is not None
                        and not (options.credentials or mission.security.credentials),
                    }
                    return result
        finally:
            _stop_all(processes, options.stop_grace_s)
