"""Mission types: the frozen dataclasses a mission file becomes, and the schema's named values.

This module owns what a validated mission *is*: ``Mission`` and its sections (``Origin``,
``ControlConfig``, ``VehicleSpec``, ``Obstacle``, ``AvoidanceConfig``, ``ConvergenceConfig``,
``NetworkConfig``, ``FailsafeConfig``, ``SecurityConfig``), the values their fields may take
(``SCHEMA_VERSION``, ``KINEMATICS``, ``GRAPH_KINDS``, ``ON_CONVERGED``, ``OFFBOARD_LOSS``; the
tasks are ``swarmlink.control.tasks.TASKS``), and the little geometry the ``Mission`` methods
answer with (what ``planar`` tolerates, ``spheres_met_level``). The control core, the simulator
and the agents consume exactly these names, through ``swarmlink.mission``.

It must not read YAML, check fields or word messages (``swarmlink.mission_schema`` and
``swarmlink.mission_checks`` do), and must import no other ``mission_*`` module: every other part
of mission loading imports this one, so it stands at the bottom. Like all of mission loading it
must not fly, open sockets, look at clocks, log or print. Its ``_`` names are shared with the
other ``mission_*`` modules only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from swarmlink.control.tasks import error_weight

__all__ = [
    "SCHEMA_VERSION",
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
    "spheres_met_level",
]

SCHEMA_VERSION = 1
"""The only value of the top-level ``swarmlink:`` key mission loading reads."""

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

_PLANAR_TOL_M = 1e-9  # "share one down value", allowing for decimal round-off only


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


def spheres_met_level(planar: bool, plane_down_m: float, obstacles: Sequence[Obstacle]) -> bool:
    """Every sphere a vehicle can meet lies centred on the plane it flies in."""
    return planar and all(abs(o.center_ned_m[2] - plane_down_m) <= _PLANAR_TOL_M
                          for o in obstacles)
