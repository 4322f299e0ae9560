"""Mission files: the YAML format (schema version 1), its frozen dataclasses, and preflight checks.

This module is the entry point of one concept: turning the text of a mission file into a
``Mission`` that every later layer (control core, simulator, agents) may trust without checking
again. It owns ``parse_mission`` and ``load_mission``, which run the layers below in order, and
re-exports the names of its parts, so callers import ``swarmlink.mission`` only. It reads text and
returns values; it must not fly, open sockets, look at clocks, log, or print. Every problem is a
``MissionError`` whose message is ``FILE:LINE: field.path: rule; got VALUE`` (``LINE`` wherever
YAML gives one), and the first problem found is the one raised.

Validation runs in three layers, each reporting the path it is checking:

1. YAML: syntax, and duplicate keys (YAML would silently keep the last one; we refuse). The
   line-keeping loader is ``swarmlink.yaml_lines``.
2. Schema: unknown keys (with the closest known key suggested), required keys, types (a YAML
   boolean such as ``yes`` is not a number), vector lengths, finite numbers, signs, names, ids,
   graph references, MAVLink endpoints (UDP forms only) and system ids (1..254, unique). The
   generic checks (mapping, number, vector, choice) are ``swarmlink.checks``; the fields, their
   rules and defaults are ``swarmlink.mission_schema``.
3. Whole mission: connected graph, distinct neighbouring targets for distance and bearing tasks,
   infinitesimal (distance or bearing) rigidity of the target formation, starts and targets
   outside the obstacles inflated by ``avoidance.margin``, and the sampled-loop number
   ``gain * lambda_max / rate_hz`` (the discrete loop ``p+ = p + (gain / rate_hz) f`` diverges
   at 2 and overshoots from 1). These are ``swarmlink.mission_checks``; the math lives in
   ``swarmlink.control.rigidity``.

Softer problems (close starts, a unicycle mission that is not planar, ignored consensus targets,
an overshooting sampled loop, a neighbour staleness below 2 control periods or above 5 s, sysid
245) become ``Mission.warnings``, each shaped like an error message.

The parts, by concept (each module's docstring says what it owns and must not do):

- ``swarmlink.mission_types``: the frozen dataclasses and the schema's named values;
- ``swarmlink.mission_schema``: layer 2, the YAML tree into those dataclasses, field by field;
- ``swarmlink.mission_checks``: layer 3, the whole-mission checks and the margins they need;
- ``swarmlink.mission_summary``: the preflight summary ``swarmlink validate`` prints.
"""

from __future__ import annotations

# These parts used to be one file because the schema, its checks and the dataclasses they build
# change together, one schema version at a time. They still do, so they stay one family with one
# entry point (this module) and one version number (``SCHEMA_VERSION``, in mission_types, read
# only by mission_schema's ``_check_version``). Imports run one way, so the family has no
# cycle: mission_types <- mission_schema <- mission_checks <- mission_summary, and this module
# on top of all four. A new field touches them in that order: its documented field on the
# section's dataclass (mission_types), its key in ``_<SECTION>_KEYS`` and its check in
# ``_check_<section>`` (mission_schema), any cross-field rule in ``_check_formation``
# (mission_checks), its line in ``summarize_mission`` (mission_summary).

import dataclasses
import os

import numpy as np

from swarmlink import mission_types
from swarmlink.checks import Checker, show
from swarmlink.control.tasks import TASKS, error_weight  # the schema offers the law's tasks
from swarmlink.errors import MissionError
from swarmlink.mission_checks import (
    LAGGED_LOOP_RINGS as LAGGED_LOOP_RINGS,
    _check_formation,
    _check_margin_step,
    close_pairs as close_pairs,
    governing_error_m as governing_error_m,
    lagged_damping_ratio as lagged_damping_ratio,
    needed_margin_m as needed_margin_m,
)
from swarmlink.mission_schema import (
    _NAME_RE,
    _TOP_KEYS,
    _check_avoidance,
    _check_control,
    _check_convergence,
    _check_failsafe,
    _check_graph,
    _check_network,
    _check_obstacles,
    _check_origin,
    _check_security,
    _check_vehicles,
    _check_version,
)
from swarmlink.mission_summary import summarize_mission
from swarmlink.mission_types import *  # noqa: F403 - the family's types, re-exported from here
from swarmlink.mission_types import ON_CONVERGED, SCHEMA_VERSION, Mission, spheres_met_level
from swarmlink.yaml_lines import LineDict, load_yaml

__all__ = [
    *mission_types.__all__, "TASKS", "load_mission", "parse_mission", "summarize_mission",
]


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
