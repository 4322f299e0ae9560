"""Mission files: the YAML format (schema version 1), its frozen dataclasses, and preflight checks.

This module owns one concept: turning the text of a mission file into a ``Mission`` that every
later layer (control core, simulator, agents) may trust without checking again. It reads text and
returns values; it must not fly, open sockets, look at clocks, log, or print. Every problem is a
``MissionError`` whose message is ``FILE:LINE: field.path: rule; got VALUE`` (``LINE`` wherever
YAML gives one), and the first problem found is the one raised.

Validation runs in three layers, each reporting the path it is checking:

1. YAML: syntax, and duplicate keys (YAML would silently keep the last one; we refuse). The
   line-keeping loader is ``swarmlink.yaml_lines``.
2. Schema: unknown keys (with the closest known key suggested), required keys, types (a YAML
   boolean such as ``yes`` is not a number), vector lengths, finite numbers, signs, names, ids,
   graph references, MAVLink endpoints (UDP forms only) and system ids (1..254, unique). The generic checks (mapping, number, vector, choice) are
   ``swarmlink.checks``; the fields, their rules and defaults are here.
3. Whole mission: connected graph, distinct neighbouring targets for distance and bearing tasks,
   infinitesimal (distance or bearing) rigidity of the target formation, starts and targets
   outside the obstacles inflated by ``avoidance.margin``, and the sampled-loop number
   ``gain * lambda_max / rate_hz`` (the discrete loop ``p+ = p + (gain / rate_hz) f`` diverges
   at 2 and overshoots from 1). The math lives in ``swarmlink.control.rigidity``.

Softer problems (close starts, a unicycle mission that is not planar, ignored consensus targets,
an overshooting sampled loop, a neighbour staleness below 2 control periods or above 5 s, sysid
245) become ``Mission.warnings``, each shaped like an error message.
"""

from __future__ import annotations

# Still longer than the ~600-line guideline of STYLE.md §2: the schema, its checks and the
# dataclasses they build change together, one schema version at a time. The parts that stand on
# their own already moved out (swarmlink.yaml_lines, swarmlink.checks); the next cut, if it
# grows again, is layer 3 (the whole-mission checks) into a module of its own.

import difflib
import math
import os
import re
from collections.abc import Sequence
import dataclasses
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from swarmlink.control.tasks import TASKS, error_weight  # the schema offers the law's tasks
from swarmlink.control.rigidity import (
    bearing_rigidity_rank,
    connected_components,
    distance_rigidity_rank,
    hessian_max_eigenvalue,
    is_bearing_rigid,
    is_connected,
    is_distance_rigid,
    required_bearing_rank,
    required_distance_rank,
)
from swarmlink.checks import Checker, show, show_vec
from swarmlink.errors import MissionError
from swarmlink.messages import is_valid_id
# The agent's own URL rule, so a mission never names an endpoint the agent cannot open;
# vehicle_link loads no backend (numpy and geo only).
from swarmlink.transport.vehicle_link import MAVLINK_URL_FORMS, mavlink_port, split_mavlink_url
from swarmlink.yaml_lines import LineDict, LineList, load_yaml

__all__ = [
    "SCHEMA_VERSION",
    "TASKS",
    "KINEMATICS",
    "GRAPH_KINDS",
    "ON_CONVERGED",
    "OFFBOARD_LOSS",
    "Vec3",
    "Origin",
    "ControlConfig",
    "VehicleSpec",
    "Obstacle",
    "AvoidanceConfig",
    "ConvergenceConfig",
    "NetworkConfig",
    "FailsafeConfig",
    "SecurityConfig",
    "Mission",
    "load_mission",
    "parse_mission",
    "summarize_mission",
]

SCHEMA_VERSION = 1
"""The only value of the top-level ``swarmlink:`` key this module reads."""

KINEMATICS = ("single_integrator", "unicycle")
"""Vehicle models the control law can drive (paper sections IV and V)."""

GRAPH_KINDS = ("complete", "ring", "path", "star")
"""Named interaction graphs; an explicit ``[[id, id], ...]`` list is the other choice."""

ON_CONVERGED = ("land", "hold")
"""What the swarm does once it has held the converged formation for ``convergence.hold_s``."""

OFFBOARD_LOSS = ("hold", "land", "rtl")
"""What PX4 does when an agent's setpoint stream stops (the agent sets COM_OBL_RC_ACT from it)."""

Vec3 = tuple[float, float, float]
_FloatArray = npt.NDArray[np.float64]
_IntArray = npt.NDArray[np.int64]

_NAME_RE = re.compile(r"[a-z0-9-]+")
_PLANAR_TOL_M = 1e-9  # "share one down value", allowing for decimal round-off only
_COINCIDENT_TOL_M = 1e-6
_MIN_START_SPACING_M = 0.5
_MAX_LISTED = 5  # close-start pairs listed one by one before they are counted
_STALE_MIN_PERIODS = 2  # below this, a single late message makes a neighbour stale
_STALE_MAX_S = 5.0  # above this, a dead neighbour goes unnoticed for long
_FAILSAFE_WORDS = {"hold": "hold", "land": "land", "rtl": "rtl (return to launch)"}
_MAVSDK_GCS_SYSID = 245  # MAVSDK's own (GroundStation) system id


# --------------------------------------------------------------------------------------------
# The dataclasses. The control core and the simulator consume exactly these names.


@dataclass(frozen=True)
class Origin:
    """Geodetic origin of the mission frame (WGS-84)."""

    lat_deg: float
    """Latitude of the origin [deg], in [-90, 90]."""
    lon_deg: float
    """Longitude of the origin [deg], in [-180, 180]."""
    alt_m: float
    """Altitude of the origin above mean sea level [m]."""


@dataclass(frozen=True)
class ControlConfig:
    """The control law: which task, which vehicle model, and its limits."""

    task: str
    """One of ``TASKS``: consensus, relative_position, distance, bearing."""
    kinematics: str
    """One of ``KINEMATICS``: single_integrator or unicycle."""
    gain: float
    """Positive factor multiplying the gradient f_i = -dV/dp_i."""
    max_speed_m_s: float
    """Speed limit nu_max of the saturated law [m/s], > 0."""
    max_yaw_rate_rad_s: float
    """Turn-rate limit of unicycles [rad/s], > 0; unused by single integrators."""
    rate_hz: float
    """Control loop rate [Hz], > 0."""
    velocity_bias_correction: bool = True
    """Add the velocity estimate's bias against the positions' motion to every setpoint, so
    the vehicle truly flies the law's velocity (agent.py ``_send_velocity``)."""


@dataclass(frozen=True)
class VehicleSpec:
    """One vehicle: its id and where it starts and should end up."""

    id: str
    """Unique id matching ``[A-Za-z0-9_-]{1,64}``; a Zenoh key segment."""
    start_ned_m: Vec3
    """Start position [m; mission-frame NED]."""
    target_ned_m: Vec3 | None
    """Place in the desired formation [m; mission-frame NED]; None for consensus."""
    heading_rad: float
    """Start heading [rad from north, clockwise seen from above]; used by unicycles."""
    mavlink_url: str | None = None
    """The agent's MAVLink endpoint to this vehicle, as written: ``udpin://HOST:PORT``,
    ``udpout://HOST:PORT``, ``udp://HOST:PORT``, ``udpin:HOST:PORT`` or ``udpout:HOST:PORT``
    (port 1..65535); None leaves the choice to the launcher."""
    sysid: int | None = None
    """The vehicle's MAVLink system id, 1..254, unique in the mission; None when not given."""


@dataclass(frozen=True)
class Obstacle:
    """A spherical obstacle."""

    center_ned_m: Vec3
    """Centre [m; mission-frame NED]."""
    radius_m: float
    """Radius [m], > 0."""


@dataclass(frozen=True)
class AvoidanceConfig:
    """Obstacle avoidance by bearing blending (paper eq. 6)."""

    trigger_distance_m: float = 3.0
    """Avoidance engages when a vehicle is this close to an obstacle's surface [m], > 0."""
    blend_rate_per_s: float = 3.0
    """Rate k of the blend c(t) = exp(-k (t - t_o)) towards the rim bearing [1/s], > 0."""
    margin_m: float = 0.5
    """Extra clearance added to every obstacle radius [m], >= 0."""
    agent_radius_m: float = 0.0
    """Physical radius of one vehicle [m], >= 0; 0 treats vehicles as points."""
    response_time_s: float = 0.6
    """The vehicle's velocity lag tau [s], >= 0, for the approach cap (control/law.py); PX4
    multicopters: 0.6 (measured on PX4 SITL); 0 turns the cap off (an ideal integrator)."""
    position_error_m: float = 0.3
    """How far a vehicle's position estimate may be off the truth horizontally [m], >= 0; the
    approach cap keeps this much room. PX4 SITL SIH: up to 0.75 m (99th percentile, README
    "What holds on real PX4"); the run summary's ``truth.estimate_error`` measures it."""
    vertical_position_error_m: float | None = None
    """The same for height [m], >= 0; None: ``position_error_m``. GNSS and barometers err more
    in height (SIH: up to 1.2 m); the cap uses the error along the direction to each sphere."""

    @property
    def vertical_error_m(self) -> float:
        """The vertical error bound in force (``position_error_m`` when none is given)."""
        return (self.position_error_m if self.vertical_position_error_m is None
                else self.vertical_position_error_m)


@dataclass(frozen=True)
class ConvergenceConfig:
    """When a mission counts as done."""

    tolerance: float = 0.01
    """Converged when the Lyapunov function V < tolerance (units of V), > 0; derived from
    ``tolerance_m`` when the mission gives that."""
    timeout_s: float = 120.0
    """Give up when not converged after this long [s], > 0."""
    hold_s: float = 2.0
    """How long the swarm holds the converged formation before ``Mission.on_converged`` acts [s],
    >= 0."""
    tolerance_m: float | None = None
    """The tolerance as a formation error [m] (``Mission.formation_error_m``), if given."""


@dataclass(frozen=True)
class NetworkConfig:
    """How agents judge what they hear from their neighbours."""

    stale_after_s: float = 0.5
    """A neighbour whose last state is older than this is stale [s], > 0."""


@dataclass(frozen=True)
class FailsafeConfig:
    """What each vehicle's autopilot does on its own when its agent fails."""

    offboard_loss: str = "hold"
    """One of ``OFFBOARD_LOSS``: hold, land or rtl (return to launch); what PX4 does when the
    agent's setpoint stream stops (the agent sets PX4's COM_OBL_RC_ACT from it)."""


@dataclass(frozen=True)
class SecurityConfig:
    """Who may speak on the swarm bus (README "Security"; ``security/credentials.py``)."""

    credentials: str | None = None
    """The credentials folder (``swarmlink credentials``), relative paths resolved against the
    mission file's folder; None: none named (``swarmlink run`` makes throw-away ones)."""
    required: bool = False
    """True: no session of this swarm runs without valid credentials (an agent, router or run
    without them exits 2); False: an agent without credentials joins a plain bus, warned."""


@dataclass(frozen=True)
class Mission:
    """A fully validated mission. Build it with ``load_mission`` or ``parse_mission``."""

    schema_version: int
    """The file's ``swarmlink:`` value; always ``SCHEMA_VERSION``."""
    name: str
    """Swarm name matching ``[a-z0-9-]+``; names the swarm on the network."""
    origin: Origin | None
    """Geodetic origin of the mission frame, or None when the file gives none."""
    control: ControlConfig
    """The control law and its limits."""
    edges: tuple[tuple[int, int], ...]
    """Undirected edges as index pairs (i, j), i < j, into ``vehicles``; sorted, no duplicates."""
    vehicles: tuple[VehicleSpec, ...]
    """The vehicles, in file order (the order ring, path and star graphs follow)."""
    obstacles: tuple[Obstacle, ...]
    """Spherical obstacles; may be empty."""
    avoidance: AvoidanceConfig
    """Obstacle-avoidance parameters."""
    convergence: ConvergenceConfig
    """Convergence criterion, and how long to hold the formation once converged."""
    on_converged: str = field(default="land", kw_only=True)
    """One of ``ON_CONVERGED``: land or hold, once the formation was held ``convergence.hold_s``."""
    network: NetworkConfig = field(default=NetworkConfig(), kw_only=True)
    """Neighbour staleness."""
    failsafe: FailsafeConfig = field(default=FailsafeConfig(), kw_only=True)
    """Autopilot failsafe settings the agents apply."""
    security: SecurityConfig = field(default=SecurityConfig(), kw_only=True)
    """Credentials of the swarm bus."""
    planar: bool
    """True when all targets (for consensus: all starts) share one down value."""
    source: str
    """The file path as given (or the ``source`` passed to ``parse_mission``)."""
    warnings: tuple[str, ...]
    """Problems that do not stop a flight, each as ``FILE:LINE: field.path: text``."""

    @property
    def ids(self) -> tuple[str, ...]:
        """Vehicle ids in file order."""
        return tuple(v.id for v in self.vehicles)

    def starts_ned_m(self) -> _FloatArray:
        """Start positions: (n, 3) float64 [m; mission-frame NED], a fresh array."""
        return np.array([v.start_ned_m for v in self.vehicles], dtype=np.float64).reshape(-1, 3)

    def plane_down_m(self) -> float | None:
        """The down value a planar mission's vehicles hold [m; mission frame]: that of the
        targets (a consensus mission's starts: its targets are ignored); None in 3-D."""
        if not self.planar:
            return None
        reference = self.starts_ned_m() if self.control.task == "consensus" else self.targets_ned_m()
        return float(reference[0, 2])

    def spheres_met_level(self) -> bool:
        """Every obstacle is centred on the plane the vehicles fly in (``spheres_met_level``)."""
        plane = self.plane_down_m()
        return plane is not None and spheres_met_level(True, plane, self.obstacles)

    def targets_ned_m(self) -> _FloatArray:
        """Targets: (n, 3) float64 [m; mission-frame NED], a fresh array.

        A vehicle without a target (every vehicle of a consensus mission) contributes its start,
        which is where the consensus Hessian is evaluated (it is constant there anyway).
        """
        rows = [v.start_ned_m if v.target_ned_m is None else v.target_ned_m for v in self.vehicles]
        return np.array(rows, dtype=np.float64).reshape(-1, 3)

    def formation_error_m(self, lyapunov: float) -> float:
        """The formation error [m] that V = ``lyapunov`` means: the RMS over edges of how far
        each edge is off (``control.tasks.error_weight``)."""
        weight = error_weight(self.control.task, self.targets_ned_m(), self.edge_array())
        return math.sqrt(max(lyapunov, 0.0) / weight) if weight > 0 else 0.0

    def edge_array(self) -> _IntArray:
        """Edges as an (m, 2) int64 array of vehicle indices, i < j, sorted."""
        return np.array(self.edges, dtype=np.int64).reshape(-1, 2)

    def index_of(self, vehicle_id: str) -> int:
        """Index into ``vehicles`` of the vehicle with this id.

        Raises:
            KeyError: no vehicle has this id.
        """
        for index, vehicle in enumerate(self.vehicles):
            if vehicle.id == vehicle_id:
                return index
        raise KeyError(f"mission {self.name!r} has no vehicle with id {vehicle_id!r}")


# --------------------------------------------------------------------------------------------
# Layer 2: schema checks (layer 1, the YAML loader, is swarmlink.yaml_lines). Each helper gets
# the field path it checks and the line to blame.


@dataclass(frozen=True)
class _VehicleLines:
    item: int
    start: int
    target: int


_TOP_KEYS = ("swarmlink", "name", "origin", "control", "graph", "vehicles", "obstacles",
             "avoidance", "convergence", "on_converged", "network", "failsafe", "security")
_CONTROL_KEYS = ("task", "kinematics", "gain", "max_speed", "max_yaw_rate", "rate_hz",
                 "velocity_bias_correction")
_VEHICLE_KEYS = ("id", "start", "target", "heading", "mavlink", "sysid")
_AVOIDANCE_KEYS = ("trigger_distance", "blend_rate", "margin", "agent_radius", "response_time",
                   "position_error", "vertical_position_error")
_CONVERGENCE_KEYS = ("tolerance", "tolerance_m", "timeout_s", "hold_s")
_NETWORK_KEYS = ("stale_after_s",)
_FAILSAFE_KEYS = ("offboard_loss",)
_SECURITY_KEYS = ("credentials", "required")


def _check_version(ck: Checker, root: LineDict) -> int:
    if "swarmlink" not in root:
        ck.fail(root.line, "swarmlink",
                f"required key is missing; a mission file starts with 'swarmlink: {SCHEMA_VERSION}'"
                " (the schema version)")
    value, line = root["swarmlink"], root.key_lines["swarmlink"]
    if isinstance(value, bool) or not isinstance(value, int):
        ck.fail(line, "swarmlink", f"must be the integer schema version {SCHEMA_VERSION}",
                show(value))
    if value != SCHEMA_VERSION:
        ck.fail(line, "swarmlink",
                f"unsupported schema version; this swarmlink reads version {SCHEMA_VERSION}",
                show(value))
    return value


def _check_origin(ck: Checker, root: LineDict) -> Origin | None:
    m = ck.optional_mapping(root, "origin", ("lat", "lon", "alt"), ("lat", "lon", "alt"))
    if m is None:
        return None
    lat = ck.number(m, "lat", "origin")
    lon = ck.number(m, "lon", "origin")
    if not -90.0 <= lat <= 90.0:
        ck.fail(m.key_lines["lat"], "origin.lat", "must be between -90 and 90 degrees", show(lat))
    if not -180.0 <= lon <= 180.0:
        ck.fail(m.key_lines["lon"], "origin.lon", "must be between -180 and 180 degrees",
                show(lon))
    return Origin(lat_deg=lat, lon_deg=lon, alt_m=ck.number(m, "alt", "origin"))


def _check_control(ck: Checker, root: LineDict) -> ControlConfig:
    m = ck.mapping(root["control"], "control", root.key_lines["control"], _CONTROL_KEYS,
                   ("task", "max_speed"))
    return ControlConfig(
        task=ck.choice(m, "task", "control", TASKS),
        kinematics=ck.choice(m, "kinematics", "control", KINEMATICS, "single_integrator"),
        gain=ck.number(m, "gain", "control", 1.0, positive=True),
        max_speed_m_s=ck.number(m, "max_speed", "control", positive=True),
        max_yaw_rate_rad_s=ck.number(m, "max_yaw_rate", "control", 1.0, positive=True),
        rate_hz=ck.number(m, "rate_hz", "control", 20.0, positive=True),
        velocity_bias_correction=ck.boolean(m, "velocity_bias_correction", "control", True),
    )


def _check_vehicles(
    ck: Checker, root: LineDict, task: str
) -> tuple[list[VehicleSpec], list[_VehicleLines]]:
    items = ck.item_lines(root["vehicles"], "vehicles", root.key_lines["vehicles"],
                          "vehicles (- id: ..., start: [...], target: [...])")
    if len(items) < 2:
        ck.fail(root.key_lines["vehicles"], "vehicles",
                "a formation needs at least 2 vehicles", str(len(items)))
    required = ("id", "start") if task == "consensus" else ("id", "start", "target")
    specs: list[VehicleSpec] = []
    lines: list[_VehicleLines] = []
    first_use: dict[str, int] = {}
    sysid_use: dict[int, tuple[int, int]] = {}  # sysid -> (vehicle index, line)
    ignored_targets: list[int] = []
    for k, item in enumerate(items):
        path = f"vehicles[{k}]"
        m = ck.mapping(item, path, items.item_lines[k], _VEHICLE_KEYS, required)
        vid = ck.string(m, "id", path)
        if not is_valid_id(vid):
            ck.fail(m.key_lines["id"], f"{path}.id",
                    "must match [A-Za-z0-9_-]{1,64} (it becomes a Zenoh key segment)", show(vid))
        if vid in first_use:
            j = first_use[vid]
            ck.fail(m.key_lines["id"], f"{path}.id",
                    f"duplicate id (first used by vehicles[{j}] on line {lines[j].item})",
                    show(vid))
        first_use[vid] = k
        start = ck.vector3(m["start"], f"{path}.start", m.key_lines["start"])
        target: Vec3 | None = None
        if "target" in m:
            target = ck.vector3(m["target"], f"{path}.target", m.key_lines["target"])
            if task == "consensus":
                ignored_targets.append(k)
                target = None
        heading = ck.number(m, "heading", path, 0.0)
        if abs(heading) > 2 * math.pi:
            ck.warn(m.key_lines["heading"], f"{path}.heading",
                    f"{heading:g} rad is more than a full turn; headings are in radians, "
                    "not degrees")
        mavlink_url = _check_mavlink_url(ck, m, path)
        sysid = _check_sysid(ck, m, path)
        if sysid is not None:
            if sysid in sysid_use:
                j, first_line = sysid_use[sysid]
                ck.fail(m.key_lines["sysid"], f"{path}.sysid",
                        f"duplicate sysid (first used by vehicles[{j}] ({specs[j].id}) on line "
                        f"{first_line}); each vehicle needs its own MAVLink system id", show(sysid))
            sysid_use[sysid] = (k, m.key_lines["sysid"])
        specs.append(VehicleSpec(id=vid, start_ned_m=start, target_ned_m=target,
                                 heading_rad=heading, mavlink_url=mavlink_url, sysid=sysid))
        lines.append(_VehicleLines(item=items.item_lines[k], start=m.key_lines["start"],
                                   target=m.key_lines.get("target", m.line)))
    if ignored_targets:
        k = ignored_targets[0]
        ck.warn(lines[k].target, f"vehicles[{k}].target",
                f"ignored: task consensus steers the vehicles to agree, not to targets "
                f"({len(ignored_targets)} of {len(items)} vehicles give one)")
    return specs, lines


def _check_mavlink_url(ck: Checker, m: LineDict, path: str) -> str | None:
    """``vehicles[k].mavlink``: one of the UDP endpoint forms, port 1..65535; None if absent."""
    if m.get("mavlink") is None:
        return None
    url = ck.string(m, "mavlink", path)
    line, where = m.key_lines["mavlink"], f"{path}.mavlink"
    parts = split_mavlink_url(url)
    if parts is None:
        hint = " (serial links are not supported yet)" if url.startswith("serial") else ""
        ck.fail(line, where, "must be a UDP MAVLink endpoint: " + ", ".join(MAVLINK_URL_FORMS)
                + hint, show(url))
    digits = parts[2]
    if mavlink_port(digits) is None:
        ck.fail(line, where, "port must be in 1..65535", f"{int(digits)} in {show(url)}")
    return url


def _check_sysid(ck: Checker, m: LineDict, path: str) -> int | None:
    """``vehicles[k].sysid``: an integer 1..254 (warned at 245); None if absent."""
    if m.get("sysid") is None:
        return None
    value, line, where = m["sysid"], m.key_lines["sysid"], f"{path}.sysid"
    rule = "must be an integer MAVLink system id in 1..254"
    if isinstance(value, bool) or not isinstance(value, int):
        ck.fail(line, where, rule, show(value))
    if value == 0:
        ck.fail(line, where, rule + " (0 addresses every system, and MAVSDK drops it)", "0")
    if value == 255:
        ck.fail(line, where, rule + " (255 is the ground stations' id by convention)", "255")
    if not 1 <= value <= 254:
        ck.fail(line, where, rule, show(value))
    if value == _MAVSDK_GCS_SYSID:
        ck.warn(line, where, f"sysid {value} is MAVSDK's own (ground station) system id, so a "
                "MAVSDK link would take this vehicle's messages for its own; choose another id")
    return value


def _named_edges(kind: str, n: int) -> set[tuple[int, int]]:
    if kind == "complete":
        return {(i, j) for i in range(n) for j in range(i + 1, n)}
    if kind == "path":
        return {(i, i + 1) for i in range(n - 1)}
    if kind == "ring":
        return {(i, i + 1) for i in range(n - 1)} | ({(0, n - 1)} if n > 2 else set())
    return {(0, j) for j in range(1, n)}  # star


def _check_graph(ck: Checker, root: LineDict, ids: Sequence[str]) -> tuple[tuple[int, int], ...]:
    value, line = root["graph"], root.key_lines["graph"]
    if isinstance(value, str):
        if value not in GRAPH_KINDS:
            close = difflib.get_close_matches(value, GRAPH_KINDS, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            ck.fail(line, "graph", "must be one of " + ", ".join(GRAPH_KINDS)
                    + ", or a list of [id, id] pairs", show(value) + hint)
        return tuple(sorted(_named_edges(value, len(ids))))
    if not isinstance(value, LineList):
        ck.fail(line, "graph", "must be one of " + ", ".join(GRAPH_KINDS)
                + ", or a list of [id, id] pairs", show(value))
    if not value:
        ck.fail(line, "graph", "must list at least one [id, id] edge", "[]")
    index = {vid: i for i, vid in enumerate(ids)}
    seen: dict[tuple[int, int], int] = {}
    for k, pair in enumerate(value):
        path, pair_line = f"graph[{k}]", value.item_lines[k]
        if not isinstance(pair, LineList) or len(pair) != 2:
            ck.fail(pair_line, path, "must be a pair of vehicle ids [id, id]", show(pair))
        ends: list[int] = []
        for j, vid in enumerate(pair):
            if not isinstance(vid, str):
                ck.fail(pair.item_lines[j], f"{path}[{j}]",
                        "must be a vehicle id (a string; quote ids that look like numbers)",
                        show(vid))
            if vid not in index:
                close = difflib.get_close_matches(vid, ids, n=1)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                ck.fail(pair.item_lines[j], f"{path}[{j}]",
                        f"unknown vehicle id{hint} (vehicles are {_abbreviate(ids)})",
                        show(vid))
            ends.append(index[vid])
        if ends[0] == ends[1]:
            ck.fail(pair_line, path, "self-loop; an edge must join two different vehicles",
                    show(pair))
        edge = (min(ends), max(ends))
        if edge in seen:
            ck.fail(pair_line, path,
                    f"duplicate edge (same vehicles as graph[{seen[edge]}] on line "
                    f"{value.item_lines[seen[edge]]}); list each edge once", show(pair))
        seen[edge] = k
    return tuple(sorted(seen))


def _check_obstacles(ck: Checker, root: LineDict) -> tuple[list[Obstacle], list[int]]:
    if root.get("obstacles") is None:
        return [], []
    items = ck.item_lines(root["obstacles"], "obstacles", root.key_lines["obstacles"],
                          "obstacles ({center: [...], radius: ...})")
    obstacles = []
    for k, item in enumerate(items):
        path = f"obstacles[{k}]"
        m = ck.mapping(item, path, items.item_lines[k], ("center", "radius"),
                       ("center", "radius"))
        center = ck.vector3(m["center"], f"{path}.center", m.key_lines["center"])
        obstacles.append(Obstacle(center_ned_m=center,
                                  radius_m=ck.number(m, "radius", path, positive=True)))
    return obstacles, list(items.item_lines)


def governing_error_m(avoidance: AvoidanceConfig, *, level: bool) -> float:
    """The position error a sphere can be approached with: the horizontal one when every
    sphere is met level (a planar mission whose obstacles are centred on its plane: the
    direction to each centre has no down part), else the larger of the two."""
    if level:
        return avoidance.position_error_m
    return max(avoidance.position_error_m, avoidance.vertical_error_m)


def needed_margin_m(control: ControlConfig, avoidance: AvoidanceConfig, *,
                    level: bool = False) -> float:
    """The margin a mission needs: the position error (``governing_error_m``), plus one
    control step at max_speed (the distance a vehicle covers before the law sees it has
    crossed into the margin)."""
    return governing_error_m(avoidance, level=level) + control.max_speed_m_s / control.rate_hz


def spheres_met_level(planar: bool, plane_down_m: float, obstacles: Sequence[Obstacle]) -> bool:
    """Every sphere a vehicle can meet lies centred on the plane it flies in."""
    return planar and all(abs(o.center_ned_m[2] - plane_down_m) <= _PLANAR_TOL_M
                          for o in obstacles)


def _check_margin_step(ck: Checker, root: LineDict, control: ControlConfig,
                       avoidance: AvoidanceConfig, has_obstacles: bool, level: bool) -> None:
    """Warn when the margin is thinner than the position error plus one sampled step."""
    if not has_obstacles and avoidance.agent_radius_m <= 0:
        return
    step = control.max_speed_m_s / control.rate_hz
    needed = needed_margin_m(control, avoidance, level=level)
    if avoidance.margin_m >= needed:
        return
    section = root.get("avoidance")
    if isinstance(section, LineDict) and "margin" in section.key_lines:
        line = section.key_lines["margin"]
    else:
        line = root.key_lines.get("avoidance", root.key_lines.get("control", 1))
    ck.warn(line, "avoidance.margin",
            f"{avoidance.margin_m:g} m is less than this mission needs: avoidance."
            f"{_error_name(avoidance, level)} "
            f"{governing_error_m(avoidance, level=level):g} m + one control step "
            f"(max_speed/rate_hz = {step:.3g} m) = {needed:.3g} m, so a vehicle whose estimate "
            f"is that far off may touch an obstacle; raise margin to {needed:.3g} m, or lower "
            f"max_speed or {_error_name(avoidance, level)}")


def _error_name(avoidance: AvoidanceConfig, level: bool) -> str:
    """The key that sets ``governing_error_m``."""
    return ("vertical_position_error" if not level
            and avoidance.vertical_error_m > avoidance.position_error_m else "position_error")


def _check_avoidance(ck: Checker, root: LineDict) -> AvoidanceConfig:
    m = ck.optional_mapping(root, "avoidance", _AVOIDANCE_KEYS)
    if m is None:
        return AvoidanceConfig()
    d = AvoidanceConfig()
    return AvoidanceConfig(
        trigger_distance_m=ck.number(m, "trigger_distance", "avoidance", d.trigger_distance_m,
                                     positive=True),
        blend_rate_per_s=ck.number(m, "blend_rate", "avoidance", d.blend_rate_per_s,
                                   positive=True),
        margin_m=ck.number(m, "margin", "avoidance", d.margin_m, nonneg=True),
        agent_radius_m=ck.number(m, "agent_radius", "avoidance", d.agent_radius_m, nonneg=True),
        response_time_s=ck.number(m, "response_time", "avoidance", d.response_time_s,
                                  nonneg=True),
        position_error_m=ck.number(m, "position_error", "avoidance", d.position_error_m,
                                   nonneg=True),
        vertical_position_error_m=(ck.number(m, "vertical_position_error", "avoidance",
                                             nonneg=True)
                                   if "vertical_position_error" in m else None),
    )


def _check_convergence(ck: Checker, root: LineDict) -> ConvergenceConfig:
    m = ck.optional_mapping(root, "convergence", _CONVERGENCE_KEYS)
    if m is None:
        return ConvergenceConfig()
    d = ConvergenceConfig()
    if "tolerance" in m and "tolerance_m" in m:
        ck.fail(m.key_lines["tolerance_m"], "convergence.tolerance_m",
                "give the tolerance once: as tolerance (units of V) or as tolerance_m (metres "
                "of formation error), not both", show(m["tolerance_m"]))
    tolerance_m = (ck.number(m, "tolerance_m", "convergence", positive=True)
                   if "tolerance_m" in m else None)
    return ConvergenceConfig(
        tolerance=ck.number(m, "tolerance", "convergence", d.tolerance, positive=True),
        timeout_s=ck.number(m, "timeout_s", "convergence", d.timeout_s, positive=True),
        hold_s=ck.number(m, "hold_s", "convergence", d.hold_s, nonneg=True),
        tolerance_m=tolerance_m,
    )


def _check_network(ck: Checker, root: LineDict, control: ControlConfig) -> NetworkConfig:
    m = ck.optional_mapping(root, "network", _NETWORK_KEYS)
    d = NetworkConfig()
    if m is None or "stale_after_s" not in m:
        network = d
    else:
        network = NetworkConfig(stale_after_s=ck.number(m, "stale_after_s", "network",
                                                        positive=True))
    stale = network.stale_after_s
    if m is not None and "stale_after_s" in m:
        line, given = m.key_lines["stale_after_s"], f"{stale:g} s"
    else:  # the default, judged against the rate the file sets
        cm: LineDict = root["control"]
        line = cm.key_lines.get("rate_hz", root.key_lines["control"])
        given = f"{stale:g} s (the default)"
    periods = _STALE_MIN_PERIODS / control.rate_hz
    if stale < periods:
        ck.warn(line, "network.stale_after_s",
                f"{given} is less than {_STALE_MIN_PERIODS} control periods "
                f"({_STALE_MIN_PERIODS}/rate_hz = {periods:.3g} s), so a single late message "
                f"would make a neighbour stale; raise it to at least {periods:.3g} s "
                "(or raise control.rate_hz)")
    if stale > _STALE_MAX_S:
        ck.warn(line, "network.stale_after_s",
                f"{given} is more than {_STALE_MAX_S:g} s, so a dead neighbour would go "
                "unnoticed for long; lower it")
    return network


def _check_failsafe(ck: Checker, root: LineDict) -> FailsafeConfig:
    m = ck.optional_mapping(root, "failsafe", _FAILSAFE_KEYS)
    if m is None:
        return FailsafeConfig()
    d = FailsafeConfig()
    return FailsafeConfig(
        offboard_loss=ck.choice(m, "offboard_loss", "failsafe", OFFBOARD_LOSS, d.offboard_loss))


def _check_security(ck: Checker, root: LineDict, source: str) -> SecurityConfig:
    m = ck.optional_mapping(root, "security", _SECURITY_KEYS)
    if m is None:
        return SecurityConfig()
    credentials = None
    if m.get("credentials") is not None:
        folder = ck.string(m, "credentials", "security")
        if not folder.strip():
            ck.fail(m.key_lines["credentials"], "security.credentials",
                    "must name a folder (made by 'swarmlink credentials MISSION --out DIR')",
                    show(folder))
        credentials = os.path.join(os.path.dirname(source), os.path.expanduser(folder))
    # Naming credentials asks for them: a vehicle that cannot find its files must not quietly
    # join a plain bus.
    required = ck.boolean(m, "required", "security", default=credentials is not None)
    return SecurityConfig(credentials=credentials, required=required)


# --------------------------------------------------------------------------------------------
# Layer 3: whole-mission checks.


#: gain*lambda_max*(response_time + 1/rate_hz) from which ``validate`` warns. The stiffest mode
#: of the flow, K = gain*lambda_max, behind a first-order lag tau (PX4's response, plus one
#: control period) is tau s^2 + s + K = 0: damping ratio 1 / (2 sqrt(K tau)), 0.22 here. The
#: limit is where the measurements put it, on the PX4-like mock: a 10-vehicle relative-position
#: ring (lambda_max 4, tau 0.65 s) held its formation with commands of 0.10, 0.16 and 0.35 m/s
#: (median, last 10 s) at 1.3, 2.6 and 3.9, and flew a limit cycle at max_speed (2 m/s) for
#: over two minutes at 5.2; paper-fig5's unicycles (4.87) converge in 4.5-5.5 s, and on PX4
#: SITL a lower gain (3.9) did not make them faster (12.5-20.4 s against 8.1-17.3 s).
LAGGED_LOOP_RINGS = 5.0


def lagged_damping_ratio(lagged_loop: float) -> float:
    """The damping ratio of the flow's stiffest mode behind the vehicle's lag, from
    K tau = gain*lambda_max*(response_time + 1/rate_hz) (``LAGGED_LOOP_RINGS``)."""
    return 1.0 / (2.0 * math.sqrt(lagged_loop)) if lagged_loop > 0 else math.inf


def _lagged_line(m: Mission, lam: float) -> str:
    """What the vehicles' lag does to the flow's stiffest mode, in the preflight summary."""
    a, c = m.avoidance, m.control
    if a.response_time_s <= 0:
        return "lagged loop: none (response_time 0)"
    lagged = c.gain * lam * (a.response_time_s + 1.0 / c.rate_hz)
    verdict = "rings" if lagged >= LAGGED_LOOP_RINGS else "settles"
    return (f"lagged loop: gain*lambda_max*(response_time + 1/rate_hz) = {lagged:.3g} "
            f"({verdict}; damping ratio {lagged_damping_ratio(lagged):.2f}; rings from "
            f"{LAGGED_LOOP_RINGS:g})")


def _approach_line(m: Mission) -> str:
    """What the approach cap means for this mission, in the preflight summary."""
    a, c = m.avoidance, m.control
    if a.response_time_s <= 0:
        return ("approach: no cap (response_time 0: vehicles taken to follow setpoints at once; "
                "real multicopters lag about 0.6 s)")
    horizon_s = 4.0 * (a.response_time_s + 1.0 / c.rate_hz)
    level = m.spheres_met_level()
    error = governing_error_m(a, level=level)
    slow_m = horizon_s * c.max_speed_m_s + error
    errors = (f"{a.position_error_m:g} m" if a.vertical_error_m == a.position_error_m else
              f"{a.position_error_m:g} m horizontally, {a.vertical_error_m:g} m vertically")
    return (f"approach: speed toward an obstacle <= (room - {errors}) / "
            f"{horizon_s:.3g} s (response time {a.response_time_s:g} s): slows from "
            f"{slow_m:.3g} m of its surface at max_speed; margin {a.margin_m:g} m, needs "
            f"{needed_margin_m(c, a, level=level):.3g} m (position error + one control step)")


def _security_line(sec: SecurityConfig) -> str:
    """What the bus's security means for this mission (the files are checked by the CLI)."""
    if sec.credentials is None:
        return ("security: no credentials named: 'swarmlink run' makes throw-away ones for its "
                "run; an agent " + ("refuses to fly without --credentials" if sec.required
                                    else "without --credentials joins a plain, open bus"))
    return (f"security: mutual TLS with the credentials in {sec.credentials}"
            + ("; required" if sec.required else "; not required (agents without them join "
               "a plain bus)"))


def _abbreviate(ids: Sequence[str], limit: int = 8) -> str:
    if len(ids) <= limit:
        return ", ".join(ids)
    return ", ".join([*ids[:3], "...", *ids[-2:]])


def _count(k: int, noun: str) -> str:
    return f"{k} {noun}" if k == 1 else f"{k} {noun}s"


def close_pairs(points: _FloatArray, within_m: float) -> list[tuple[int, int, float]]:
    """Every pair (i, j, distance), i < j, of ``points`` (n, 3) closer than ``within_m``, in
    (i, j) order. A sweep along the axis the points spread most on: only pairs within
    ``within_m`` on that axis are measured, so a swarm costs O(n log n) unless its vehicles
    crowd into one slab that thin."""
    n = len(points)
    if n < 2:
        return []
    axis = int(np.argmax(np.ptp(points, axis=0)))
    order = np.argsort(points[:, axis], kind="stable")
    along = points[order, axis]
    reach = np.searchsorted(along, along + within_m, side="left")  # candidates: order[a+1:reach[a]]
    counts = np.maximum(reach - np.arange(n) - 1, 0)
    if not counts.sum():
        return []
    a = np.repeat(np.arange(n), counts)
    b = a + 1 + (np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts))
    i, j = order[a], order[b]
    gap = np.linalg.norm(points[i] - points[j], axis=1)
    keep = gap < within_m
    i, j, gap = np.minimum(i, j)[keep], np.maximum(i, j)[keep], gap[keep]
    first = np.lexsort((j, i))
    return [(int(i[k]), int(j[k]), float(gap[k])) for k in first]


def _check_formation(
    ck: Checker, root: LineDict, control: ControlConfig, specs: Sequence[VehicleSpec],
    lines: Sequence[_VehicleLines], edges: tuple[tuple[int, int], ...],
    obstacles: Sequence[Obstacle], obstacle_lines: Sequence[int], avoidance: AvoidanceConfig,
) -> bool:
    """Run the whole-mission checks in order; return ``planar``."""
    n, task = len(specs), control.task
    ids = [v.id for v in specs]
    graph_line = root.key_lines["graph"]
    edge_array = np.array(edges, dtype=np.int64).reshape(-1, 2)
    starts = np.array([v.start_ned_m for v in specs], dtype=np.float64)
    if task == "consensus":
        pos = starts
    else:
        pos = np.array([v.target_ned_m for v in specs], dtype=np.float64)
    planar = bool(np.ptp(pos[:, 2]) <= _PLANAR_TOL_M)
    got_edges = f"{_count(len(edges), 'edge')} over {_count(n, 'vehicle')}"

    if not is_connected(n, edge_array):
        parts = connected_components(n, edge_array)
        shown = " | ".join("{" + _abbreviate([ids[i] for i in part], 4) + "}"
                           for part in parts[:4])
        more = f" | ... ({len(parts)} parts)" if len(parts) > 4 else ""
        ck.fail(graph_line, "graph",
                f"the graph is disconnected: {shown}{more}; every vehicle must be linked, "
                "directly or through others, to every other", got_edges)

    if task in ("distance", "bearing"):
        for i, j in edges:
            if np.linalg.norm(pos[i] - pos[j]) < _COINCIDENT_TOL_M:
                ck.fail(lines[j].target, f"vehicles[{j}].target",
                        f"coincides with the target of vehicles[{i}] ({ids[i]}), and the graph "
                        f"joins them; a {task} formation needs distinct targets for neighbours",
                        show_vec(pos[j]))
        d = 2 if planar else 3
        flat = pos[:, :d]
        if task == "distance" and not is_distance_rigid(flat, edge_array):
            ck.fail(graph_line, "graph",
                    f"distance formation is not infinitesimally rigid in {d}-D "
                    f"(rank {distance_rigidity_rank(flat, edge_array)} of "
                    f"{required_distance_rank(n, d)} needed); add edges or change targets",
                    got_edges)
        if task == "bearing" and not is_bearing_rigid(flat, edge_array):
            ck.fail(graph_line, "graph",
                    f"bearing formation is not infinitesimally bearing rigid in {d}-D "
                    f"(rank {bearing_rigidity_rank(flat, edge_array)} of "
                    f"{required_bearing_rank(n, d)} needed); add edges or change targets",
                    got_edges)

    if obstacles:
        centres = np.array([o.center_ned_m for o in obstacles], dtype=np.float64)
        keep_out = np.array([o.radius_m for o in obstacles]) + avoidance.margin_m
        # places[k, 0] is the start of vehicle k, places[k, 1] its target (NaN when ignored).
        places = np.stack([starts, starts * np.nan if task == "consensus" else pos], axis=1)
        gaps = np.linalg.norm(places[:, :, None, :] - centres[None, None, :, :], axis=3)
        inside = np.argwhere(gaps < keep_out)  # row-major: first vehicle, start before target
        if len(inside):
            k, which, o = (int(x) for x in inside[0])
            what = ("start", "target")[which]
            obstacle = obstacles[o]
            ck.fail((lines[k].start, lines[k].target)[which], f"vehicles[{k}].{what}",
                    f"is inside obstacles[{o}] (line {obstacle_lines[o]}: centre "
                    f"{show_vec(obstacle.center_ned_m)}, radius {obstacle.radius_m:g} m "
                    f"+ avoidance.margin {avoidance.margin_m:g} m = {keep_out[o]:g} m); move it out",
                    f"{gaps[k, which, o]:.3g} m from the centre")

    lam = hessian_max_eigenvalue(task, pos, edge_array, planar)
    loop = control.gain * lam / control.rate_hz
    cm: LineDict = root["control"]
    gain_line = cm.key_lines.get("gain", root.key_lines["control"])
    said = (f"gain*lambda_max/rate_hz = {control.gain:g}*{lam:.4g}/{control.rate_hz:g} "
            f"= {loop:.3g}")
    fix = (f"for a monotone approach (below 1) lower gain under {control.rate_hz / lam:.3g} "
           f"or raise rate_hz over {control.gain * lam:.3g}") if lam > 0 else ""
    if loop >= 2.0:
        ck.fail(gain_line, "control.gain",
                f"the sampled control loop diverges: {said} >= 2; {fix}", f"gain {control.gain:g}")
    if loop >= 1.0:
        ck.warn(gain_line, "control.gain",
                f"the sampled control loop overshoots: {said} >= 1, so vehicles oscillate "
                f"about the target before settling; {fix}")
    lag_s = avoidance.response_time_s + 1.0 / control.rate_hz
    lagged = control.gain * lam * lag_s
    if avoidance.response_time_s > 0 and lagged >= LAGGED_LOOP_RINGS:
        ck.warn(gain_line, "control.gain",
                f"on vehicles that lag their setpoints by avoidance.response_time the formation "
                f"rings about its target: gain*lambda_max*(response_time + 1/rate_hz) = "
                f"{control.gain:g}*{lam:.4g}*{lag_s:.3g} = {lagged:.3g} >= {LAGGED_LOOP_RINGS:g} "
                f"(damping ratio {lagged_damping_ratio(lagged):.2f}; on the PX4-like mock a "
                f"ring at 5.2 flew a limit cycle at max_speed); to settle, lower gain under "
                f"{LAGGED_LOOP_RINGS / (lam * lag_s):.3g}")

    spacing = max(_MIN_START_SPACING_M, 2.0 * avoidance.agent_radius_m)
    close = close_pairs(starts, spacing)
    for i, j, gap in close[:_MAX_LISTED]:
        why = (f"closer than 2*avoidance.agent_radius = {2 * avoidance.agent_radius_m:g} m, "
               "so the vehicles overlap" if gap < 2 * avoidance.agent_radius_m
               else f"closer than {_MIN_START_SPACING_M:g} m")
        ck.warn(lines[j].start, f"vehicles[{j}].start",
                f"{gap:.3g} m from the start of vehicles[{i}] ({ids[i]}); {why}")
    if len(close) > _MAX_LISTED:
        ck.warn(lines[close[_MAX_LISTED][1]].start, "vehicles",
                f"{len(close) - _MAX_LISTED} more pairs of starts closer than {spacing:g} m")

    if control.kinematics == "unicycle" and not planar:
        where = "starts" if task == "consensus" else "targets"
        ck.warn(root.key_lines["vehicles"], "vehicles",
                f"unicycle mission is not planar (the {where} have different down values); "
                "unicycles steer in the horizontal plane only, and down is flown as a plain "
                "integrator")
    return planar


# --------------------------------------------------------------------------------------------
# The public API.


def parse_mission(text: str, source: str) -> Mission:
    """Parse and validate a mission from YAML text.

    Args:
        text: the YAML text of a mission file (schema version 1).
        source: where the text came from; it starts every message and becomes ``Mission.source``.

    Returns:
        The validated mission, with defaults applied and warnings attached.

    Raises:
        MissionError: the first problem, as ``SOURCE:LINE: field.path: rule; got VALUE``.
    """
    data = load_yaml(text, source)
    ck = Checker(source)
    if not isinstance(data, LineDict):
        got = "an empty file" if data is None else show(data)
        ck.fail(getattr(data, "line", 1), "mission",
                f"must be a mapping that starts with 'swarmlink: {SCHEMA_VERSION}'", got)
    version = _check_version(ck, data)
    root = ck.mapping(data, "", data.line, _TOP_KEYS, ("name", "control", "graph", "vehicles"))
    name = ck.string(root, "name", "")
    if not _NAME_RE.fullmatch(name):
        ck.fail(root.key_lines["name"], "name", "must match [a-z0-9-]+ (lowercase letters, "
                "digits and '-'; it names the swarm on the network)", show(name))
    origin = _check_origin(ck, root)
    control = _check_control(ck, root)
    specs, lines = _check_vehicles(ck, root, control.task)
    edges = _check_graph(ck, root, [v.id for v in specs])
    obstacles, obstacle_lines = _check_obstacles(ck, root)
    avoidance = _check_avoidance(ck, root)
    convergence = _check_convergence(ck, root)
    on_converged = ck.choice(root, "on_converged", "", ON_CONVERGED, "land")
    network = _check_network(ck, root, control)
    failsafe = _check_failsafe(ck, root)
    security = _check_security(ck, root, source)
    planar = _check_formation(ck, root, control, specs, lines, edges, obstacles, obstacle_lines,
                              avoidance)
    # The plane the law holds (control.params.law_params): the targets', or a consensus
    # mission's starts.
    plane_ref = specs[0].start_ned_m if control.task == "consensus" or specs[0].target_ned_m \
        is None else specs[0].target_ned_m
    plane_down_m = float(plane_ref[2])
    _check_margin_step(ck, root, control, avoidance, bool(obstacles),
                       spheres_met_level(planar, plane_down_m, obstacles))
    if convergence.tolerance_m is not None:
        targets = [v.start_ned_m if v.target_ned_m is None else v.target_ned_m for v in specs]
        weight = error_weight(control.task, np.array(targets, dtype=np.float64),
                              np.array(edges, dtype=np.int64).reshape(-1, 2))
        convergence = dataclasses.replace(convergence,
                                          tolerance=weight * convergence.tolerance_m ** 2)
    return Mission(
        schema_version=version, name=name, origin=origin, control=control, edges=edges,
        vehicles=tuple(specs), obstacles=tuple(obstacles), avoidance=avoidance,
        convergence=convergence, on_converged=on_converged, network=network, failsafe=failsafe,
        security=security, planar=planar, source=source, warnings=tuple(ck.warnings),
    )


def load_mission(path: str | os.PathLike[str]) -> Mission:
    """Read, parse and validate a mission file.

    Args:
        path: the mission file (YAML, UTF-8). Messages and ``Mission.source`` use it as given.

    Returns:
        The validated mission.

    Raises:
        MissionError: the file cannot be read, or the first problem found in it.
    """
    source = os.fspath(path)
    try:
        with open(source, "rb") as stream:
            raw = stream.read()
    except FileNotFoundError as exc:
        raise MissionError(f"{source}: cannot read mission file: no such file") from exc
    except IsADirectoryError as exc:
        raise MissionError(f"{source}: cannot read mission file: it is a directory") from exc
    except OSError as exc:
        reason = (exc.strerror or str(exc)).lower()
        raise MissionError(f"{source}: cannot read mission file: {reason}") from exc
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise MissionError(f"{source}:{line}: yaml: not UTF-8 text (byte {raw[exc.start]:#04x} "
                           f"at offset {exc.start})") from exc
    return parse_mission(text, source)


def summarize_mission(m: Mission) -> list[str]:
    """The lines of a short preflight summary, as ``swarmlink validate`` prints them.

    Args:
        m: a validated mission.

    Returns:
        Lines without newlines: name, vehicles, task and kinematics, graph, frame, origin,
        limits, obstacles, avoidance, convergence, what happens once converged, network
        staleness, the offboard-loss failsafe, MAVLink endpoints, the sampled-loop number, then
        every warning prefixed ``warning:``.
    """
    c, a, v = m.control, m.avoidance, m.convergence
    n = len(m.vehicles)
    kind = next((k for k in GRAPH_KINDS if set(m.edges) == _named_edges(k, n)), "explicit list")
    pos = m.targets_ned_m()
    where = "starts" if c.task == "consensus" else "targets"
    if m.planar:
        frame = f"frame: planar (all {where} at down {pos[0, 2]:.10g} m)"
    else:
        frame = f"frame: 3-D ({where} span down {pos[:, 2].min():.10g} .. {pos[:, 2].max():.10g} m)"
    if m.origin is None:
        origin = ("origin: none: swarmlink run puts the frame's 0 at PX4 SITL's default home "
                  "for its mock and PX4 SITL vehicles; real vehicles (--no-mock, swarmlink "
                  "agent) refuse to fly without origin or --origin")
    else:
        o = m.origin
        origin = f"origin: lat {o.lat_deg:.10g} deg, lon {o.lon_deg:.10g} deg, alt {o.alt_m:.10g} m"
    limits = (f"limits: max speed {c.max_speed_m_s:g} m/s, gain {c.gain:g}, "
              f"control rate {c.rate_hz:g} Hz")
    if c.kinematics == "unicycle":
        limits += f", max yaw rate {c.max_yaw_rate_rad_s:g} rad/s"
    if not m.obstacles:
        obstacles = "obstacles: none"
    else:
        shown = "; ".join(f"radius {o.radius_m:g} m at {show_vec(o.center_ned_m)}"
                          for o in m.obstacles[:3])
        more = f"; ... ({len(m.obstacles) - 3} more)" if len(m.obstacles) > 3 else ""
        obstacles = f"obstacles: {len(m.obstacles)} ({shown}{more})"
    then = "land" if m.on_converged == "land" else "hold until stopped"
    stale = m.network.stale_after_s
    linked = [x for x in m.vehicles if x.mavlink_url is not None or x.sysid is not None]
    if not linked:
        mavlink = "mavlink: no vehicle sets mavlink or sysid (the launcher's defaults)"
    else:
        shown = "; ".join(f"{x.id} {x.mavlink_url or 'default endpoint'}"
                          + ("" if x.sysid is None else f" sysid {x.sysid}") for x in linked[:3])
        more = f"; ... ({len(linked) - 3} more)" if len(linked) > 3 else ""
        mavlink = f"mavlink: {len(linked)} of {n} vehicles set ({shown}{more})"
    lam = hessian_max_eigenvalue(c.task, pos, m.edge_array(), m.planar)
    loop = c.gain * lam / c.rate_hz
    verdict = "diverges" if loop >= 2 else "overshoots" if loop >= 1 else "stable"
    return [
        f"mission: {m.name} (schema {m.schema_version}, {m.source})",
        f"vehicles: {n} ({_abbreviate(m.ids)})",
        f"task: {c.task}; kinematics: {c.kinematics}",
        f"graph: {kind}, {len(m.edges)} edges",
        frame,
        origin,
        limits,
        obstacles,
        f"avoidance: trigger distance {a.trigger_distance_m:g} m, blend rate "
        f"{a.blend_rate_per_s:g} /s, margin {a.margin_m:g} m, agent radius {a.agent_radius_m:g} m",
        _approach_line(m),
        f"convergence: V < {v.tolerance:.4g} (a formation error of "
        f"{m.formation_error_m(v.tolerance):.3g} m"
        + (f", convergence.tolerance_m {v.tolerance_m:g}" if v.tolerance_m is not None else "")
        + f") within {v.timeout_s:g} s",
        f"on converged: hold the formation {v.hold_s:g} s, then {then}",
        f"network: a neighbour is stale after {stale:g} s "
        f"({stale * c.rate_hz:.3g} control periods)",
        f"failsafe: on offboard loss PX4 does {_FAILSAFE_WORDS[m.failsafe.offboard_loss]} "
        "(COM_OBL_RC_ACT)",
        _security_line(m.security),
        mavlink,
        f"sampled loop: gain*lambda_max/rate_hz = {loop:.3g} ({verdict}; lambda_max "
        f"{lam:.4g}; oscillates from 1, diverges from 2)",
        _lagged_line(m, lam),
        *(f"warning: {w}" for w in m.warnings),
    ]
