"""``swarmlink run``: one machine flies a whole mission with real processes.

Owns the processes of a run and the monitor that watches them. In order: an embedded Zenoh
router on a free loopback port; the vehicles, of one of three kinds: one ``mock-vehicle``
process hosting every vehicle (the default), one real PX4 SITL SIH instance per vehicle
(``px4_sitl=DIR``: see ``px4_sitl.py``; their true states recorded by
``transport/px4_truth.py``), or none (``mock=False``: vehicles already out there); one
``swarmlink agent`` process per vehicle; and a monitor session on the router that records what
the agents report, at ``MONITOR_RATE_HZ``. It must not print (``cli.py`` does, through a
``RunView``), fly anything itself, or talk MAVLink beyond spotting the mock's first HEARTBEAT on
each onboard port.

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
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import signal
import socket
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any, Final, Protocol

import numpy as np
import numpy.typing as npt

from .agent import landing_allowance_s
from .clock import MonotonicClock, RateLoop
from .errors import LaunchError, RunOptionsError  # re-exported: cli.py imports them from here
from . import px4_sitl
from .geo import GeodeticPoint, geodetic_from_ned
from .mission import Mission
from .processes import ChildProcess, ProcessRegistry, log_tail
from .run_summary import (MonitorGaps, MonitorView, agents_account, formation_time_s,
                          held_time_s)
from .sim import Trajectory
from .transport.px4_truth import TruthRecorder
from .security.credentials import (
    MONITOR_IDENTITY,
    ROUTER_IDENTITY,
    CredentialLayout,
    check_credentials,
    make_credentials,
)
from .transport.mavlink_frames import HEARTBEAT_ID, frame_at
from .transport.vehicle_link import PX4_SITL_PORT_BASE, px4_sitl_endpoint
from .transport.zenoh_bus import PeerBus, Router, zenoh_config
from .transport.zenoh_security import BusSecurity
from .flight_log import read_positions
from .truth import estimate_error, estimate_warning, read_truth, truth_breach, truth_safety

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
]

PX4_SITL_HOME: Final = px4_sitl.DEFAULT_HOME
"""PX4 SITL's default home (lat deg, lon deg, alt m AMSL), used when a mission has no origin."""
ONBOARD_PORT_BASE: Final = PX4_SITL_PORT_BASE
"""PX4 SITL instance k's onboard link sends to this + k (MAVSDK ``udpin://:14540``)."""
MOCK_BIND_PORT_BASE: Final = 14580
"""PX4 SITL instance k's onboard link listens on this + k."""
MONITOR_RATE_HZ: Final = 10.0
"""How often the monitor samples the swarm (live view, trace, metrics)."""

MOCK_KINEMATICS: Final = ("px4", "ideal")
"""How the mock flies a multicopter: PX4's velocity control and estimator (default), or a perfect
single integrator with exact positions (what ``swarmlink sim`` assumes). A unicycle mission flies
PX4's quadcopter steered as a unicycle (as on PX4 SITL), or the mock's ideal unicycle."""

log = logging.getLogger(__name__)

TRUTH_SETTLE_S: Final = 2.5
"""At the end of a run, how long the truth may take to show the vehicles disarmed [s]."""

FORMATION_PHASES: Final = frozenset({"formation", "converged"})
_MAX_PORT: Final = 65535
_MOCK_READY_TIMEOUT_S: Final = 15.0
_STOP_CHILD_S: Final = 5.0  # the mock, after the agents are gone
_LANDED_EXIT_S: Final = 20.0  # every agent reports landed: the processes should be gone by then

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class RunOptions:
    """How ``run_mission`` flies a mission (the ``swarmlink run`` flags)."""

    mock: bool = True
    """Start a ``mock-vehicle`` process hosting every vehicle; False flies real vehicles.
    Ignored when ``px4_sitl`` is given."""
    px4_sitl: str | None = None
    """A PX4 SITL build folder (``bin/px4``, ``etc``): fly one real PX4 SITL SIH instance per
    vehicle, instance k on PX4's ports for k, sysid k + 1."""
    kinematics: str = "px4"
    """The mock's multicopter kinematics, one of ``MOCK_KINEMATICS``."""
    seed: int = 0
    """The mock's random seed (its estimator errors)."""
    backend: str | None = None
    """``--backend`` for the agents (``pymavlink`` or ``mavsdk``); None: the agent's default."""
    onboard_port_base: int = ONBOARD_PORT_BASE
    """Vehicle k's onboard link sends to this + k (the agent's udpin port)."""
    mock_bind_port_base: int | None = None
    """The mock's vehicle k listens on this + k; None: ``mock_bind_base`` chooses."""
    gcs_port: int | None = None
    """The mock's GCS links send here (QGroundControl); None: ``--no-gcs``."""
    mock_params: tuple[str, ...] = ()
    """``NAME=VALUE`` parameters set on every mock vehicle."""
    truth_path: str | None = None
    """Where the vehicles' ground truth goes (JSON lines, from the mock or SIH); None:
    ``truth.jsonl`` in the run folder."""
    run_dir: str | None = None
    """The run folder (logs, ``pids.json``); None: a fresh temporary folder, kept afterwards."""
    record: bool = False
    """Keep the sampled trajectory (for ``--trace`` / ``--plot``)."""
    px4_ready_timeout_s: float = 60.0
    """How long PX4 SITL instances may take to be ready to arm (~5 s alone; ten booting at once
    on two cores take longer) [s]."""
    startup_allowance_s: float = 60.0
    """Time allowed for connecting, arming and take-off, on top of the mission's timeout [s]."""
    landing_allowance_s: float = 60.0
    """Time allowed for holding, landing and disarming after the timeout [s]."""
    stop_grace_s: float = 40.0
    """After SIGINT, how long agents may take to land and exit before they are killed [s]."""
    agent_args: tuple[str, ...] = ()
    """Extra arguments for every agent (e.g. ``-v``)."""
    python: str = sys.executable
    """The interpreter that runs ``-m swarmlink agent`` and ``-m mock_vehicle``."""
    vehicles_per_process: int = 1
    """How many vehicles each agent process flies (one thread each); 1 is one process per
    vehicle, as in the field. More is cheaper for large simulated swarms on one machine."""
    zenoh_config: str | None = None
    """A Zenoh JSON5 config for the embedded router, every agent and the monitor (TLS, access
    control, link settings); the run's own endpoints replace the file's."""
    credentials: str | None = None
    """The swarm's credentials folder (``swarmlink credentials``); None: the mission's
    ``security.credentials``, else throw-away credentials made in the run folder."""
    insecure: bool = False
    """Fly on a plain bus (no TLS, no access control), as before credentials existed; refused
    when the mission's ``security.required`` is true."""
    agent_restarts: int = 2
    """How often an agent process that died (no exit line: killed or crashed) is started again
    over its vehicles, which hold in the offboard-loss action meanwhile; after that many its
    vehicles are landed (``swarmlink agent --land``) and the run stops, failed."""

    @property
    def vehicle_kind(self) -> str:
        """``"px4-sitl"``, ``"mock"`` or ``"external"`` (real vehicles, or PX4s started by hand)."""
        return "px4-sitl" if self.px4_sitl is not None else "mock" if self.mock else "external"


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


def vehicle_endpoints(mission: Mission, options: RunOptions) -> list[tuple[str, int]]:
    """The ``(--mavlink URL, --sysid N)`` of every agent, in mission order.

    With the mock or PX4 SITL: ``udpin://127.0.0.1:(onboard_port_base + k)`` and k + 1 (the
    launcher starts the vehicles, so it decides). With real vehicles: each vehicle's
    ``mavlink``/``sysid`` from the mission, else the PX4 SITL defaults
    ``udpin://0.0.0.0:(onboard_port_base + k)`` and k + 1.
    """
    result = []
    external = options.vehicle_kind == "external"
    host = "0.0.0.0" if external else "127.0.0.1"
    for k, vehicle in enumerate(mission.vehicles):
        endpoint, sysid = px4_sitl_endpoint(k, host=host, port_base=options.onboard_port_base)
        url = endpoint.url
        if external:
            url = vehicle.mavlink_url or url
            sysid = vehicle.sysid or sysid
        result.append((url, int(sysid)))
    return result


def mission_home(mission: Mission) -> GeodeticPoint:
    """Where the mission frame's origin is: the mission's ``origin``, else PX4 SITL's home."""
    o = mission.origin
    return GeodeticPoint(*(o.lat_deg, o.lon_deg, o.alt_m) if o is not None else PX4_SITL_HOME)


# --- start-up ------------------------------------------------------------------------------


def _wait_for_heartbeats(sockets: dict[int, socket.socket], mock: ChildProcess,
                         processes: ProcessRegistry, timeout_s: float,
                         cancelled: Callable[[], bool]) -> None:
    """Block until every sysid's HEARTBEAT arrived on its onboard port (read from the frame's
    header alone: no dialect)."""
    waiting = dict(sockets)
    deadline = time.monotonic() + timeout_s
    for sock in waiting.values():
        sock.settimeout(0.0)
    while waiting:
        if cancelled():
            raise LaunchError("interrupted while waiting for the mock vehicle to come up")
        if processes.poll(mock) is not None:
            raise LaunchError(
                f"the mock vehicle exited with {mock.exit_code} before it was ready; "
                f"its log {mock.log_path}:\n{log_tail(mock.log_path)}")
        if time.monotonic() > deadline:
            raise LaunchError(
                f"no HEARTBEAT from sysid {', '.join(map(str, sorted(waiting)))} within "
                f"{timeout_s:g} s; see {mock.log_path}")
        for sysid, sock in list(waiting.items()):
            try:
                while True:
                    frame = frame_at(sock.recv(2048))
                    if frame is not None and frame[1:] == (sysid, HEARTBEAT_ID):
                        waiting.pop(sysid)
                        break
            except BlockingIOError:
                pass
        time.sleep(0.02)


# --- the monitor ------------------------------------------------------------------------------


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
    """What the highest vehicle's landing may take (``agent.landing_allowance_s``), plus 10 s."""
    heights = [-v.start_ned_m[2] for v in mission.vehicles] + [
        -v.target_ned_m[2] for v in mission.vehicles if v.target_ned_m is not None]
    return landing_allowance_s(max(heights)) + 10.0


def _stop_grace_s(mission: Mission, options: RunOptions) -> float:
    """How long agents get to land after a stop: enough for the highest one's descent."""
    return max(options.stop_grace_s, _landing_s(mission))


def _agent_groups(mission: Mission, options: RunOptions) -> list[list[tuple[str, str, int]]]:
    """``(vehicle id, --mavlink URL, --sysid N)`` of every agent, in mission order, in groups of
    ``vehicles_per_process`` (one agent process per group)."""
    flown = [(vid, url, sysid) for vid, (url, sysid) in zip(mission.ids, vehicle_endpoints(mission, options))]
    k = options.vehicles_per_process
    return [flown[i:i + k] for i in range(0, len(flown), k)]


def _agent_process_name(group: Sequence[tuple[str, str, int]]) -> str:
    """``agent-ID`` (its log is ``agent-ID.log``), or ``agents-FIRST..LAST`` for a group."""
    return f"agent-{group[0][0]}" if len(group) == 1 else f"agents-{group[0][0]}..{group[-1][0]}"


class _AgentSupervisor:
    """Starts agent processes, and starts them again when they die (bounded).

    A process that died without its exit line (SIGKILL, a crash) left its vehicles flying in
    PX4's offboard-loss action (Hold by default); the new process takes them over, as the
    agent's state machine allows (WAIT_HEALTHY sees them armed in the air). Its neighbours
    hover meanwhile, since its state went stale, and resume when it publishes again.
    """

    def __init__(self, processes: ProcessRegistry, restarts: int) -> None:
        self.processes = processes
        self.restarts = restarts
        self._argv: dict[str, list[str]] = {}  # process name -> argv
        self._vehicles: dict[str, tuple[str, ...]] = {}
        self._base: dict[str, str] = {}  # process name -> the first one's name
        self.restarted: Counter[str] = Counter()
        """Restarts per vehicle id."""
        self.landers: set[str] = set()

    def start(self, name: str, argv: list[str], vehicles: Sequence[str]) -> ChildProcess:
        child = self.processes.start(name, argv, capture_stdout=True)
        self._argv[name], self._vehicles[name] = argv, tuple(vehicles)
        self._base.setdefault(name, name)
        return child

    def vehicles_of(self, child: ChildProcess) -> tuple[str, ...]:
        return self._vehicles[child.name]

    def can_restart(self, child: ChildProcess) -> bool:
        return (child.name not in self.landers
                and self.restarted[self.vehicles_of(child)[0]] < self.restarts)

    def restart(self, child: ChildProcess) -> ChildProcess:
        """The same agent again (``NAME~K``: the dead one's logs stay)."""
        vehicles = self.vehicles_of(child)
        for vid in vehicles:
            self.restarted[vid] += 1
        base = self._base[child.name]
        name = f"{base}~{self.restarted[vehicles[0]]}"
        new = self.start(name, self._argv[child.name], vehicles)
        self._base[name] = base
        return new

    def land(self, child: ChildProcess) -> ChildProcess:
        """An agent that only lands the dead one's vehicles (``--land``)."""
        name = f"{self._base[child.name]}~land"
        new = self.start(name, [*self._argv[child.name], "--land"], self.vehicles_of(child))
        self._base[name] = self._base[child.name]
        self.landers.add(name)
        return new


def _agent_argv(mission: Mission, options: RunOptions, group: Sequence[tuple[str, str, int]],
                router: str, run_dir: Path, t0_s: float,
                credentials: CredentialLayout | None) -> list[str]:
    argv = [options.python, "-m", "swarmlink", "agent", "--mission", os.path.abspath(mission.source)]
    for vehicle_id, url, sysid in group:
        argv += ["--vehicle", vehicle_id, "--mavlink", url, "--sysid", str(sysid)]
    argv += ["--zenoh-connect", router, "--zenoh-listen", _loopback(credentials)]
    argv += (["--insecure"] if credentials is None
             else ["--credentials", str(credentials.root.resolve())])
    if options.zenoh_config is not None:
        argv += ["--zenoh-config", os.path.abspath(options.zenoh_config)]
    # Flight logs beside the truth file's clock (s since launch): the two line up.
    argv += ["--flight-log-dir", str(run_dir), "--epoch", f"{t0_s:.6f}"]
    if options.backend is not None:
        argv += ["--backend", options.backend]
    if mission.origin is None and options.vehicle_kind != "external":
        # The launcher's vehicles boot about PX4 SITL's home; the agents must share that origin.
        argv += ["--origin", ",".join(f"{x:.7f}" for x in PX4_SITL_HOME)]
    return argv + list(options.agent_args)


def mock_bind_base(options: RunOptions, n_vehicles: int) -> int:
    """Where the mock's vehicles listen: the base asked for, else MOCK_BIND_PORT_BASE (14580,
    PX4 SITL's own) while the onboard ports end below it, else right after the onboard ports,
    so the default layout fits any swarm up to the sysid limit (254 vehicles)."""
    if options.mock_bind_port_base is not None:
        return options.mock_bind_port_base
    onboard = options.onboard_port_base
    if onboard + n_vehicles <= MOCK_BIND_PORT_BASE or onboard > MOCK_BIND_PORT_BASE + n_vehicles:
        return MOCK_BIND_PORT_BASE
    return onboard + n_vehicles


def mock_kinematics(mission: Mission, options: RunOptions) -> str:
    """The mock's ``--kinematics`` for this run. A unicycle mission on the PX4-like mock flies as
    it does on PX4 SITL: a quadcopter steered by forward speed and yaw rate, with PX4's velocity
    control behind it (its lag lets the vehicle slide off its heading while it turns, which an
    ideal unicycle never does: paper-fig5 took 4.9 s on the ideal unicycle and 9-10 s on this
    model and on PX4 SITL). ``--kinematics ideal`` keeps the ideal unicycle, what ``swarmlink
    sim`` assumes."""
    if mission.control.kinematics == "unicycle" and options.kinematics == "ideal":
        return "unicycle"
    return options.kinematics


def _mock_argv(mission: Mission, options: RunOptions, truth: Path, t0_s: float) -> list[str]:
    home = mission_home(mission)
    argv = [options.python, "-m", "mock_vehicle", "--count", str(len(mission.vehicles)),
            "--sysid", "1", "--home", f"{home.lat_deg:.7f},{home.lon_deg:.7f},{home.alt_m:.7f}",
            "--spawn", *[f"{v.start_ned_m[0]:.4f},{v.start_ned_m[1]:.4f}" for v in mission.vehicles],
            "--onboard-port", str(options.onboard_port_base),
            "--bind-port", str(mock_bind_base(options, len(mission.vehicles))),
            "--kinematics", mock_kinematics(mission, options),
            "--seed", str(options.seed), "--truth", str(truth),
            "--truth-epoch", f"{t0_s:.6f}"]  # the truth's t is then s since launch, as for PX4
    argv += ["--gcs-port", str(options.gcs_port)] if options.gcs_port is not None else ["--no-gcs"]
    if options.mock_params:
        argv += ["--param", *options.mock_params]
    return argv


def _loopback(credentials: CredentialLayout | None) -> str:
    """Any free loopback port, on a TLS link when the bus is secure."""
    return "tcp/127.0.0.1:0" if credentials is None else "tls/127.0.0.1:0"


def _write_bus_file(run_dir: Path, endpoint: str, credentials: CredentialLayout | None) -> None:
    """``bus.json`` in the run folder: where a tool may join the run's bus (a monitor of your
    own, with the run's ``@monitor`` credentials), written before any agent starts."""
    data = {"router": endpoint, "security": "plain" if credentials is None else "mutual_tls",
            "credentials": None if credentials is None else str(credentials.root.resolve())}
    tmp = run_dir / "bus.json.tmp"
    tmp.write_text(json.dumps(data, indent=1) + "\n")
    tmp.replace(run_dir / "bus.json")


def run_credentials(mission: Mission, options: RunOptions, run_dir: Path) -> CredentialLayout | None:
    """The credentials the run's sessions use (None: a plain bus, ``--insecure``).

    The folder of ``--credentials`` or the mission's ``security.credentials``, checked for every
    vehicle, the router and the monitor; else new throw-away ones in ``run_dir/credentials``
    (with a process-group certificate per agent process that flies several vehicles), valid for
    two days, so that the default run is as secure as the field.

    Raises:
        CredentialError: a file of the named folder is missing or breaks a rule.
    """
    if options.insecure:
        return None
    identities = (*mission.ids, ROUTER_IDENTITY, MONITOR_IDENTITY)
    folder = options.credentials or mission.security.credentials
    if folder is not None:
        return check_credentials(folder, identities)
    groups = [[vid for vid, _, _ in g] for g in _agent_groups(mission, options) if len(g) > 1]
    return make_credentials(run_dir / "credentials", mission.name, mission.ids, valid_days=2.0,
                            groups=groups)


def check_options(mission: Mission, options: RunOptions) -> None:
    """Refuse options that cannot work for ``mission`` before anything starts.

    Raises:
        RunOptionsError: a port range runs past 65535, the onboard and bind ranges overlap,
            vehicles_per_process is below 1 or above 1 with the mavsdk backend, an unknown mock
            kinematics or mock parameter, PX4 SITL asked for more than it can fly (ports fixed
            by PX4), or a run folder that holds an earlier run's flight logs.
        px4_sitl.Px4BuildError: the PX4 SITL folder is not a build (also a usage error).
        CredentialError: a file of the named credentials folder is missing or breaks a rule.
    """
    if options.insecure and mission.security.required:
        raise RunOptionsError(f"--insecure: {mission.source} sets security.required, so no "
                              "session of this swarm may run without credentials")
    folder = options.credentials or mission.security.credentials
    if folder is not None and not options.insecure:
        check_credentials(folder, (*mission.ids, ROUTER_IDENTITY, MONITOR_IDENTITY))
    if options.vehicles_per_process > 1 and not options.insecure and folder is not None:
        raise RunOptionsError(
            "--vehicles-per-process with your own credentials: an agent process that flies "
            "several vehicles needs a process-group certificate, which only the run's own "
            "throw-away credentials have; drop --credentials (and security.credentials) for a "
            "simulated swarm, or fly one vehicle per process")
    n = len(mission.vehicles)
    if n > 254:
        # Vehicle k's default sysid is k + 1 (px4_sitl_endpoint), and the mock hosts 254 at most.
        raise RunOptionsError(f"{mission.source}: a run flies at most 254 vehicles (MAVLink "
                              f"system ids 1..254); the mission has {n}")
    if options.vehicle_kind == "external" and mission.origin is None:
        # Real vehicles each have their own home: with no origin the mission frame would be
        # PX4 SITL's default home, thousands of km from a real field (and the take-off heights
        # in metres AMSL from it).
        raise RunOptionsError(
            f"{mission.source}: origin: a mission flown on real vehicles (--no-mock) needs its "
            "origin (lat, lon, alt of the mission frame's 0: e.g. the field's take-off point); "
            "add origin: {lat: ..., lon: ..., alt: ...}")
    if options.kinematics not in MOCK_KINEMATICS:
        raise RunOptionsError(f"kinematics must be one of {', '.join(MOCK_KINEMATICS)}; "
                              f"got {options.kinematics!r}")
    if options.px4_sitl is not None:
        px4_sitl.find_px4_build(options.px4_sitl)
        if n > px4_sitl.MAX_INSTANCES:
            raise RunOptionsError(
                f"PX4 SITL flies at most {px4_sitl.MAX_INSTANCES} vehicles here (from instance 10 "
                f"on PX4's startup script sends every onboard link to port 14549); the mission "
                f"has {n}")
        if options.onboard_port_base != px4_sitl.ONBOARD_REMOTE_PORT_BASE:
            raise RunOptionsError(
                f"PX4 SITL instance k always sends to port {px4_sitl.ONBOARD_REMOTE_PORT_BASE} + k; "
                f"--mavlink-port-base {options.onboard_port_base} cannot apply")
    if options.vehicle_kind == "mock" and options.mock_params:
        # The mock's own parser, so a typo costs nothing: not a router, then a mock that exits.
        from mock_vehicle.params import parse_param_assignment
        for text in options.mock_params:
            try:
                parse_param_assignment(text)
            except ValueError as exc:
                raise RunOptionsError(f"--mock-param: {exc}".replace("--param ", "", 1)) from None
    if options.run_dir is not None:
        # Flight logs are appended (an agent started again goes on in its file), so a second
        # run in one folder would mix two flights into the summary's estimate errors.
        earlier = sorted(p.name for p in Path(options.run_dir).glob("flight-*.csv"))
        if earlier:
            raise RunOptionsError(
                f"--run-dir {options.run_dir} holds an earlier run's flight logs "
                f"({', '.join(earlier[:3])}{', ...' if len(earlier) > 3 else ''}): name a new "
                "folder, or move that run away first")
    if options.vehicles_per_process < 1:
        raise RunOptionsError(f"vehicles per process must be 1 or more; got {options.vehicles_per_process}")
    if options.vehicles_per_process > 1 and options.backend == "mavsdk":
        raise RunOptionsError("the mavsdk backend flies one vehicle per process; use the pymavlink "
                              "backend with --vehicles-per-process, or leave it at 1")
    bases = [("onboard port base", options.onboard_port_base)]
    if options.vehicle_kind == "mock":
        bases.append(("mock bind port base", mock_bind_base(options, n)))
    for what, base in bases:
        if not 1 <= base <= _MAX_PORT - n + 1:
            raise RunOptionsError(f"{what} must leave room for {n} ports (1..{_MAX_PORT - n + 1}); "
                              f"got {base}")
    if options.vehicle_kind == "mock":
        a, b = options.onboard_port_base, mock_bind_base(options, n)
        if abs(a - b) < n:
            raise RunOptionsError(f"the onboard ports {a}..{a + n - 1} and the mock's bind ports "
                              f"{b}..{b + n - 1} overlap; choose bases at least {n} apart "
                              "(--mavlink-port-base, --mock-bind-port-base), or leave "
                              "--mock-bind-port-base out to have one chosen")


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


class _NullView:
    def status(self, status: SwarmStatus) -> None:
        pass

    def event(self, text: str) -> None:
        pass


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
                supervisor = _AgentSupervisor(processes, options.agent_restarts)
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


def _truth_recorder(mission: Mission, truth: Path, t0_s: float) -> TruthRecorder:
    try:
        recorder = TruthRecorder(range(len(mission.vehicles)), mission_home(mission), truth, t0_s,
                                 px4_sitl.TRUTH_PORT_BASE, px4_sitl.SIH_LINK_PORT_BASE)
    except OSError as exc:
        raise LaunchError(f"cannot record SIH's ground truth: {exc.strerror or exc} (truth ports "
                          f"{px4_sitl.TRUTH_PORT_BASE}.. or {truth}); is another PX4 SITL run "
                          "using them?") from exc
    recorder.start()
    return recorder


def _start_px4(mission: Mission, options: RunOptions, processes: ProcessRegistry,
               recorder: TruthRecorder, run_dir: Path, view: RunView,
               cancelled: Callable[[], bool]) -> list[ChildProcess]:
    """Boot PX4 SITL instance k for vehicle k at its start, each in ``run_dir/px4-k``; return
    once every one is ready to arm. Raises LaunchError (naming the instance) otherwise."""
    assert options.px4_sitl is not None
    build = px4_sitl.find_px4_build(options.px4_sitl)
    n = len(mission.vehicles)
    for k in range(n):
        if px4_sitl.instance_running(k):
            raise LaunchError(
                f"a PX4 instance {k} is already running on this machine (it holds "
                f"/tmp/px4_lock-{k}); stop it first, PX4 SITL allows one instance per number")
        taken = [p for p in px4_sitl.taken_ports(k)
                 if not p.startswith("SIH truth")]  # the recorder holds those already
        if taken:
            raise LaunchError(f"PX4 instance {k} (vehicle {mission.ids[k]}) needs UDP ports that "
                              f"are taken: {', '.join(taken)}; is another run, a PX4 SITL or "
                              "QGroundControl's link using them?")
    bin_dir = px4_sitl.prepare_bin_dir(build, run_dir / "px4-bin")
    home = mission_home(mission)
    children = []
    for k, vehicle in enumerate(mission.vehicles):
        start = geodetic_from_ned(np.array([vehicle.start_ned_m[0], vehicle.start_ned_m[1], 0.0]),
                                  home)
        ground = GeodeticPoint(start.lat_deg, start.lon_deg, home.alt_m)
        workdir = run_dir / f"px4-{k}"
        workdir.mkdir(exist_ok=True)
        children.append(processes.start(f"px4-{k}", px4_sitl.instance_argv(build, bin_dir, k),
                                        capture_stdout=True, cwd=workdir,
                                        env=px4_sitl.instance_env(ground)))
    if mission.control.kinematics == "unicycle":
        # The closest real thing to a unicycle here: PX4's rover SIH is an Ackermann car (it
        # cannot turn on the spot), so the quadcopter is steered as one, by forward speed along
        # its heading and yaw rate (MAV_FRAME_BODY_NED), which PX4 multicopters take.
        view.event("unicycles fly as SIH quadcopters steered by forward speed and yaw rate")
    view.event(f"started {n} PX4 SITL instances from {build.root} (sysid 1..{n}); waiting for "
               "them to be ready")
    deadline = time.monotonic() + options.px4_ready_timeout_s
    waiting = set(range(n))
    while waiting:
        if cancelled():
            raise LaunchError("interrupted while waiting for PX4 SITL to be ready")
        for k in sorted(waiting):
            child = children[k]
            if processes.poll(child) is not None:
                raise LaunchError(
                    f"PX4 instance {k} (vehicle {mission.ids[k]}) exited with {child.exit_code} "
                    f"before it was ready; its console {child.out_path}:\n"
                    f"{log_tail(child.out_path) if child.out_path else ''}")
            if recorder.ready(k + 1):
                waiting.discard(k)
        if waiting and time.monotonic() > deadline:
            names = ", ".join(f"{k} ({mission.ids[k]}, "
                              f"{'heard but not STANDBY' if recorder.heard(k + 1) else 'not heard'})"
                              for k in sorted(waiting))
            raise LaunchError(f"PX4 instances not ready to arm within {options.px4_ready_timeout_s:g} s: "
                              f"{names}; see px4-K.out in {run_dir}")
        time.sleep(0.1)
    view.event(f"PX4 SITL up: {n} vehicles ready to arm; ground truth from SIH on ports "
               f"{px4_sitl.TRUTH_PORT_BASE}..")
    return children


def _start_mock(mission: Mission, options: RunOptions, processes: ProcessRegistry, truth: Path,
                view: RunView, cancelled: Callable[[], bool]) -> ChildProcess:
    # Listen on the onboard ports first (the mock sends there from its start), so its first
    # HEARTBEATs prove that it is up; the agents bind the same ports once we let go.
    sockets: dict[int, socket.socket] = {}
    try:
        for k in range(len(mission.vehicles)):
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sockets[k + 1] = sock
            port = options.onboard_port_base + k
            try:
                sock.bind(("127.0.0.1", port))
            except OSError as exc:
                raise LaunchError(
                    f"cannot bind the onboard port 127.0.0.1:{port} (vehicle {k}): "
                    f"{exc.strerror}; is another run or a PX4 SITL using it? Choose another "
                    "--mavlink-port-base") from exc
        mock = processes.start("mock", _mock_argv(mission, options, truth, processes.t0_s),
                               capture_stdout=False)
        _wait_for_heartbeats(sockets, mock, processes, _MOCK_READY_TIMEOUT_S, cancelled)
    finally:
        for sock in sockets.values():
            sock.close()
    view.event(f"mock vehicle up: {len(mission.vehicles)} vehicles, sysid 1.."
               f"{len(mission.vehicles)}, onboard ports {options.onboard_port_base}..")
    return mock


def _is_vehicle(name: str) -> bool:
    return name == "mock" or name.startswith("px4-")


def _stop_all(processes: ProcessRegistry, grace_s: float) -> None:
    """The last line of defence: no child outlives ``run_mission``. The vehicles go last, since
    the agents land on them."""
    agents = [c for name, c in processes.children.items() if not _is_vehicle(name)]
    processes.stop(agents, grace_s)
    vehicles = [c for name, c in processes.children.items() if _is_vehicle(name)]
    if vehicles:
        processes.stop(vehicles, _STOP_CHILD_S)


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
