"""The options of ``swarmlink run`` and the run's plan: ports, sysids, agent processes.

Owns ``RunOptions`` (the ``swarmlink run`` flags) and what follows from them and the mission
alone: the port layout (PX4 SITL multi-vehicle: vehicle k's onboard link sends to
``onboard_port_base + k``; the mock's vehicle k listens on ``mock_bind_base + k``), every
agent's ``--mavlink``/``--sysid`` (``vehicle_endpoints``), the vehicles each agent process
flies (``_agent_groups``), the mission frame's home (``mission_home``), the loopback endpoint a
session of the run listens on (``_loopback``), and ``check_options``, which refuses options
that cannot work before anything starts.

Rules: it decides and never does: it must not start a process, bind a socket, write a file or
print (``cli.py`` alone prints); ``check_options`` only reads (the credentials folder, the PX4
build, the run folder). It must not import the run's other modules (``run_*.py``,
``launcher.py``): they import it.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Final

from . import px4_sitl
from .errors import RunOptionsError
from .geo import GeodeticPoint
from .mission import Mission
from .security.credentials import (
    MONITOR_IDENTITY,
    ROUTER_IDENTITY,
    CredentialLayout,
    check_credentials,
)
from .transport.vehicle_link import PX4_SITL_PORT_BASE, px4_sitl_endpoint

__all__ = [
    "PX4_SITL_HOME",
    "ONBOARD_PORT_BASE",
    "MOCK_BIND_PORT_BASE",
    "MOCK_KINEMATICS",
    "RunOptions",
    "check_options",
    "mission_home",
    "mock_bind_base",
    "vehicle_endpoints",
]


PX4_SITL_HOME: Final = px4_sitl.DEFAULT_HOME
"""PX4 SITL's default home (lat deg, lon deg, alt m AMSL), used when a mission has no origin."""
ONBOARD_PORT_BASE: Final = PX4_SITL_PORT_BASE
"""PX4 SITL instance k's onboard link sends to this + k (MAVSDK ``udpin://:14540``)."""
MOCK_BIND_PORT_BASE: Final = 14580
"""PX4 SITL instance k's onboard link listens on this + k."""

MOCK_KINEMATICS: Final = ("px4", "ideal")
"""How the mock flies a multicopter: PX4's velocity control and estimator (default), or a perfect
single integrator with exact positions (what ``swarmlink sim`` assumes). A unicycle mission flies
PX4's quadcopter steered as a unicycle (as on PX4 SITL), or the mock's ideal unicycle."""

_MAX_PORT: Final = 65535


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
    px4_params: tuple[str, ...] = ()
    """``NAME=VALUE`` set on every PX4 SITL instance at boot (``--px4-param``)."""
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


def _agent_groups(mission: Mission, options: RunOptions) -> list[list[tuple[str, str, int]]]:
    """``(vehicle id, --mavlink URL, --sysid N)`` of every agent, in mission order, in groups of
    ``vehicles_per_process`` (one agent process per group)."""
    flown = [(vid, url, sysid) for vid, (url, sysid) in zip(mission.ids, vehicle_endpoints(mission, options))]
    k = options.vehicles_per_process
    return [flown[i:i + k] for i in range(0, len(flown), k)]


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


def _loopback(credentials: CredentialLayout | None) -> str:
    """Any free loopback port, on a TLS link when the bus is secure."""
    return "tcp/127.0.0.1:0" if credentials is None else "tls/127.0.0.1:0"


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
    if options.mock_params and options.vehicle_kind != "mock":
        raise RunOptionsError("--mock-param sets parameters of the mock vehicles, and this run has "
                              "none" + (": for PX4 SITL's use --px4-param NAME=VALUE"
                                        if options.px4_sitl is not None else ""))
    if options.px4_params:
        if options.px4_sitl is None:
            raise RunOptionsError("--px4-param sets parameters of PX4 SITL instances: use it with "
                                  "--px4-sitl DIR (the mock's are --mock-param)")
        for text in options.px4_params:
            try:
                px4_sitl.parse_param_assignment(text)
            except ValueError as exc:
                raise RunOptionsError(f"--px4-param: {exc}") from None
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
