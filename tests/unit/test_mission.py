"""Mission files: loading into the dataclasses, every preflight error (with its line and field
path, because the message is part of the contract), warnings and the summary."""

from __future__ import annotations

import dataclasses
import re
import textwrap
from pathlib import Path

import numpy as np
import pytest

from swarmlink.errors import MissionError
from swarmlink.mission import (
    AvoidanceConfig,
    ControlConfig,
    OFFBOARD_LOSS,
    ON_CONVERGED,
    ConvergenceConfig,
    FailsafeConfig,
    Mission,
    NetworkConfig,
    Obstacle,
    Origin,
    VehicleSpec,
    load_mission,
    parse_mission,
    summarize_mission,
)
from swarmlink.mission_schema import _named_edges

SRC = "m.yaml"

# The smallest valid mission: three vehicles on a line, as in the paper's Fig. 3.
BASE = textwrap.dedent("""\
    swarmlink: 1
    name: tri
    control:
      task: relative_position
      max_speed: 1.0
    graph: complete
    vehicles:
      - id: r1
        start: [-9.0, 0.0, -5.0]
        target: [0.0, -4.0, -5.0]
      - id: r2
        start: [-9.0, 2.0, -5.0]
        target: [0.0, 0.0, -5.0]
      - id: r3
        start: [-9.0, 4.0, -5.0]
        target: [0.0, 4.0, -5.0]
    """)

# Every field given, as in docs/mission-schema.md's example.
FULL = textwrap.dedent("""\
    swarmlink: 1                      # schema version
    name: paper-fig3
    origin: {lat: 47.397742, lon: 8.545594, alt: 488.0}
    control:
      task: relative_position
      kinematics: single_integrator
      gain: 1.5
      max_speed: 2.0
      max_yaw_rate: 0.5
      rate_hz: 50
    graph: complete
    vehicles:
      - id: r1
        start: [-9.0, 0.0, -5.0]
        target: [0.0, -4.0, -5.0]
        heading: 1.5
      - id: r2
        start: [-9, 2, -5]
        target: [0.0, 0.0, -5.0]
      - id: r3
        start: [-9.0, 4.0, -5.0]
        target: [0.0, 4.0, -5.0]
    obstacles:
      - {center: [-4.5, 0.5, -5.0], radius: 1.2}
    avoidance: {trigger_distance: 2.5, blend_rate: 4.0, margin: 0.25, agent_radius: 0.1,
                response_time: 0.5, position_error: 0.2}
    convergence: {tolerance: 0.001, timeout_s: 60}
    """)


def edit(text: str, old: str, new: str) -> str:
    """``text`` with the one occurrence of ``old`` replaced by ``new``."""
    assert text.count(old) == 1, f"{old!r} occurs {text.count(old)} times"
    return text.replace(old, new)


def line_of(text: str, needle: str) -> int:
    """1-based line of the one line containing ``needle``."""
    hits = [k for k, line in enumerate(text.splitlines(), 1) if needle in line]
    assert len(hits) == 1, f"{needle!r} is on lines {hits}"
    return hits[0]


def raises_at(line: int, path: str, rest: str) -> pytest.RaisesExc[MissionError]:
    """Expect exactly ``m.yaml:LINE: PATH: REST`` (REST is a regex for the remainder)."""
    return pytest.raises(MissionError, match=rf"^{re.escape(SRC)}:{line}: {re.escape(path)}: {rest}$")


def parse(text: str) -> Mission:
    return parse_mission(text, SRC)


def vehicles_block(rows: list[tuple[str, str]]) -> str:
    """YAML for ``vehicles:`` from (start, target) flow lists; ids r1, r2, ..."""
    out = ["vehicles:"]
    for k, (start, target) in enumerate(rows, 1):
        out += [f"  - id: r{k}", f"    start: {start}"]
        if target:
            out.append(f"    target: {target}")
    return "\n".join(out) + "\n"


def formation(task: str, targets: list[str], graph: str = "complete") -> str:
    """A mission of ``task`` whose starts are spread out and whose targets are given."""
    starts = [f"[{-20.0 - 3 * k}, {3.0 * k}, -5.0]" for k in range(len(targets))]
    return (f"swarmlink: 1\nname: f\ncontrol:\n  task: {task}\n  max_speed: 1.0\n  gain: 0.01\n"
            f"graph: {graph}\n" + vehicles_block(list(zip(starts, targets))))


# --- loading -----------------------------------------------------------------------------------


def test_full_mission_round_trips_into_the_dataclasses() -> None:
    m = parse(FULL)
    assert m == Mission(
        schema_version=1,
        name="paper-fig3",
        origin=Origin(lat_deg=47.397742, lon_deg=8.545594, alt_m=488.0),
        control=ControlConfig(task="relative_position", kinematics="single_integrator", gain=1.5,
                              max_speed_m_s=2.0, max_yaw_rate_rad_s=0.5, rate_hz=50.0),
        edges=((0, 1), (0, 2), (1, 2)),
        vehicles=(
            VehicleSpec("r1", (-9.0, 0.0, -5.0), (0.0, -4.0, -5.0), 1.5),
            VehicleSpec("r2", (-9.0, 2.0, -5.0), (0.0, 0.0, -5.0), 0.0),
            VehicleSpec("r3", (-9.0, 4.0, -5.0), (0.0, 4.0, -5.0), 0.0),
        ),
        obstacles=(Obstacle((-4.5, 0.5, -5.0), 1.2),),
        avoidance=AvoidanceConfig(2.5, 4.0, 0.25, 0.1, 0.5, 0.2),
        convergence=ConvergenceConfig(0.001, 60.0),
        planar=True,
        source=SRC,
        warnings=(),
    )
    assert all(isinstance(x, float) for x in m.vehicles[1].start_ned_m)  # ints became floats
    assert isinstance(m.control.rate_hz, float)


def test_minimal_mission_gets_the_documented_defaults() -> None:
    m = parse(BASE)
    assert m.origin is None
    assert m.control == ControlConfig("relative_position", "single_integrator", 1.0, 1.0, 1.0, 20.0)
    assert m.obstacles == ()
    assert m.avoidance == AvoidanceConfig(3.0, 3.0, 0.5, 0.0, 0.6, 0.3)
    assert m.convergence == ConvergenceConfig(0.01, 120.0)
    assert [v.heading_rad for v in m.vehicles] == [0.0, 0.0, 0.0]
    assert m.warnings == ()


def test_sections_can_be_given_partly_or_empty() -> None:
    m = parse(BASE + "obstacles:\navoidance: {margin: 0.0}\nconvergence: {timeout_s: 30}\n")
    assert m.obstacles == ()
    assert m.avoidance == AvoidanceConfig(margin_m=0.0)
    assert m.convergence == ConvergenceConfig(tolerance=0.01, timeout_s=30.0)


def test_mission_and_its_parts_are_frozen() -> None:
    m = parse(BASE)
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.name = "other"  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.control.gain = 2.0  # type: ignore[misc]
    hash(m)


def test_helpers_give_arrays_in_vehicle_order() -> None:
    m = parse(BASE)
    assert m.ids == ("r1", "r2", "r3")
    starts, targets, edges = m.starts_ned_m(), m.targets_ned_m(), m.edge_array()
    assert starts.shape == (3, 3) and starts.dtype == np.float64
    np.testing.assert_allclose(starts[2], [-9.0, 4.0, -5.0])
    np.testing.assert_allclose(targets[0], [0.0, -4.0, -5.0])
    assert edges.dtype == np.int64
    np.testing.assert_array_equal(edges, [[0, 1], [0, 2], [1, 2]])
    starts[0, 0] = 99.0  # a fresh array each call
    assert m.starts_ned_m()[0, 0] == -9.0
    assert m.index_of("r3") == 2
    with pytest.raises(KeyError, match="r9"):
        m.index_of("r9")


def test_load_mission_reads_a_file_and_keeps_the_path_as_given(tmp_path: Path) -> None:
    path = tmp_path / "tri.yaml"
    path.write_text(BASE, encoding="utf-8")
    assert load_mission(path).source == str(path)
    assert load_mission(str(path)) == load_mission(path)


def test_load_mission_errors_name_the_file(tmp_path: Path) -> None:
    missing = tmp_path / "nope.yaml"
    no_such_file = rf"^{re.escape(str(missing))}: cannot read mission file: no such file$"
    with pytest.raises(MissionError, match=no_such_file):
        load_mission(missing)
    with pytest.raises(MissionError, match="cannot read mission file: it is a directory"):
        load_mission(tmp_path)
    bad = tmp_path / "bad.yaml"
    bad.write_bytes(BASE.encode() + b"# caf\xe9\n")
    with pytest.raises(MissionError, match=rf"^{re.escape(str(bad))}:17: yaml: not UTF-8 text"):
        load_mission(bad)
    broken = tmp_path / "broken.yaml"
    broken.write_text(edit(BASE, "  max_speed: 1.0", "  max_speed: [1.0"), encoding="utf-8")
    with pytest.raises(MissionError, match=rf"^{re.escape(str(broken))}:6: yaml: "):
        load_mission(broken)


def test_anchors_and_merge_keys_work() -> None:
    text = BASE + ("avoidance: &av {margin: 0.1}\n"
                   "convergence:\n  <<: {tolerance: 0.5, timeout_s: 9}\n  timeout_s: 10\n")
    m = parse(text)
    assert m.avoidance.margin_m == 0.1
    assert m.convergence == ConvergenceConfig(0.5, 10.0)


# --- graphs ------------------------------------------------------------------------------------


@pytest.mark.parametrize(("graph", "n", "edges"), [
    ("complete", 4, [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]),
    ("ring", 4, [(0, 1), (0, 3), (1, 2), (2, 3)]),
    ("ring", 2, [(0, 1)]),
    ("path", 4, [(0, 1), (1, 2), (2, 3)]),
    ("star", 4, [(0, 1), (0, 2), (0, 3)]),
])
def test_named_graphs_follow_vehicle_order(graph: str, n: int, edges: list[tuple[int, int]]) -> None:
    rows = [(f"[{-9.0 - 2 * k}, {2.0 * k}, -5.0]", f"[0.0, {2.0 * k}, -5.0]") for k in range(n)]
    text = f"swarmlink: 1\nname: g\ncontrol: {{task: relative_position, max_speed: 1}}\ngraph: {graph}\n"
    m = parse(text + vehicles_block(rows))
    assert list(m.edges) == edges


def test_explicit_graph_is_normalised_to_sorted_index_pairs() -> None:
    m = parse(edit(BASE, "graph: complete", "graph: [[r3, r2], [r1, r2]]"))
    assert m.edges == ((0, 1), (1, 2))


def test_graph_errors_point_at_the_offending_entry() -> None:
    text = edit(BASE, "graph: complete", "graph:\n  - [r1, r2]\n  - [r2, r9]")
    with raises_at(line_of(text, "[r2, r9]"), "graph[1][1]",
                   r"unknown vehicle id \(vehicles are r1, r2, r3\); got 'r9'"):
        parse(text)
    text = edit(BASE, "graph: complete", "graph:\n  - [r1, r2]\n  - [r22, r3]")
    with raises_at(line_of(text, "[r22, r3]"), "graph[1][0]",
                   r"unknown vehicle id; did you mean 'r2'\? \(vehicles are r1, r2, r3\); got 'r22'"):
        parse(text)
    text = edit(BASE, "graph: complete", "graph:\n  - [r1, r2]\n  - [r3, r3]")
    with raises_at(line_of(text, "[r3, r3]"), "graph[1]",
                   r"self-loop; an edge must join two different vehicles; got \['r3', 'r3'\]"):
        parse(text)
    text = edit(BASE, "graph: complete", "graph:\n  - [r1, r2]\n  - [r2, r3]\n  - [r2, r1]")
    with raises_at(line_of(text, "[r2, r1]"), "graph[2]",
                   r"duplicate edge \(same vehicles as graph\[0\] on line 7\); list each edge once; "
                   r"got \['r2', 'r1'\]"):
        parse(text)
    text = edit(BASE, "graph: complete", "graph: [[r1, r2, r3]]")
    with raises_at(6, "graph[0]", r"must be a pair of vehicle ids \[id, id\]; got \['r1', 'r2', 'r3'\]"):
        parse(text)
    with raises_at(6, "graph", r"must list at least one \[id, id\] edge; got \[\]"):
        parse(edit(BASE, "graph: complete", "graph: []"))
    with raises_at(6, "graph", r"must be one of complete, ring, path, star, or a list of \[id, id\] "
                               r"pairs; got 'compete' \(did you mean 'complete'\?\)"):
        parse(edit(BASE, "graph: complete", "graph: compete"))
    with raises_at(6, "graph[0][0]", r"must be a vehicle id \(a string; quote ids that look like "
                                     r"numbers\); got 1"):
        parse(edit(BASE, "graph: complete", "graph: [[1, r2]]"))


def test_disconnected_graph_is_reported_at_the_graph_key() -> None:
    text = edit(BASE, "graph: complete", "graph: [[r1, r2]]")
    with raises_at(6, "graph", r"the graph is disconnected: \{r1, r2\} \| \{r3\}; every vehicle "
                               r"must be linked, directly or through others, to every other; "
                               r"got 1 edge over 3 vehicles"):
        parse(text)


# --- YAML-level errors -------------------------------------------------------------------------


def test_yaml_syntax_error_gives_the_line() -> None:
    text = edit(BASE, "    start: [-9.0, 2.0, -5.0]", "    start: [-9.0, 2.0, -5.0")
    with pytest.raises(MissionError, match=r"^m\.yaml:13: yaml: expected ',' or '\]', but got"):
        parse(text)
    with pytest.raises(MissionError, match=r"^m\.yaml:3: yaml: found character '\\t'"):
        parse("swarmlink: 1\nname: x\n\tcontrol: 1\n")
    with pytest.raises(MissionError, match=r"^m\.yaml:2: yaml: expected a single document in the "
                                           r"stream \(line 1\), but found another document$"):
        parse("swarmlink: 1\n---\nswarmlink: 1\n")


def test_duplicate_keys_are_refused() -> None:
    text = edit(BASE, "  max_speed: 1.0", "  max_speed: 1.0\n  max_speed: 2.0")
    with raises_at(6, "control.max_speed",
                   r"duplicate key \(first given on line 5\); a key may appear only once; got 2\.0"):
        parse(text)
    text = BASE + "name: again\n"
    with raises_at(17, "name", r"duplicate key \(first given on line 2\); a key may appear only once; "
                               r"got 'again'"):
        parse(text)


def test_empty_file_and_non_mapping_are_refused() -> None:
    with raises_at(1, "mission", r"must be a mapping that starts with 'swarmlink: 1'; got an empty file"):
        parse("# nothing here\n")
    with raises_at(1, "mission", r"must be a mapping that starts with 'swarmlink: 1'; got \[1, 2\]"):
        parse("[1, 2]\n")


# --- schema errors -----------------------------------------------------------------------------


def test_schema_version_is_required_and_must_be_1() -> None:
    with raises_at(1, "swarmlink", r"required key is missing; a mission file starts with "
                                   r"'swarmlink: 1' \(the schema version\)"):
        parse(BASE.replace("swarmlink: 1\n", ""))
    with raises_at(1, "swarmlink", r"unsupported schema version; this swarmlink reads version 1; got 2"):
        parse(edit(BASE, "swarmlink: 1", "swarmlink: 2"))
    with raises_at(1, "swarmlink", r"must be the integer schema version 1; got '1'"):
        parse(edit(BASE, "swarmlink: 1", "swarmlink: '1'"))


def test_unknown_keys_suggest_the_closest_known_key() -> None:
    with raises_at(5, "control", r"unknown key 'max_sped'; did you mean 'max_speed'\?"):
        parse(edit(BASE, "max_speed:", "max_sped:"))
    with raises_at(17, "mission", r"unknown key 'obstacle'; did you mean 'obstacles'\?"):
        parse(BASE + "obstacle: []\n")
    with raises_at(18, "avoidance",
                   r"unknown key 'zzz'; known keys: trigger_distance, blend_rate, margin, "
                   r"agent_radius, response_time, position_error, vertical_position_error"):
        parse(BASE + "avoidance:\n  zzz: 1\n")
    text = edit(BASE, "    target: [0.0, 0.0, -5.0]", "    targte: [0.0, 0.0, -5.0]")
    with raises_at(13, "vehicles[1]", r"unknown key 'targte'; did you mean 'target'\?"):
        parse(text)


@pytest.mark.parametrize(("drop", "line", "path"), [
    ("name: tri\n", 1, "name"),
    ("graph: complete\n", 1, "graph"),
    ("  task: relative_position\n", 3, "control.task"),
    ("  max_speed: 1.0\n", 3, "control.max_speed"),
    ("    target: [0.0, 0.0, -5.0]\n", 11, "vehicles[1].target"),
    ("    start: [-9.0, 4.0, -5.0]\n", 14, "vehicles[2].start"),
])
def test_missing_required_keys(drop: str, line: int, path: str) -> None:
    with raises_at(line, path, "required key is missing"):
        parse(edit(BASE, drop, ""))


def test_missing_vehicles_section() -> None:
    text = BASE[: BASE.index("vehicles:")]
    with raises_at(1, "vehicles", "required key is missing"):
        parse(text)


def test_a_boolean_is_not_a_number() -> None:
    with raises_at(5, "control.max_speed",
                   r"must be a number; got true \(YAML reads yes/no/on/off/true/false as booleans\)"):
        parse(edit(BASE, "max_speed: 1.0", "max_speed: yes"))


def test_velocity_bias_correction_is_on_unless_turned_off_and_must_be_a_boolean() -> None:
    assert parse(BASE).control.velocity_bias_correction is True
    off = parse(edit(BASE, "max_speed: 1.0", "max_speed: 1.0\n  velocity_bias_correction: false"))
    assert off.control.velocity_bias_correction is False
    with raises_at(6, "control.velocity_bias_correction", r"must be true or false; got 'sometimes'"):
        parse(edit(BASE, "max_speed: 1.0", "max_speed: 1.0\n  velocity_bias_correction: sometimes"))
    with raises_at(6, "control.velocity_bias_correction", r"must be true or false; got 1"):
        parse(edit(BASE, "max_speed: 1.0", "max_speed: 1.0\n  velocity_bias_correction: 1"))


def test_wrong_types_are_named() -> None:
    with raises_at(5, "control.max_speed",
                   r"must be a number; got '1e3' \(quoted, so it is text; write the number without quotes\)"):
        parse(edit(BASE, "max_speed: 1.0", "max_speed: '1e3'"))
    # A plain exponent is a number (YAML 1.2 reading), unlike PyYAML's YAML 1.1 default.
    assert parse(edit(BASE, "max_speed: 1.0", "max_speed: 2e0")).control.max_speed_m_s == 2.0
    with raises_at(5, "control.max_speed", r"must be a number; got 'fast'"):
        parse(edit(BASE, "max_speed: 1.0", "max_speed: fast"))
    with raises_at(5, "control.max_speed", r"must be a number; got null"):
        parse(edit(BASE, "max_speed: 1.0", "max_speed:"))
    with raises_at(3, "control", r"must be a mapping with keys task, kinematics, gain, max_speed, "
                                 r"max_yaw_rate, rate_hz, velocity_bias_correction; got 'fast'"):
        parse(edit(BASE, "control:\n  task: relative_position\n  max_speed: 1.0\n", "control: fast\n"))
    with raises_at(7, "vehicles", r"must be a list of vehicles \(- id: \.\.\., start: \[\.\.\.\], "
                                  r"target: \[\.\.\.\]\); got \{r1: 1\}"):
        parse(BASE[: BASE.index("vehicles:")] + "vehicles: {r1: 1}\n")
    with raises_at(2, "name", r"must be a string; got 7"):
        parse(edit(BASE, "name: tri", "name: 7"))


def test_vectors_need_three_finite_numbers() -> None:
    with raises_at(12, "vehicles[1].start", r"must have 3 numbers \(north, east, down\); got 2"):
        parse(edit(BASE, "[-9.0, 2.0, -5.0]", "[-9.0, 2.0]"))
    with raises_at(12, "vehicles[1].start", r"must be a list of 3 numbers \(north, east, down\); got 3\.0"):
        parse(edit(BASE, "[-9.0, 2.0, -5.0]", "3.0"))
    with raises_at(12, "vehicles[1].start[2]", r"must be a number; got 'down'"):
        parse(edit(BASE, "[-9.0, 2.0, -5.0]", "[-9.0, 2.0, down]"))
    with raises_at(12, "vehicles[1].start[1]", r"must be a finite number; got nan"):
        parse(edit(BASE, "[-9.0, 2.0, -5.0]", "[-9.0, .nan, -5.0]"))
    with raises_at(13, "vehicles[1].target[0]", r"must be a finite number; got -inf"):
        parse(edit(BASE, "[0.0, 0.0, -5.0]", "[-.inf, 0.0, -5.0]"))
    # Block-style vectors report the line of each element.
    text = edit(BASE, "    start: [-9.0, 2.0, -5.0]", "    start:\n      - -9.0\n      - 2.0\n      - x")
    with raises_at(line_of(text, "- x"), "vehicles[1].start[2]", r"must be a number; got 'x'"):
        parse(text)


@pytest.mark.parametrize(("section", "key"), [
    ("control", "gain"), ("control", "max_speed"), ("control", "max_yaw_rate"),
    ("control", "rate_hz"), ("avoidance", "trigger_distance"), ("avoidance", "blend_rate"),
    ("convergence", "tolerance"), ("convergence", "timeout_s"),
])
@pytest.mark.parametrize("value", ["0", "-0.5"])
def test_non_positive_parameters_are_refused(section: str, key: str, value: str) -> None:
    if section == "control":
        text = edit(BASE, "  max_speed: 1.0\n", "" if key == "max_speed" else "  max_speed: 1.0\n")
        text = edit(text, "  task: relative_position\n", f"  task: relative_position\n  {key}: {value}\n")
        line = 5
    else:
        text = BASE + f"{section}:\n  {key}: {value}\n"
        line = 18
    with raises_at(line, f"{section}.{key}", rf"must be > 0; got {re.escape(value)}"):
        parse(text)


@pytest.mark.parametrize("key", ["margin", "agent_radius"])
def test_negative_clearances_are_refused(key: str) -> None:
    with raises_at(17, f"avoidance.{key}", r"must be >= 0; got -0\.1"):
        parse(BASE + f"avoidance: {{{key}: -0.1}}\n")


def test_obstacle_radius_must_be_positive_and_centre_a_vector() -> None:
    with raises_at(19, "obstacles[0].radius", r"must be > 0; got 0"):
        parse(BASE + "obstacles:\n  - center: [50, 0, -5]\n    radius: 0\n")
    with raises_at(18, "obstacles[0].center", r"must have 3 numbers \(north, east, down\); got 2"):
        parse(BASE + "obstacles:\n  - {center: [50, 0], radius: 1}\n")
    with raises_at(18, "obstacles[0].radius", "required key is missing"):
        parse(BASE + "obstacles:\n  - {center: [50, 0, -5]}\n")


def test_origin_is_checked() -> None:
    with raises_at(17, "origin.lat", r"must be between -90 and 90 degrees; got 91\.0"):
        parse(BASE + "origin: {lat: 91, lon: 8, alt: 400}\n")
    with raises_at(17, "origin.alt", "required key is missing"):
        parse(BASE + "origin: {lat: 47, lon: 8}\n")


def test_name_must_be_a_network_safe_slug() -> None:
    with raises_at(2, "name", r"must match \[a-z0-9-\]\+ \(lowercase letters, digits and '-'; it names "
                              r"the swarm on the network\); got 'Paper_Fig3'"):
        parse(edit(BASE, "name: tri", "name: Paper_Fig3"))


def test_task_and_kinematics_must_be_known() -> None:
    with raises_at(4, "control.task", r"must be one of consensus, relative_position, distance, bearing; "
                                      r"got 'relative_positon' \(did you mean 'relative_position'\?\)"):
        parse(edit(BASE, "task: relative_position", "task: relative_positon"))
    with raises_at(5, "control.kinematics", r"must be one of single_integrator, unicycle; got 'car'"):
        parse(edit(BASE, "  max_speed", "  kinematics: car\n  max_speed"))


@pytest.mark.parametrize("bad", ["r/1", "'r*'", "'$x'", "a#b", "'r?'", "r 1", "''", "r" * 65])
def test_vehicle_ids_must_be_key_segments(bad: str) -> None:
    with raises_at(8, "vehicles[0].id", r"must match \[A-Za-z0-9_-\]\{1,64\} \(it becomes a Zenoh key "
                                        r"segment\); got .*"):
        parse(edit(BASE, "id: r1", f"id: {bad}"))


def test_vehicle_ids_must_be_strings_and_unique() -> None:
    with raises_at(8, "vehicles[0].id", r"must be a string; got 1"):
        parse(edit(BASE, "id: r1", "id: 1"))
    with raises_at(14, "vehicles[2].id", r"duplicate id \(first used by vehicles\[0\] on line 8\); got 'r1'"):
        parse(edit(BASE, "id: r3", "id: r1"))


def test_a_formation_needs_two_vehicles() -> None:
    one = BASE[: BASE.index("  - id: r2")]
    with raises_at(7, "vehicles", r"a formation needs at least 2 vehicles; got 1"):
        parse(one)
    with raises_at(7, "vehicles", r"a formation needs at least 2 vehicles; got 0"):
        parse(BASE[: BASE.index("vehicles:")] + "vehicles: []\n")


# --- whole-mission checks ----------------------------------------------------------------------


def test_neighbouring_targets_must_be_distinct_for_distance_and_bearing() -> None:
    for task in ("distance", "bearing"):
        text = formation(task, ["[0, 0, -5]", "[0, 3, -5]", "[0, 3, -5]"])
        with raises_at(17, "vehicles[2].target",
                       rf"coincides with the target of vehicles\[1\] \(r2\), and the graph joins "
                       rf"them; a {task} formation needs distinct targets for neighbours; "
                       r"got \[0, 3, -5\]"):
            parse(text)


def test_distance_formation_must_be_rigid_in_2d() -> None:
    square = ["[0, 0, -5]", "[0, 4, -5]", "[4, 4, -5]", "[4, 0, -5]"]
    text = formation("distance", square, graph="ring")
    with raises_at(7, "graph", r"distance formation is not infinitesimally rigid in 2-D \(rank 4 of 5 "
                               r"needed\); add edges or change targets; got 4 edges over 4 vehicles"):
        parse(text)
    braced = formation("distance", square, graph="[[r1, r2], [r2, r3], [r3, r4], [r4, r1], [r1, r3]]")
    assert parse(braced).planar


def test_distance_formation_must_be_rigid_in_3d_when_not_planar() -> None:
    # Four points off a common plane: a triangle plus one above it, joined as a star from r1.
    tetra = ["[0, 0, -5]", "[4, 0, -5]", "[0, 4, -5]", "[1, 1, -8]"]
    with raises_at(7, "graph", r"distance formation is not infinitesimally rigid in 3-D \(rank 3 of 6 "
                               r"needed\); add edges or change targets; got 3 edges over 4 vehicles"):
        parse(formation("distance", tetra, graph="star"))
    m = parse(formation("distance", tetra))
    assert not m.planar


def test_bearing_formation_must_be_bearing_rigid() -> None:
    line = ["[0, 0, -5]", "[0, 4, -5]", "[3, 8, -5]"]
    with raises_at(7, "graph", r"bearing formation is not infinitesimally bearing rigid in 2-D "
                               r"\(rank 2 of 3 needed\); add edges or change targets; "
                               r"got 2 edges over 3 vehicles"):
        parse(formation("bearing", line, graph="path"))
    assert parse(formation("bearing", line)).planar


def test_starts_and_targets_must_clear_the_inflated_obstacles() -> None:
    text = BASE + "obstacles:\n  - {center: [-9.0, 2.5, -5.0], radius: 0.4}\n"
    with raises_at(12, "vehicles[1].start",
                   r"is inside obstacles\[0\] \(line 18: centre \[-9, 2\.5, -5\], radius 0\.4 m \+ "
                   r"avoidance\.margin 0\.5 m = 0\.9 m\); move it out; got 0\.5 m from the centre"):
        parse(text)
    # Outside the radius but inside the margin still counts.
    text = BASE + "obstacles:\n  - {center: [0.0, 5.0, -5.0], radius: 0.5}\navoidance: {margin: 0.6}\n"
    with raises_at(16, "vehicles[2].target", r"is inside obstacles\[0\] .* = 1\.1 m\); move it out; "
                                             r"got 1 m from the centre"):
        parse(text)
    parse(edit(text, "margin: 0.6", "margin: 0.4"))


def test_sampled_loop_that_diverges_is_an_error_and_one_that_overshoots_a_warning() -> None:
    # Complete graph on 3 vehicles: lambda_max of L (x) I is 3.
    text = edit(BASE, "  max_speed: 1.0", "  max_speed: 1.0\n  gain: 14\n  rate_hz: 20")
    with raises_at(6, "control.gain", r"the sampled control loop diverges: "
                                      r"gain\*lambda_max/rate_hz = 14\*3/20 = 2\.1 >= 2; for a monotone "
                                      r"approach \(below 1\) lower gain under 6\.67 or raise rate_hz "
                                      r"over 42; got gain 14"):
        parse(text)
    # (response_time 0: vehicles that follow at once, so only the sampled loop is judged here)
    m = parse(edit(text, "gain: 14", "gain: 8") + "avoidance: {response_time: 0}\n")
    assert m.warnings == (
        "m.yaml:6: control.gain: the sampled control loop overshoots: "
        "gain*lambda_max/rate_hz = 8*3/20 = 1.2 >= 1, so vehicles oscillate about the target "
        "before settling; for a monotone approach (below 1) lower gain under 6.67 or raise "
        "rate_hz over 24",
    )


def test_a_gain_that_rings_behind_the_vehicles_lag_is_a_warning() -> None:
    # Complete graph on 3 vehicles: lambda_max 3; behind 0.6 s of lag at 20 Hz, tau = 0.65 s.
    text = edit(BASE, "  max_speed: 1.0", "  max_speed: 1.0\n  gain: 2.6\n  rate_hz: 20")
    assert parse(text).warnings == (
        "m.yaml:6: control.gain: on vehicles that lag their setpoints by avoidance.response_time "
        "the formation rings about its target: gain*lambda_max*(response_time + 1/rate_hz) = "
        "2.6*3*0.65 = 5.07 >= 5 (damping ratio 0.22; on the PX4-like mock a ring at 5.2 flew a "
        "limit cycle at max_speed); to settle, lower gain under 2.56",
    )
    assert parse(edit(text, "gain: 2.6", "gain: 2.5")).warnings == ()  # 4.875
    # A vehicle that follows its setpoint at once (response_time 0) does not ring.
    assert parse(text + "avoidance: {response_time: 0}\n").warnings == ()
    lines = summarize_mission(parse(text))
    assert ("lagged loop: gain*lambda_max*(response_time + 1/rate_hz) = 5.07 (rings; damping "
            "ratio 0.22; rings from 5)") in lines


# --- warnings ----------------------------------------------------------------------------------


def test_consensus_needs_no_targets_and_ignores_given_ones() -> None:
    text = edit(BASE, "task: relative_position", "task: consensus")
    m = parse(text)
    assert all(v.target_ned_m is None for v in m.vehicles)
    np.testing.assert_array_equal(m.targets_ned_m(), m.starts_ned_m())
    assert m.warnings == ("m.yaml:10: vehicles[0].target: ignored: task consensus steers the "
                          "vehicles to agree, not to targets (3 of 3 vehicles give one)",)
    no_targets = "\n".join(line for line in text.splitlines() if "target" not in line) + "\n"
    m = parse(no_targets)
    assert m.warnings == () and m.planar


def test_close_starts_are_warned_about() -> None:
    m = parse(edit(BASE, "[-9.0, 2.0, -5.0]", "[-9.0, 0.3, -5.0]"))
    assert m.warnings == ("m.yaml:12: vehicles[1].start: 0.3 m from the start of vehicles[0] (r1); "
                          "closer than 0.5 m",)
    m = parse(BASE + "avoidance: {agent_radius: 1.1}\n")
    assert m.warnings == (
        "m.yaml:12: vehicles[1].start: 2 m from the start of vehicles[0] (r1); closer than "
        "2*avoidance.agent_radius = 2.2 m, so the vehicles overlap",
        "m.yaml:15: vehicles[2].start: 2 m from the start of vehicles[1] (r2); closer than "
        "2*avoidance.agent_radius = 2.2 m, so the vehicles overlap",
    )


def test_many_close_starts_are_counted_not_listed() -> None:
    rows = [(f"[0.0, {0.1 * k:.1f}, -5.0]", f"[5.0, {2.0 * k}, -5.0]") for k in range(5)]
    text = "swarmlink: 1\nname: c\ncontrol: {task: relative_position, max_speed: 1}\ngraph: path\n"
    m = parse(text + vehicles_block(rows))
    assert len(m.warnings) == 6
    assert m.warnings[-1].endswith("vehicles: 5 more pairs of starts closer than 0.5 m")


def test_unicycle_mission_that_is_not_planar_is_warned_about() -> None:
    text = edit(BASE, "  max_speed", "  kinematics: unicycle\n  max_speed")
    assert parse(text).warnings == ()
    m = parse(edit(text, "[0.0, 4.0, -5.0]", "[0.0, 4.0, -7.0]"))
    assert not m.planar
    assert m.warnings == ("m.yaml:8: vehicles: unicycle mission is not planar (the targets have "
                          "different down values); unicycles steer in the horizontal plane only, "
                          "and down is flown as a plain integrator",)


def test_heading_in_degrees_is_suspected() -> None:
    m = parse(edit(BASE, "    target: [0.0, -4.0, -5.0]", "    target: [0.0, -4.0, -5.0]\n    heading: 90"))
    assert m.warnings == ("m.yaml:11: vehicles[0].heading: 90 rad is more than a full turn; "
                          "headings are in radians, not degrees",)


# --- summary -----------------------------------------------------------------------------------


def test_summary_states_the_key_facts() -> None:
    lines = summarize_mission(parse(FULL))
    assert lines == [
        "mission: paper-fig3 (schema 1, m.yaml)",
        "vehicles: 3 (r1, r2, r3)",
        "task: relative_position; kinematics: single_integrator",
        "graph: complete, 3 edges",
        "frame: planar (all targets at down -5 m)",
        "origin: lat 47.397742 deg, lon 8.545594 deg, alt 488 m",
        "limits: max speed 2 m/s, gain 1.5, control rate 50 Hz",
        "obstacles: 1 (radius 1.2 m at [-4.5, 0.5, -5])",
        "avoidance: trigger distance 2.5 m, blend rate 4 /s, margin 0.25 m, agent radius 0.1 m",
        "approach: speed toward an obstacle <= (room - 0.2 m) / 2.08 s (response time 0.5 s): "
        "slows from 4.36 m of its surface at max_speed; margin 0.25 m, needs 0.24 m (position "
        "error + one control step)",
        "convergence: V < 0.001 (a formation error of 0.0258 m) within 60 s",
        "on converged: hold the formation 2 s, then land",
        "network: a neighbour is stale after 0.5 s (25 control periods)",
        "failsafe: on offboard loss PX4 does hold (COM_OBL_RC_ACT)",
        "security: no credentials named: 'swarmlink run' makes throw-away ones for its run; an "
        "agent without --credentials joins a plain, open bus",
        "mavlink: no vehicle sets mavlink or sysid (the launcher's defaults)",
        "sampled loop: gain*lambda_max/rate_hz = 0.09 (stable; lambda_max 3; oscillates from 1, "
        "diverges from 2)",
        "lagged loop: gain*lambda_max*(response_time + 1/rate_hz) = 2.34 (settles; damping "
        "ratio 0.33; rings from 5)",
    ]


def test_summary_of_a_large_unicycle_swarm_abbreviates_and_lists_warnings() -> None:
    n = 12
    rows = [(f"[{3.0 * k}, 0.0, -5.0]", f"[0.0, {3.0 * k}, {-5.0 - (k == 0)}]") for k in range(n)]
    text = ("swarmlink: 1\nname: big\ncontrol: {task: relative_position, kinematics: unicycle, "
            "max_speed: 1}\ngraph: ring\n")
    lines = summarize_mission(parse(text + vehicles_block(rows)))
    assert "vehicles: 12 (r1, r2, r3, ..., r11, r12)" in lines
    assert "graph: ring, 12 edges" in lines
    assert "frame: 3-D (targets span down -6 .. -5 m)" in lines
    assert ("origin: none: swarmlink run puts the frame's 0 at PX4 SITL's default home for its "
            "mock and PX4 SITL vehicles; real vehicles (--no-mock, swarmlink agent) refuse to fly "
            "without origin or --origin") in lines
    assert "limits: max speed 1 m/s, gain 1, control rate 20 Hz, max yaw rate 1 rad/s" in lines
    assert "obstacles: none" in lines
    assert lines[-1].startswith("warning: m.yaml:5: vehicles: unicycle mission is not planar")


def test_summary_names_an_explicit_graph() -> None:
    lines = summarize_mission(parse(edit(BASE, "graph: complete", "graph: [[r1, r3], [r2, r3]]")))
    assert "graph: explicit list, 2 edges" in lines


@pytest.mark.parametrize("n", [2, 3, 4, 7])
@pytest.mark.parametrize("kind", ["complete", "ring", "path", "star"])
def test_summary_names_every_named_graph_and_an_explicit_list_that_spells_one(kind, n) -> None:
    rows = [(f"[{3.0 * k}, 0.0, -5.0]", f"[0.0, {3.0 * k}, -5.0]") for k in range(n)]
    head = "swarmlink: 1\nname: g\ncontrol: {task: relative_position, max_speed: 1}\n"
    named = summarize_mission(parse(head + f"graph: {kind}\n" + vehicles_block(rows)))
    line = next(x for x in named if x.startswith("graph: "))
    edges = {"complete": n * (n - 1) // 2, "ring": n if n > 2 else n - 1}.get(kind, n - 1)
    # With few vehicles several names give the same edges: the summary says the first that does.
    assert line.endswith(f", {edges} edges")
    if n >= 4:
        assert line == f"graph: {kind}, {edges} edges"
    # The same edges written out are recognised as that graph.
    listed = ", ".join(f"[r{i + 1}, r{j + 1}]" for i, j in sorted(_named_edges(kind, n)))
    spelled = summarize_mission(parse(head + f"graph: [{listed}]\n" + vehicles_block(rows)))
    assert next(x for x in spelled if x.startswith("graph: ")) == line


def test_the_schema_docs_example_is_a_valid_mission() -> None:
    readme = (Path(__file__).parents[2] / "docs" / "mission-schema.md").read_text(encoding="utf-8")
    section = readme.split("<!-- mission-schema:begin -->")[1].split("<!-- mission-schema:end -->")[0]
    example = section.split("```yaml\n")[1].split("```")[0]
    m = parse_mission(example, "docs/mission-schema.md")
    assert m.warnings == ()
    assert m.name == "paper-fig3" and len(m.vehicles) == 3 and m.planar



def test_unprintable_characters_and_self_referencing_aliases_are_reported() -> None:
    with pytest.raises(MissionError, match=r"^m\.yaml:17: yaml: unacceptable character #x0007: "
                                           r"special characters are not allowed$"):
        parse(BASE + "x: \x07\n")
    with raises_at(9, "vehicles[0].start[0]", r"must be a number; got \[.*\]"):
        parse(edit(BASE, "[-9.0, 0.0, -5.0]", "&s [*s, 1, 2]"))


def test_bearing_formation_is_checked_in_3d_when_not_planar() -> None:
    with raises_at(7, "graph", r"bearing formation is not infinitesimally bearing rigid in 3-D "
                               r"\(rank 4 of 5 needed\); add edges or change targets; "
                               r"got 2 edges over 3 vehicles"):
        parse(formation("bearing", ["[0, 0, -5]", "[0, 4, -5]", "[3, 8, -7]"], graph="path"))


def test_mission_error_is_a_value_error() -> None:
    with pytest.raises(ValueError):
        parse("swarmlink: 2\n")


def test_a_margin_thinner_than_the_position_error_plus_one_step_is_warned() -> None:
    text = BASE.replace("max_speed: 1.0", "max_speed: 4.0")
    doc = text + "obstacles:\n  - {center: [30.0, 30.0, -5.0], radius: 1.0}\navoidance: {margin: 0.4}\n"
    mission = parse(doc)
    assert [w for w in mission.warnings if "avoidance.margin" in w] == [
        "m.yaml:19: avoidance.margin: 0.4 m is less than this mission needs: avoidance."
        "position_error 0.3 m + one control step (max_speed/rate_hz = 0.2 m) = 0.5 m, so a "
        "vehicle whose estimate is that far off may touch an obstacle; raise margin to 0.5 m, "
        "or lower max_speed or position_error"]
    assert not any("avoidance.margin" in w for w in parse(edit(doc, "margin: 0.4", "margin: 0.5")).warnings)
    assert not any("avoidance.margin" in w for w in parse(BASE).warnings)
    ideal = parse(edit(doc, "margin: 0.4", "margin: 0.25, position_error: 0.0"))
    assert not any("avoidance.margin" in w for w in ideal.warnings)



def test_the_vertical_position_error_governs_the_margin_only_where_a_sphere_is_met_off_level() -> None:
    text = BASE.replace("max_speed: 1.0", "max_speed: 4.0")
    errors = "avoidance: {margin: 0.5, vertical_position_error: 0.9}\n"
    level = parse(text + "obstacles:\n  - {center: [30.0, 30.0, -5.0], radius: 1.0}\n" + errors)
    assert level.avoidance.vertical_error_m == 0.9 and level.avoidance.position_error_m == 0.3
    # Centred on the plane flown: the direction to the centre is level, the horizontal error counts.
    assert not any("avoidance.margin" in w for w in level.warnings)
    assert "(room - 0.3 m horizontally, 0.9 m vertically)" in "\n".join(summarize_mission(level))
    above = parse(text + "obstacles:\n  - {center: [30.0, 30.0, -6.0], radius: 1.0}\n" + errors)
    assert [w for w in above.warnings if "avoidance.margin" in w] == [
        "m.yaml:19: avoidance.margin: 0.5 m is less than this mission needs: avoidance."
        "vertical_position_error 0.9 m + one control step (max_speed/rate_hz = 0.2 m) = 1.1 m, "
        "so a vehicle whose estimate is that far off may touch an obstacle; raise margin to "
        "1.1 m, or lower max_speed or vertical_position_error"]
    assert parse(BASE).avoidance.vertical_error_m == parse(BASE).avoidance.position_error_m
    with raises_at(17, "avoidance.vertical_position_error", r"must be >= 0; got -0.1"):
        parse(BASE + "avoidance: {vertical_position_error: -0.1}\n")


# --- issue 4: hold, on_converged, network, failsafe, per-vehicle MAVLink ------------------------

R1_TARGET = "    target: [0.0, -4.0, -5.0]"  # vehicles[0]'s last line (line 10 of BASE)


def with_r1(*lines: str) -> str:
    """BASE with ``lines`` added to vehicles[0] (from line 11 on)."""
    return edit(BASE, R1_TARGET, "\n".join([R1_TARGET, *(f"    {x}" for x in lines)]))


def test_new_fields_default_when_left_out() -> None:
    m = parse(BASE)
    assert m.convergence.hold_s == 2.0
    assert m.on_converged == "land"
    assert m.network == NetworkConfig(stale_after_s=0.5)
    assert m.failsafe == FailsafeConfig(offboard_loss="hold")
    assert all(v.mavlink_url is None and v.sysid is None for v in m.vehicles)
    assert VehicleSpec("r1", (0.0, 0.0, 0.0), None, 0.0) == VehicleSpec(
        "r1", (0.0, 0.0, 0.0), None, 0.0, mavlink_url=None, sysid=None)


def test_new_fields_are_read_into_the_dataclasses() -> None:
    text = (with_r1("mavlink: udpin://0.0.0.0:14540", "sysid: 1")
            + "convergence: {hold_s: 0}\non_converged: hold\nnetwork: {stale_after_s: 1.5}\n"
            "failsafe: {offboard_loss: rtl}\n")
    m = parse(text)
    assert m.convergence == ConvergenceConfig(tolerance=0.01, timeout_s=120.0, hold_s=0.0)
    assert m.on_converged == "hold"
    assert m.network == NetworkConfig(1.5)
    assert m.failsafe == FailsafeConfig("rtl")
    assert m.vehicles[0].mavlink_url == "udpin://0.0.0.0:14540" and m.vehicles[0].sysid == 1
    assert m.vehicles[1].mavlink_url is None and m.vehicles[1].sysid is None
    assert m.warnings == ()
    assert isinstance(m.network.stale_after_s, float) and isinstance(m.convergence.hold_s, float)
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.vehicles[0].sysid = 2  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.network.stale_after_s = 1.0  # type: ignore[misc]


def test_new_sections_can_be_empty() -> None:
    m = parse(BASE + "network:\nfailsafe:\nconvergence: {timeout_s: 30}\n")
    assert m.network == NetworkConfig() and m.failsafe == FailsafeConfig()
    assert m.convergence.hold_s == 2.0


def test_choice_constants_match_what_the_agents_accept() -> None:
    # The vehicle link maps failsafe.offboard_loss to PX4's COM_OBL_RC_ACT.
    from swarmlink.transport.vehicle_link import OFFBOARD_LOSS_ACTIONS

    assert set(OFFBOARD_LOSS) == set(OFFBOARD_LOSS_ACTIONS)
    assert ON_CONVERGED == ("land", "hold")


@pytest.mark.parametrize("value, rest", [
    ("-1", r"must be >= 0; got -1"),
    ("-0.5", r"must be >= 0; got -0\.5"),
    (".inf", r"must be a finite number; got inf"),
    (".nan", r"must be a finite number; got nan"),
    ("yes", r"must be a number; got true \(YAML reads yes/no/on/off/true/false as booleans\)"),
    ("'2 s'", r"must be a number; got '2 s'"),
])
def test_hold_s_must_be_a_finite_non_negative_number(value: str, rest: str) -> None:
    with raises_at(17, "convergence.hold_s", rest):
        parse(BASE + f"convergence: {{hold_s: {value}}}\n")


def test_on_converged_must_be_land_or_hold() -> None:
    with raises_at(17, "on_converged", r"must be one of land, hold; got 'lnad' "
                                       r"\(did you mean 'land'\?\)"):
        parse(BASE + "on_converged: lnad\n")
    with raises_at(17, "on_converged", r"must be one of land, hold; got 'fly'"):
        parse(BASE + "on_converged: fly\n")
    with raises_at(17, "on_converged", r"must be a string; got 3"):
        parse(BASE + "on_converged: 3\n")


def test_offboard_loss_must_be_hold_land_or_rtl() -> None:
    with raises_at(18, "failsafe.offboard_loss", r"must be one of hold, land, rtl; got 'rtn' "
                                                 r"\(did you mean 'rtl'\?\)"):
        parse(BASE + "failsafe:\n  offboard_loss: rtn\n")
    with raises_at(17, "failsafe.offboard_loss", r"must be one of hold, land, rtl; got 'RTL'"):
        parse(BASE + "failsafe: {offboard_loss: RTL}\n")
    with raises_at(17, "failsafe", r"unknown key 'offboard_lost'; did you mean 'offboard_loss'\?"):
        parse(BASE + "failsafe: {offboard_lost: rtl}\n")
    with raises_at(17, "failsafe", r"must be a mapping with keys offboard_loss; got 'land'"):
        parse(BASE + "failsafe: land\n")


def test_new_top_level_keys_are_suggested_when_misspelt() -> None:
    with raises_at(17, "mission", r"unknown key 'on_convergd'; did you mean 'on_converged'\?"):
        parse(BASE + "on_convergd: land\n")
    with raises_at(17, "mission", r"unknown key 'netwrk'; did you mean 'network'\?"):
        parse(BASE + "netwrk: {stale_after_s: 1}\n")
    with raises_at(17, "convergence", r"unknown key 'hold'; did you mean 'hold_s'\?"):
        parse(BASE + "convergence: {hold: 1}\n")


@pytest.mark.parametrize("value, rest", [
    ("0", r"must be > 0; got 0"),
    ("-1", r"must be > 0; got -1"),
    (".inf", r"must be a finite number; got inf"),
    ("off", r"must be a number; got false \(YAML reads yes/no/on/off/true/false as booleans\)"),
])
def test_stale_after_s_must_be_a_positive_finite_number(value: str, rest: str) -> None:
    with raises_at(18, "network.stale_after_s", rest):
        parse(BASE + f"network:\n  stale_after_s: {value}\n")


def test_stale_after_s_below_two_control_periods_is_warned() -> None:
    m = parse(BASE + "network: {stale_after_s: 0.05}\n")  # rate_hz 20: 2 periods = 0.1 s
    assert m.warnings == (
        "m.yaml:17: network.stale_after_s: 0.05 s is less than 2 control periods "
        "(2/rate_hz = 0.1 s), so a single late message would make a neighbour stale; raise it "
        "to at least 0.1 s (or raise control.rate_hz)",)
    assert parse(BASE + "network: {stale_after_s: 0.1}\n").warnings == ()  # exactly 2 periods


def test_the_default_stale_after_s_is_judged_against_a_slow_control_rate() -> None:
    text = edit(BASE, "  max_speed: 1.0", "  max_speed: 1.0\n  rate_hz: 2\n  gain: 0.5")
    m = parse(text)  # 2 periods = 1 s > the default 0.5 s; blamed on control.rate_hz (line 6)
    assert m.warnings == (
        "m.yaml:6: network.stale_after_s: 0.5 s (the default) is less than 2 control periods "
        "(2/rate_hz = 1 s), so a single late message would make a neighbour stale; raise it to "
        "at least 1 s (or raise control.rate_hz)",)
    assert parse(text + "network: {stale_after_s: 1.0}\n").warnings == ()


def test_stale_after_s_above_five_seconds_is_warned() -> None:
    m = parse(BASE + "network:\n  stale_after_s: 6\n")
    assert m.warnings == ("m.yaml:18: network.stale_after_s: 6 s is more than 5 s, so a dead "
                          "neighbour would go unnoticed for long; lower it",)
    assert parse(BASE + "network: {stale_after_s: 5}\n").warnings == ()


@pytest.mark.parametrize("url", [
    "udpin://0.0.0.0:14540",
    "udpout://127.0.0.1:14580",
    "udp://0.0.0.0:14541",
    "udpin:0.0.0.0:14540",
    "udpout:vehicle-3.local:1",
    "udpin://[::1]:65535",
])
def test_mavlink_accepts_the_udp_forms(url: str) -> None:
    from swarmlink.transport.vehicle_link import parse_mavlink_url

    assert parse(with_r1(f"mavlink: '{url}'")).vehicles[0].mavlink_url == url
    parse_mavlink_url(url)  # and the vehicle link reads every URL the mission accepts


FORMS = ("udpin://HOST:PORT, udpout://HOST:PORT, udp://HOST:PORT, udpin:HOST:PORT, "
         "udpout:HOST:PORT")


@pytest.mark.parametrize("url, rest", [
    ("serial:///dev/ttyS0:57600", rf"must be a UDP MAVLink endpoint: {re.escape(FORMS)} "
                                  r"\(serial links are not supported yet\); got 'serial:///dev/ttyS0:57600'"),
    ("tcp://127.0.0.1:5760", rf"must be a UDP MAVLink endpoint: {re.escape(FORMS)}; "
                             r"got 'tcp://127.0.0.1:5760'"),
    ("udp:0.0.0.0:14540", rf"must be a UDP MAVLink endpoint: {re.escape(FORMS)}; got 'udp:0.0.0.0:14540'"),
    ("udpin://0.0.0.0", rf"must be a UDP MAVLink endpoint: {re.escape(FORMS)}; got 'udpin://0.0.0.0'"),
    ("udpin://:14540", rf"must be a UDP MAVLink endpoint: {re.escape(FORMS)}; got 'udpin://:14540'"),
    ("udpin://0.0.0.0:port", rf"must be a UDP MAVLink endpoint: {re.escape(FORMS)}; "
                             r"got 'udpin://0.0.0.0:port'"),
    ("udpin://0.0.0.0:0", r"port must be in 1\.\.65535; got 0 in 'udpin://0.0.0.0:0'"),
    ("udpout://127.0.0.1:65536", r"port must be in 1\.\.65535; got 65536 in 'udpout://127.0.0.1:65536'"),
    # as the vehicle link reads ports: at most five digits
    ("udpin://0.0.0.0:014540", r"port must be in 1\.\.65535; got 14540 in 'udpin://0.0.0.0:014540'"),
])
def test_mavlink_refuses_other_forms_and_ports(url: str, rest: str) -> None:
    with raises_at(11, "vehicles[0].mavlink", rest):
        parse(with_r1(f"mavlink: '{url}'"))


def test_mavlink_must_be_a_string() -> None:
    with raises_at(11, "vehicles[0].mavlink", r"must be a string; got 14540"):
        parse(with_r1("mavlink: 14540"))


@pytest.mark.parametrize("value, rest", [
    ("0", r"must be an integer MAVLink system id in 1\.\.254 \(0 addresses every system, and "
          r"MAVSDK drops it\); got 0"),
    ("255", r"must be an integer MAVLink system id in 1\.\.254 \(255 is the ground stations' id "
            r"by convention\); got 255"),
    ("256", r"must be an integer MAVLink system id in 1\.\.254; got 256"),
    ("-3", r"must be an integer MAVLink system id in 1\.\.254; got -3"),
    ("2.0", r"must be an integer MAVLink system id in 1\.\.254; got 2\.0"),
    ("'2'", r"must be an integer MAVLink system id in 1\.\.254; got '2'"),
    ("true", r"must be an integer MAVLink system id in 1\.\.254; got true"),
])
def test_sysid_must_be_an_integer_from_1_to_254(value: str, rest: str) -> None:
    with raises_at(11, "vehicles[0].sysid", rest):
        parse(with_r1(f"sysid: {value}"))


def test_sysid_must_be_unique_across_vehicles() -> None:
    text = edit(with_r1("sysid: 3"), "    target: [0.0, 4.0, -5.0]",
                "    target: [0.0, 4.0, -5.0]\n    sysid: 3")
    with raises_at(18, "vehicles[2].sysid", r"duplicate sysid \(first used by vehicles\[0\] \(r1\) "
                                            r"on line 11\); each vehicle needs its own MAVLink "
                                            r"system id; got 3"):
        parse(text)
    assert parse(text.replace("sysid: 3\n", "sysid: 4\n", 1)).warnings == ()


def test_sysid_245_is_warned_as_mavsdk_own_id() -> None:
    m = parse(with_r1("sysid: 245"))
    assert m.vehicles[0].sysid == 245
    assert m.warnings == ("m.yaml:11: vehicles[0].sysid: sysid 245 is MAVSDK's own (ground "
                          "station) system id, so a MAVSDK link would take this vehicle's messages "
                          "for its own; choose another id",)


def test_summary_states_the_new_fields() -> None:
    text = (with_r1("mavlink: udpout://127.0.0.1:14580", "sysid: 7")
            + "convergence: {hold_s: 0.5}\non_converged: hold\nnetwork: {stale_after_s: 1}\n"
            "failsafe: {offboard_loss: rtl}\n")
    lines = summarize_mission(parse(text))
    assert "on converged: hold the formation 0.5 s, then hold until stopped" in lines
    assert "network: a neighbour is stale after 1 s (20 control periods)" in lines
    assert "failsafe: on offboard loss PX4 does rtl (return to launch) (COM_OBL_RC_ACT)" in lines
    assert "mavlink: 1 of 3 vehicles set (r1 udpout://127.0.0.1:14580 sysid 7)" in lines
    only_sysid = summarize_mission(parse(with_r1("sysid: 9")))
    assert "mavlink: 1 of 3 vehicles set (r1 default endpoint sysid 9)" in only_sysid


def test_the_schema_docs_example_shows_the_issue_4_fields() -> None:
    readme = (Path(__file__).parents[2] / "docs" / "mission-schema.md").read_text(encoding="utf-8")
    section = readme.split("<!-- mission-schema:begin -->")[1].split("<!-- mission-schema:end -->")[0]
    m = parse_mission(section.split("```yaml\n")[1].split("```")[0], "docs/mission-schema.md")
    assert m.convergence.hold_s == 2.0 and m.on_converged == "land"
    assert m.network == NetworkConfig() and m.failsafe == FailsafeConfig()
    assert (m.vehicles[0].mavlink_url, m.vehicles[0].sysid) == ("udpin://0.0.0.0:14540", 1)
    for field in ("convergence.hold_s", "on_converged", "network.stale_after_s",
                  "failsafe.offboard_loss", "vehicles[k].mavlink", "vehicles[k].sysid"):
        assert f"| `{field}` |" in section


# --- issue 11: the tolerance as a formation error ------------------------------------------------


def test_tolerance_m_sets_the_tolerance_in_v_from_metres_of_formation_error() -> None:
    from swarmlink.control.tasks import lyapunov, prepare_edges

    m = parse(BASE + "convergence: {tolerance_m: 0.1, timeout_s: 30}\n")
    assert m.convergence.tolerance_m == 0.1
    # Three edges, each off by 0.1 m: V = 3 * 0.1^2 / 2.
    assert m.convergence.tolerance == pytest.approx(0.015)
    shifted = m.targets_ned_m()
    shifted[0, 0] += 0.1  # r1 off by 0.1 m: two of the three edges off by 0.1 m
    v = lyapunov(prepare_edges("relative_position", m.targets_ned_m(), m.edge_array()), shifted)
    assert m.formation_error_m(v) == pytest.approx(0.1 * np.sqrt(2 / 3))
    assert "a formation error of 0.1 m, convergence.tolerance_m 0.1" in \
        "\n".join(summarize_mission(m))


def test_tolerance_m_of_a_distance_task_is_the_side_length_error() -> None:
    from swarmlink.control.tasks import lyapunov, prepare_edges

    text = formation("distance", ["[0, 0, -5]", "[6, 0, -5]", "[0, 8, -5]"])
    m = parse(text + "convergence: {tolerance_m: 0.05}\n")
    targets = m.targets_ned_m()
    stretched = targets * 1.01  # every side 1 % longer: errors of 0.06, 0.08 and 0.1 m
    v = lyapunov(prepare_edges("distance", targets, m.edge_array()), stretched)
    # The l^2-weighted RMS of the side errors, to first order.
    errors, lengths = np.array([0.06, 0.08, 0.1]), np.array([6.0, 8.0, 10.0])
    expected = np.sqrt(np.sum(lengths ** 2 * errors ** 2) / np.sum(lengths ** 2))
    assert m.formation_error_m(v) == pytest.approx(expected, rel=0.02)
    assert m.convergence.tolerance == pytest.approx(0.05 ** 2 * np.sum(lengths ** 2))


def test_tolerance_and_tolerance_m_together_are_refused() -> None:
    text = BASE + "convergence: {tolerance: 0.01, tolerance_m: 0.1}\n"
    with raises_at(17, "convergence.tolerance_m", r"give the tolerance once: as tolerance "
                   r"\(units of V\) or as tolerance_m \(metres of formation error\), not both; "
                   r"got 0\.1"):
        parse(text)
    with raises_at(17, "convergence.tolerance_m", r"must be > 0.*"):
        parse(BASE + "convergence: {tolerance_m: 0}\n")


def test_close_pairs_of_starts_are_every_pair_a_brute_force_finds_in_the_same_order() -> None:
    from swarmlink.mission import close_pairs

    rng = np.random.default_rng(0)
    for _ in range(200):
        n = int(rng.integers(0, 60))
        points = rng.uniform(0.0, float(rng.choice([0.5, 3.0, 20.0])), (n, 3))
        if rng.random() < 0.3:
            points[:, 1:] = [0.0, -5.0]  # on one line: the sweep's axis is the only spread
        within = float(rng.choice([0.2, 0.5, 1.0]))
        brute = [(i, j, float(np.linalg.norm(points[i] - points[j])))
                 for i in range(n) for j in range(i + 1, n)
                 if np.linalg.norm(points[i] - points[j]) < within]
        got = close_pairs(points, within)
        assert [(i, j) for i, j, _ in got] == [(i, j) for i, j, _ in brute]
        np.testing.assert_allclose([g for *_, g in got], [g for *_, g in brute])
