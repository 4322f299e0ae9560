"""How one agent is started: ``AgentOptions`` (the command line of ``swarmlink agent``) and
the rules that fill in what it leaves out: the vehicle's MAVLink endpoint and system id (flag,
else mission, else PX4 SITL instance k's default) and the mission frame's origin (flag, else
mission, else PX4 SITL's default home, ``DEFAULT_ORIGIN``).

Rules: pure; no I/O, no clock, no logging. It decides what to connect to and never connects
(``agent_runner.open_vehicle_link`` does); it must not import the agent's other modules.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from .mission import Mission
from .phases import AgentTimeouts
from .px4_sitl import DEFAULT_HOME
from .transport.vehicle_link import px4_sitl_endpoint

if TYPE_CHECKING:  # a plain bus does not load the certificate code
    from .transport.zenoh_security import BusSecurity

__all__ = ["DEFAULT_ORIGIN", "AgentOptions", "mission_origin", "resolve_vehicle_endpoint"]

DEFAULT_ORIGIN = DEFAULT_HOME
"""Mission origin [deg, deg, m AMSL] when a mission names none: PX4 SITL's default home."""


@dataclass(frozen=True)
class AgentOptions:
    """How ``run_agent`` connects: the command line of ``swarmlink agent``."""

    vehicle_id: str
    backend: str = "pymavlink"
    """``pymavlink`` (default) or ``mavsdk``."""
    mavlink_url: str | None = None
    """None: the mission's ``mavlink`` for the vehicle, else PX4 SITL instance k's default."""
    sysid: int | None = None
    """None: the mission's ``sysid`` for the vehicle, else k + 1 (PX4 SITL)."""
    origin: tuple[float, float, float] | None = None
    """Overrides the mission origin (the launcher passes the mock's home)."""
    zenoh_connect: tuple[str, ...] = ()
    zenoh_listen: tuple[str, ...] = ()
    zenoh_config: str | None = None
    security: BusSecurity | None = None
    """Who this vehicle is on a secure bus (``transport/zenoh_security.resolve_security``);
    None: a plain bus."""
    timeouts: AgentTimeouts = AgentTimeouts()
    flight_log_dir: Path | None = None
    """Write ``flight-<id>.csv`` here (flight_log.py); None: no flight log."""
    epoch_s: float = 0.0
    """The flight log's t counts from this ``time.monotonic()`` (the launcher's start)."""
    land_only: bool = False
    """Connect, then land the vehicle (if airborne) and disarm it; fly no formation."""
    trim_streams: bool = False
    """pymavlink backend: turn off the onboard streams the agent does not read
    (``mavlink_link.UNREAD_STREAMS``); only where the link is the agent's alone."""


def resolve_vehicle_endpoint(mission: Mission, options: AgentOptions) -> tuple[str, int]:
    """The MAVLink URL and system id the agent uses: flag, else mission, else PX4 SITL default."""
    index = mission.index_of(options.vehicle_id)
    spec = mission.vehicles[index]
    url = options.mavlink_url or spec.mavlink_url
    sysid = options.sysid if options.sysid is not None else spec.sysid
    if not url or sysid is None:
        # Only then: px4_sitl_endpoint refuses instances past the sysid range.
        default_endpoint, default_sysid = px4_sitl_endpoint(index)
        url = url or default_endpoint.url
        sysid = default_sysid if sysid is None else sysid
    return url, sysid


def mission_origin(mission: Mission, options: AgentOptions) -> tuple[float, float, float]:
    """The origin of the mission frame: the flag, the mission's, or PX4 SITL's default home."""
    if options.origin is not None:
        return options.origin
    if mission.origin is not None:
        return (mission.origin.lat_deg, mission.origin.lon_deg, mission.origin.alt_m)
    return DEFAULT_ORIGIN

