"""Mission schema (layer 2 of ``swarmlink.mission``): the YAML tree into the dataclasses of
``swarmlink.mission_types``, one section at a time.

This module owns the fields of schema version 1: each section's known keys
(``_<SECTION>_KEYS``), which are required, their rules and defaults, and the per-field checks
``_check_<section>`` that apply them with ``swarmlink.checks.Checker``, each blaming
``FILE:LINE: field.path`` on the lines ``swarmlink.yaml_lines`` kept. A rule that needs only the
section it is in belongs here, warnings included (a heading past a full turn, sysid 245, a
neighbour staleness against the control rate), and so do the named graphs (``_named_edges``).

It must not judge the mission as a whole (connectivity, rigidity, obstacles, the sampled and
lagged loops, margins, close starts: ``swarmlink.mission_checks``), build the ``Mission`` (the
entry points in ``swarmlink.mission`` do), word the preflight summary
(``swarmlink.mission_summary``), or import any of those; nor read files, fly, open sockets,
look at clocks, log or print. Its ``_`` names are shared with the other ``mission_*`` modules
and ``swarmlink.mission`` only.
"""

from __future__ import annotations

import difflib
import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass

from swarmlink.control.tasks import TASKS  # the schema offers the law's tasks
from swarmlink.checks import Checker, show
from swarmlink.messages import is_valid_id
from swarmlink.mission_types import (
    GRAPH_KINDS,
    KINEMATICS,
    OFFBOARD_LOSS,
    SCHEMA_VERSION,
    AvoidanceConfig,
    ControlConfig,
    ConvergenceConfig,
    FailsafeConfig,
    NetworkConfig,
    Obstacle,
    Origin,
    SecurityConfig,
    Vec3,
    VehicleSpec,
)
# The agent's own URL rule, so a mission never names an endpoint the agent cannot open;
# vehicle_link loads no backend (numpy and geo only).
from swarmlink.transport.vehicle_link import MAVLINK_URL_FORMS, mavlink_port, split_mavlink_url
from swarmlink.yaml_lines import LineDict, LineList

__all__: list[str] = []  # everything here is for swarmlink.mission and its parts

_NAME_RE = re.compile(r"[a-z0-9-]+")
_STALE_MIN_PERIODS = 2  # below this, a single late message makes a neighbour stale
_STALE_MAX_S = 5.0  # above this, a dead neighbour goes unnoticed for long
_MAVSDK_GCS_SYSID = 245  # MAVSDK's own (GroundStation) system id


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


def _named_edge_count(kind: str, n: int) -> int:
    """``len(_named_edges(kind, n))`` without building them (a complete graph of 1000 vehicles
    has half a million edges)."""
    if kind == "complete":
        return n * (n - 1) // 2
    if kind == "ring" and n > 2:
        return n
    return max(n - 1, 0)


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


def _abbreviate(ids: Sequence[str], limit: int = 8) -> str:
    if len(ids) <= limit:
        return ", ".join(ids)
    return ", ".join([*ids[:3], "...", *ids[-2:]])
