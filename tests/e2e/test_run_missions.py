"""Every kind of shipped mission flown through ``swarmlink run`` against mock vehicles.

One test flies them all at once (each on its own ports, swarm name and mock fleet), so the
suite pays for the longest flight, not the sum; three vehicles to an agent process
(``--vehicles-per-process``): with 24 agent processes on CI's two cores one agent's
telemetry went stale and its setpoint stream paused for over a second, and the mock's
offboard-loss failsafe (PX4's) took its vehicle: one mission per task in 3-D, the crossing with
obstacles and vehicle avoidance, and the paper's Fig. 5 unicycles. Each flight is judged on the
mock's ground truth, and its held formation against ``swarmlink sim`` of the same mission, so
the mock flies ideal (``--kinematics ideal``): what the simulator assumes.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from swarmlink.mission import Mission, load_mission
from swarmlink.sim import simulate

from _e2e_harness import REPO, recorded_pids
from test_run import FAST_LANDING, RUN_TIMEOUT_S, assert_no_process_left, read_truth

pytestmark = pytest.mark.e2e

MISSIONS = ["consensus-3d", "distance-3d", "bearing-3d", "crossing-3d", "paper-fig5"]
#: Agents (threads) per agent process: 9 processes for the 24 vehicles instead of 24.
VEHICLES_PER_PROCESS = 3
#: The mock tracks velocity under PX4's acceleration limits: allow its transient over max_speed.
TRACKING_SLACK_M_S = 0.2


def short(tmp_path: Path, name: str) -> Path:
    """The shipped mission with a short hold (the formation is judged before landing anyway)."""
    text = (REPO / "missions" / f"{name}.yaml").read_text()
    path = tmp_path / f"{name}.yaml"
    if "hold_s" not in text:
        text = text.replace("convergence: {", "convergence: {hold_s: 0.5, ", 1)
    path.write_text(text)
    return path


def held_formation(truth: dict[int, list[dict[str, object]]], n: int) -> np.ndarray:
    """Each vehicle's last position while flying in OFFBOARD: the formation it held."""
    held = {}
    for sysid, entries in truth.items():
        for e in entries:
            if e["mode"] == "OFFBOARD" and e["armed"] and not e["landed"]:
                held[sysid] = [float(e["north"]), float(e["east"]), float(e["down"])]
    return np.array([held[k + 1] for k in range(n)])


def assert_same_formation(mission: Mission, flown: np.ndarray) -> None:
    """The shape the swarm held is the simulator's (up to what the task leaves free)."""
    sim = simulate(mission)
    assert sim.converged
    simulated = np.array([sim.final_positions_ned_m[v] for v in mission.ids])
    edges = mission.edge_array()
    task = mission.control.task
    # What the tolerance allows, in metres of formation error (an RMS over edges).
    tolerance_m = mission.formation_error_m(mission.convergence.tolerance)
    if task == "distance":
        # Only lengths are prescribed, and unicycles end elsewhere than the simulator's
        # ideal vehicles: compare the edge lengths with the targets'.
        targets = mission.targets_ned_m()
        length = np.linalg.norm(flown[edges[:, 0]] - flown[edges[:, 1]], axis=1)
        want = np.linalg.norm(targets[edges[:, 0]] - targets[edges[:, 1]], axis=1)
        np.testing.assert_allclose(length, want, atol=max(0.15, 3 * tolerance_m))
    elif task == "consensus":
        # Gathered: neighbours as close as the tolerance says, about the simulator's centre.
        gaps = np.linalg.norm(flown[edges[:, 0]] - flown[edges[:, 1]], axis=1)
        assert np.sqrt(np.mean(gaps ** 2)) < 1.2 * tolerance_m
        np.testing.assert_allclose(flown.mean(axis=0), simulated.mean(axis=0), atol=0.5)
    else:
        np.testing.assert_allclose(flown - flown.mean(axis=0),
                                   simulated - simulated.mean(axis=0), atol=0.5)


def assert_each_shared_process_flew_its_vehicles(mission: Mission, run_dir: Path) -> int:
    """The agent processes are the vehicles in groups of ``VEHICLES_PER_PROCESS``, in mission
    order, and each printed one exit line per vehicle it flew: landed, exit 0, having reacted
    to its neighbours' news, or shed its reactions while its ticks woke late (on a busy
    two-core machine one vehicle of distance-3d, whose formation lasts 2 s, shed them for 12 of
    its 17 s and reacted never; in CI the three of one consensus-3d process shed them all).
    Returns how many vehicles reacted (the test wants some in the whole run)."""
    groups = [mission.ids[k:k + VEHICLES_PER_PROCESS]
              for k in range(0, len(mission.ids), VEHICLES_PER_PROCESS)]
    reacted = 0
    names = {f"agent-{g[0]}" if len(g) == 1 else f"agents-{g[0]}..{g[-1]}": g for g in groups}
    assert set(recorded_pids(run_dir)) == {"mock", *names}, mission.name
    for name, group in names.items():
        lines = [json.loads(line) for line in (run_dir / f"{name}.out").read_text().splitlines()
                 if line.startswith("{")]
        assert [x["vehicle"] for x in lines] == list(group), (mission.name, name)
        assert all(x["final_phase"] == "landed" and x["exit_code"] == 0
                   and (x["reactions"] > 0 or x["reactions_shed"]["s"] > 0)
                   for x in lines), (mission.name, lines)
        reacted += sum(x["reactions"] > 0 for x in lines)
    return reacted


def test_every_mission_kind_flies_to_the_simulated_formation_and_lands(tmp_path, launch, port_bases):
    runs = {}
    for name in MISSIONS:
        path = short(tmp_path, name)
        mission = load_mission(path)
        run_dir = tmp_path / f"run-{name}"
        truth = tmp_path / f"truth-{name}.jsonl"
        onboard, bind = port_bases(len(mission.vehicles))
        proc = launch(["run", str(path), "--json", "--run-dir", str(run_dir),
                       "--mavlink-port-base", str(onboard), "--mock-bind-port-base", str(bind),
                       "--truth", str(truth), "--kinematics", "ideal", "--vehicles-per-process",
                       str(VEHICLES_PER_PROCESS), "--mock-param", *FAST_LANDING], run_dir)
        runs[name] = (mission, proc, run_dir, truth)

    failures = []
    reacted = 0
    for name, (mission, proc, run_dir, truth_path) in runs.items():
        code, out, err = proc.finish(RUN_TIMEOUT_S + 60)
        if code != 0:
            failures.append(f"{name}: exit {code}\n{err[-3000:]}")
            continue
        assert_no_process_left(run_dir)
        reacted += assert_each_shared_process_flew_its_vehicles(mission, run_dir)
        truth = read_truth(truth_path)
        n = len(mission.vehicles)
        assert sorted(truth) == list(range(1, n + 1)), name
        centers = np.array([o.center_ned_m for o in mission.obstacles]).reshape(-1, 3)
        radii = np.array([o.radius_m for o in mission.obstacles])
        for sysid, entries in truth.items():
            assert entries[-1]["landed"] is True and entries[-1]["armed"] is False, (name, sysid)
            for e in entries:
                p = np.array([e["north"], e["east"], e["down"]], dtype=float)
                assert not (np.linalg.norm(centers - p, axis=1) < radii).any(), (name, e)
                if e["mode"] == "OFFBOARD":
                    speed = math.sqrt(e["v_north"] ** 2 + e["v_east"] ** 2 + e["v_down"] ** 2)
                    assert speed <= mission.control.max_speed_m_s + TRACKING_SLACK_M_S, (name, e)
        if mission.avoidance.agent_radius_m > 0:
            # Per 0.1 s of truth, the gap between every two different vehicles (the mock may
            # write a vehicle twice in one bucket, e.g. on a mode change).
            ticks: dict[float, dict[int, tuple[float, float, float]]] = {}
            for sysid, entries in truth.items():
                for e in entries:
                    if not e["landed"]:
                        ticks.setdefault(round(float(e["t"]), 1), {})[sysid] = (e["north"], e["east"], e["down"])
            gaps = [math.dist(a, b) for ps in ticks.values() for i, a in enumerate(ps.values())
                    for b in list(ps.values())[i + 1:]]
            assert min(gaps) >= mission.avoidance.agent_radius_m, (name, min(gaps))
        assert_same_formation(mission, held_formation(truth, n))
    assert not failures, "\n\n".join(failures)
    # Agents that share a process do step on their neighbours' news between ticks.
    assert reacted > 0, "no vehicle of any shared agent process reacted to its neighbours' news"
