"""Bringing a run up, starting its agents again when they die, and taking its children down.

Owns the run's credentials (``run_credentials``: the named folder checked, else throw-away
ones made in the run folder), ``bus.json``, booting the vehicles (``_start_mock``: the onboard
ports held until every sysid's first HEARTBEAT arrived, read from the frame's header alone;
``_start_px4`` with SIH's truth recorder, ``_truth_recorder``: until every instance is ready to
arm), ``_AgentSupervisor`` (starts agent processes, again when one died without a word, then
a lander for its vehicles) and ``_stop_all`` (no child outlives ``run_mission``; the vehicles
go last). A child's life (its session, ``pids.json``, the bounded stop) is ``processes.py``'s,
its command line ``run_argv.py``'s.

Rules: it must not print (events go to the ``RunView``; ``cli.py`` alone prints), watch the
swarm or decide when the run stops (``run_monitor.py``), or speak MAVLink beyond spotting the
mock's first HEARTBEATs.
"""

from __future__ import annotations

import json
import socket
import time
from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Final

import numpy as np

from . import px4_sitl
from .errors import LaunchError
from .geo import GeodeticPoint, geodetic_from_ned
from .mission import Mission
from .processes import ChildProcess, ProcessRegistry, log_tail
from .run_argv import _mock_argv
from .run_options import RunOptions, _agent_groups, mission_home
from .run_view import RunView
from .security.credentials import (
    MONITOR_IDENTITY,
    ROUTER_IDENTITY,
    CredentialLayout,
    check_credentials,
    make_credentials,
)
from .transport.mavlink_frames import HEARTBEAT_ID, frame_at
from .transport.px4_truth import TruthRecorder

__all__ = ["AGENT_NICE", "run_credentials"]


_MOCK_READY_TIMEOUT_S: Final = 15.0
_STOP_CHILD_S: Final = 5.0  # the mock, after the agents are gone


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


AGENT_NICE = 10
"""The agents' niceness when the run hosts its vehicles (the mock, PX4 SITL: both at 0). The
vehicles this machine simulates come first, as real autopilots on their own boards would: on a
saturated machine, seven agent processes of ten vehicles each starved the one-thread mock
(it waited for a CPU 40-78 % of the time, and every vehicle's telemetry stalled for half a
second at once, again and again)."""


class _AgentSupervisor:
    """Starts agent processes, and starts them again when they die (bounded).

    A process that died without its exit line (SIGKILL, a crash) left its vehicles flying in
    PX4's offboard-loss action (Hold by default); the new process takes them over, as the
    agent's state machine allows (WAIT_HEALTHY sees them armed in the air). Its neighbours
    hover meanwhile, since its state went stale, and resume when it publishes again.
    """

    def __init__(self, processes: ProcessRegistry, restarts: int, *, nice: int = 0) -> None:
        self.processes = processes
        self.restarts = restarts
        self.nice = nice
        """The agents' niceness (``ProcessRegistry.start``)."""
        self._argv: dict[str, list[str]] = {}  # process name -> argv
        self._vehicles: dict[str, tuple[str, ...]] = {}
        self._base: dict[str, str] = {}  # process name -> the first one's name
        self.restarted: Counter[str] = Counter()
        """Restarts per vehicle id."""
        self.landers: set[str] = set()

    def start(self, name: str, argv: list[str], vehicles: Sequence[str]) -> ChildProcess:
        child = self.processes.start(name, argv, capture_stdout=True, nice=self.nice)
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
                                        env=px4_sitl.instance_env(ground, params=options.px4_params)))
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
    if options.px4_params:
        unknown = sorted({name for child in children if child.out_path is not None
                          for name in px4_sitl.params_not_found(
                              child.out_path.read_text(errors="replace"), options.px4_params)})
        if unknown:
            view.event(f"warning: PX4 has no parameter {', '.join(unknown)} (--px4-param): "
                       "it booted without; check the name against the build's parameters")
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
