"""``swarmlink run`` end to end: a mock fleet, one agent process per vehicle, Zenoh on loopback.

The flight is judged on the mock's ground truth (``--truth``), not on what the agents say, and
its final shape against ``swarmlink sim`` of the same mission. Every test picks its own free
ports and never binds PX4's defaults.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from swarmlink.launcher import RunOptions, run_mission
from swarmlink.mission import load_mission
from swarmlink.sim import simulate

from _e2e_harness import REPO, pid_alive, recorded_pids, wait_until
from judging import fig3_with, judge_fig3_run, settling_fig3

pytestmark = pytest.mark.e2e

SUMMARY_KEYS = {"converged", "time_s", "final_V", "final_error_m", "max_speed",
                "min_obstacle_clearance", "min_inter_agent_distance", "final_positions", "phases",
                "dropped", "vehicles", "truth", "ok", "monitor_gaps_s", "no_exit_line",
                "security", "held_time_s", "converged_entries", "ticks"}
# Faster landing and disarm than PX4's defaults keep the test short; speeds stay within
# max_speed + 0.5 m/s (take-off climbs at MPC_TKO_SPEED 1.5 m/s).
FAST_LANDING = ["MPC_LAND_SPEED=1.5", "COM_DISARM_LAND=0.5"]
RUN_TIMEOUT_S = 150.0
# A vehicle's entry in the summary after a good run on the mock.
LANDED = {"exit_code": 0, "final_phase": "landed", "restarts": 0, "landed_disarmed": True,
          "forced_disarm": False}


def reduced_fig3(tmp_path: Path) -> Path:
    """missions/paper-fig3.yaml with a short hold and a timeout that fails fast."""
    return fig3_with(tmp_path, "{tolerance: 0.01, timeout_s: 60, hold_s: 0.5}", "fig3-short.yaml")


def run_args(mission: Path, run_dir: Path, bases: tuple[int, int], *extra: str) -> list[str]:
    return ["run", str(mission), "--json", "--run-dir", str(run_dir),
            "--mavlink-port-base", str(bases[0]), "--mock-bind-port-base", str(bases[1]),
            "--mock-param", *FAST_LANDING, *extra]


def fly_to_exit_0(launch: Any, port_bases: Any, tmp_path: Path, mission_path: Path,
                  *extra: str) -> tuple[Path, Path, str]:
    """Run ``mission_path`` on the mock with a truth file; assert exit 0; (run dir, truth, stdout)."""
    run_dir, truth_path = tmp_path / "run", tmp_path / "truth.jsonl"
    vehicles = len(load_mission(mission_path).vehicles)
    proc = launch(run_args(mission_path, run_dir, port_bases(vehicles), "--truth", str(truth_path),
                           *extra), run_dir)
    code, out, err = proc.finish(RUN_TIMEOUT_S)
    assert code == 0, f"exit {code}; stderr:\n{err[-4000:]}"
    return run_dir, truth_path, out


def read_truth(path: Path) -> dict[int, list[dict[str, object]]]:
    by_sysid: dict[int, list[dict[str, object]]] = {}
    for line in path.read_text().splitlines():
        if line.strip():
            entry = json.loads(line)
            by_sysid.setdefault(int(entry["sysid"]), []).append(entry)
    return by_sysid


def assert_no_process_left(run_dir: Path) -> None:
    pids = recorded_pids(run_dir)
    assert pids, f"the launcher recorded no children in {run_dir / 'pids.json'}"
    alive = {name: pid for name, pid in pids.items() if pid_alive(pid)}
    assert not alive, f"processes left behind: {alive}"


def test_run_flies_fig3_to_the_simulated_shape_and_lands(tmp_path, launch, port_bases):
    # The ideal mock is what the simulator assumes: the flight must match it closely.
    mission_path = reduced_fig3(tmp_path)
    mission = load_mission(mission_path)
    run_dir, truth_path, out = fly_to_exit_0(launch, port_bases, tmp_path, mission_path,
                                             "--kinematics", "ideal")
    lines = out.strip().splitlines()
    assert len(lines) == 1, f"--json must print exactly one line; got {out!r}"
    summary = json.loads(lines[0])
    assert set(summary) == SUMMARY_KEYS
    # The default run is secure: its own throw-away CA in the run folder, mutual TLS links.
    assert summary["security"] == {"bus": "mutual_tls", "throwaway": True,
                                   "credentials": str(run_dir / "credentials")}
    bus = json.loads((run_dir / "bus.json").read_text())
    assert bus["router"].startswith("tls/127.0.0.1:") and bus["security"] == "mutual_tls"
    assert summary["converged"] is True and summary["ok"] is True
    assert summary["no_exit_line"] == [] and summary["monitor_gaps_s"] == 0.0
    assert summary["final_V"] < mission.convergence.tolerance
    # The convergence that held comes no earlier than the first, and is it when none was lost.
    assert summary["converged_entries"] >= 1 and summary["held_time_s"] >= summary["time_s"]
    if summary["converged_entries"] == 1:
        assert summary["held_time_s"] == summary["time_s"]
    assert summary["final_error_m"] == pytest.approx(mission.formation_error_m(summary["final_V"]),
                                                     abs=1e-6)
    assert summary["max_speed"] <= mission.control.max_speed_m_s + 1e-6
    assert summary["min_obstacle_clearance"] > 0.0
    # With exact positions the true figures are the reported ones (10 Hz samples apart).
    assert summary["truth"]["min_obstacle_clearance"] == pytest.approx(
        summary["min_obstacle_clearance"], abs=0.1)
    assert summary["truth"]["min_inter_agent_distance"] == pytest.approx(
        summary["min_inter_agent_distance"], abs=0.1)
    assert summary["vehicles"] == {vid: LANDED
                                   for vid in mission.ids}
    phases = summary["phases"]
    for phase in ("takeoff", "formation", "converged", "landing", "landed"):
        assert phase in phases, f"phase {phase!r} missing from {phases}"
    assert phases["takeoff"] < phases["formation"] < phases["converged"] < phases["landed"]
    assert all(isinstance(n, int) and n >= 0 for n in summary["dropped"].values())
    assert_no_process_left(run_dir)

    # The summary's phase times are on the run's clock, as the truth and the flight logs are:
    # the last vehicle into formation flight logged its first formation step within a tick of
    # the summary's formation time (an agent's own start comes 0.5-1.5 s after its spawn).
    first_formation_row = [
        next(float(row.split(",")[0]) for row in (run_dir / f"flight-{vid}.csv").read_text().splitlines()[1:]
             if row.split(",")[1] == "formation")
        for vid in mission.ids]
    assert max(first_formation_row) == pytest.approx(phases["formation"], abs=0.1), \
        (first_formation_row, phases)

    # Each agent stepped on its neighbours' news between ticks, and says what it cost.
    for vid in mission.ids:
        line = json.loads((run_dir / f"agent-{vid}.out").read_text().strip().splitlines()[-1])
        assert line["started_since_epoch_s"] > 0.0, line
        assert line["reactions"] > 0 and line["setpoints"] > 0, line
        assert line["phase_cpu_s"]["formation"] > 0.0 and line["max_rss_mb"] > 10.0, line
        assert 0 <= line["late_ticks"] <= line["ticks"], line
        # Per phase (what bench/bench_swarm.py reports for formation flight), the counts add up
        # to the totals: every late tick is in the phase it began in, and the ticks beyond those
        # run are the skipped ones, which are late too.
        assert sum(line["phase_late_ticks"].values()) == line["late_ticks"], line
        beyond = sum(line["phase_ticks"].values()) - line["ticks"]
        assert 0 <= beyond <= line["late_ticks"], line
        assert line["phase_ticks"]["formation"] > 0, line
        # What each part of formation flight cost, on the threads that did it: within what the
        # whole process spent in those phases.
        parts = line["formation_part_cpu_s"]
        assert sorted(parts) == ["bus_publish", "law", "mavlink_in", "mavlink_out"], line
        assert all(v > 0.0 for v in parts.values()), line
        flying_cpu_s = sum(line["phase_cpu_s"].get(p, 0.0) for p in ("formation", "converged", "holding"))
        assert sum(parts.values()) <= flying_cpu_s + 0.01, line

    # Ground truth (the mock's home is the mission origin, so its NED is the mission frame).
    truth = read_truth(truth_path)
    assert sorted(truth) == list(range(1, len(mission.vehicles) + 1))
    centers = np.array([o.center_ned_m for o in mission.obstacles]).reshape(-1, 3)
    radii = np.array([o.radius_m for o in mission.obstacles])
    speed_limit = mission.control.max_speed_m_s + 0.5
    last_offboard: dict[int, np.ndarray] = {}
    for sysid, entries in truth.items():
        assert entries[-1]["landed"] is True and entries[-1]["armed"] is False, (
            f"sysid {sysid} did not end landed and disarmed: {entries[-1]}")
        assert any(e["armed"] and not e["landed"] for e in entries), f"sysid {sysid} never flew"
        for e in entries:
            p = np.array([e["north"], e["east"], e["down"]], dtype=float)
            speed = math.sqrt(e["v_north"] ** 2 + e["v_east"] ** 2 + e["v_down"] ** 2)
            assert speed <= speed_limit + 1e-3, f"sysid {sysid} at {speed:.3f} m/s: {e}"
            inside = np.linalg.norm(centers - p, axis=1) < radii
            assert not inside.any(), f"sysid {sysid} entered an obstacle: {e}"
            if e["mode"] == "OFFBOARD" and e["armed"] and not e["landed"]:
                last_offboard[sysid] = p

    # The shape the swarm held before landing is the one the simulator flies to.
    sim = simulate(mission)
    assert sim.converged
    flown = np.array([last_offboard[k + 1] for k in range(len(mission.vehicles))])
    simulated = np.array([sim.final_positions_ned_m[vid] for vid in mission.ids])
    np.testing.assert_allclose(flown - flown.mean(axis=0), simulated - simulated.mean(axis=0),
                               atol=0.5)


def test_run_flies_fig3_on_the_px4_like_mock_as_on_real_px4(tmp_path, launch, port_bases):
    # The default mock lags and mis-estimates like PX4: judged exactly as tests/px4 judges the
    # same mission on real PX4 SITL.
    mission_path = settling_fig3(tmp_path)
    run_dir, truth_path, out = fly_to_exit_0(launch, port_bases, tmp_path, mission_path, "--seed", "3")
    assert (run_dir / "mock.cmd").read_text().split("--kinematics ")[1].startswith("px4 ")
    mission = load_mission(mission_path)
    # judge_fig3_run asserts the true clearance positive: the approach cap and the velocity-bias
    # correction keep the lagging, mis-estimating mock out of the true obstacle.
    judge_fig3_run(mission, json.loads(out), truth_path)
    assert_no_process_left(run_dir)
    assert_flight_logs_line_up_with_the_truth(mission, run_dir, truth_path, json.loads(out))


def assert_flight_logs_line_up_with_the_truth(mission: Any, run_dir: Path, truth_path: Path,
                                              summary: dict[str, Any]) -> None:
    """Each vehicle's flight log: formation ticks, commands within the limit, and what the agent
    believed within a metre of the truth at the same t (the two clocks agree); the summary's
    ``truth.estimate_error`` says the same, and warns exactly when it exceeds the mission's
    position_error (the mock mis-estimates as PX4 does)."""
    from swarmlink.flight_log import FLIGHT_LOG_COLUMNS
    from swarmlink.truth import read_truth as read_tracks

    tracks = read_tracks(truth_path)
    for k, vid in enumerate(mission.ids):
        lines = (run_dir / f"flight-{vid}.csv").read_text().splitlines()
        assert tuple(lines[0].split(",")) == FLIGHT_LOG_COLUMNS
        rows = [dict(zip(FLIGHT_LOG_COLUMNS, line.split(","))) for line in lines[1:]]
        # At the control rate through the formation flight (10 s at least on this mission).
        assert len(rows) > 10 * mission.control.rate_hz
        assert {r["phase"] for r in rows} <= {"formation", "converged", "holding"}
        t = np.array([float(r["t"]) for r in rows])
        # On one clock, never backwards; a reaction to a neighbour's news can step within the
        # same millisecond as the tick before it, so equal times are fine.
        assert np.all(np.diff(t) >= 0)
        cmd = np.array([[float(r[c]) for c in ("cmd_north", "cmd_east", "cmd_down")] for r in rows])
        # (the log keeps 0.1 mm/s per component: up to 9e-5 m/s over the limit in the norm)
        assert np.linalg.norm(cmd, axis=1).max() <= mission.control.max_speed_m_s + 1e-4
        believed = np.array([[float(r[c]) for c in ("north", "east", "down")] for r in rows])
        track = tracks[k + 1]
        assert track.times_s[0] < t[0] and t[-1] < track.times_s[-1]
        true = np.column_stack([np.interp(t, track.times_s, track.pos_ned_m[:, j]) for j in range(3)])
        assert np.percentile(np.linalg.norm(believed - true, axis=1), 95) < 1.0
        said = summary["truth"]["estimate_error"][vid]
        assert said["samples"] == len(rows)
        horizontal = np.percentile(np.hypot(*(believed - true)[:, :2].T), 99)
        assert said["horizontal_p99"] == pytest.approx(horizontal, abs=2e-3)
        assert said["vertical_max"] == pytest.approx(np.abs(believed - true)[:, 2].max(), abs=2e-3)
        assert said["horizontal_p99"] > 0.0  # the PX4-like mock's estimates are off
    worst = max(e["horizontal_p99"] for e in summary["truth"]["estimate_error"].values())
    over = worst > mission.avoidance.position_error_m
    assert (summary["truth"]["estimate_warning"] is not None) == over, summary["truth"]


def test_run_refuses_an_invalid_mission_before_starting_anything(tmp_path, launch, port_bases):
    bad = tmp_path / "bad.yaml"
    bad.write_text((REPO / "missions" / "paper-fig3.yaml").read_text()
                   .replace("max_speed: 1.0", "max_speed: -1.0"))
    run_dir = tmp_path / "run"
    proc = launch(run_args(bad, run_dir, port_bases(3)), run_dir)
    code, out, err = proc.finish(30)
    assert code == 2
    assert out == ""
    assert "error:" in err and "control.max_speed" in err, err
    assert not (run_dir / "pids.json").exists(), "processes were started for an invalid mission"


def kill_agent_in_formation(run_dir: Path, vid: str) -> int:
    """SIGKILL ``vid``'s agent once it has flown 1 s of formation (its flight log has rows);
    returns the time [s since launch] of its last formation tick before the kill."""
    log = run_dir / f"flight-{vid}.csv"

    def rows() -> list[str]:
        try:
            return log.read_text().splitlines()[1:]
        except OSError:
            return []

    # The log is flushed every 20 rows (1 s at 20 Hz).
    got = wait_until(lambda: len(rows()) >= 20 and rows(), 90, f"{vid} in formation flight")
    os.kill(recorded_pids(run_dir)[f"agent-{vid}"], signal.SIGKILL)
    return float(got[-1].split(",")[0])


def stall_agent_in_formation(run_dir: Path, vid: str, seconds: float) -> None:
    """Stop ``vid``'s agent (SIGSTOP: a machine that gives it no CPU) for ``seconds`` once it
    has flown 1 s of formation, then let it go on."""
    log = run_dir / f"flight-{vid}.csv"

    def rows() -> int:
        try:
            return len(log.read_text().splitlines()) - 1
        except OSError:
            return 0

    wait_until(lambda: rows() >= 20, 90, f"{vid} in formation flight")
    pid = recorded_pids(run_dir)[f"agent-{vid}"]
    os.kill(pid, signal.SIGSTOP)
    try:
        time.sleep(seconds)
    finally:
        os.kill(pid, signal.SIGCONT)


def test_an_agent_stalled_past_the_offboard_loss_timeout_flies_on_as_on_px4(
        tmp_path, launch, port_bases):
    # Stopped for 2.5 s, the agent sends nothing while its vehicle flies on, and the mock's
    # offboard-loss failsafe (COM_OF_LOSS_T 1 s) holds it; awake, the agent streams again and
    # the vehicle is back in OFFBOARD, as PX4 SITL did with the same stall (Hold for 2 s, then
    # Offboard: PX4's offboard loss is a mode fallback that clears with its condition). The
    # swarm converges and lands, and the summary counts the ticks r2 never ran.
    mission_path = reduced_fig3(tmp_path)
    run_dir, truth_path = tmp_path / "run", tmp_path / "truth.jsonl"
    proc = launch(run_args(mission_path, run_dir, port_bases(3), "--truth", str(truth_path),
                           "--kinematics", "ideal"), run_dir)
    stall_agent_in_formation(run_dir, "r2", 2.5)
    code, out, err = proc.finish(RUN_TIMEOUT_S)

    assert code == 0, f"exit {code}; stderr:\n{err[-4000:]}"
    summary = json.loads(out)
    assert summary["ok"] is True and summary["vehicles"] == {vid: LANDED for vid in ("r1", "r2", "r3")}
    modes = [e["mode"] for e in read_truth(truth_path)[2]]
    held = modes.index("AUTO.LOITER", modes.index("OFFBOARD"))
    assert "OFFBOARD" in modes[held:], "r2 never went back to OFFBOARD after the failsafe's Hold"
    ticks = summary["ticks"]
    assert ticks["most_late"]["vehicle"] == "r2" and ticks["most_late"]["late"] >= 40, ticks
    assert ticks["formation_late"] >= 40 and ticks["late"] >= ticks["formation_late"], ticks
    assert_all_landed_and_disarmed(truth_path, 3)
    assert_no_process_left(run_dir)


def test_run_starts_a_killed_agent_again_which_takes_its_airborne_vehicle_over(
        tmp_path, launch, port_bases):
    mission_path = reduced_fig3(tmp_path)
    mission = load_mission(mission_path)
    run_dir = tmp_path / "run"
    truth_path = tmp_path / "truth.jsonl"
    proc = launch(run_args(mission_path, run_dir, port_bases(3), "--truth", str(truth_path),
                           "--kinematics", "ideal"), run_dir)
    killed_s = kill_agent_in_formation(run_dir, "r2")
    summary, err = finished_summary(proc, mission.ids, code=0, converged=True, restarts={"r2": 1})
    assert "agent r2 died" in err and "starting it again (1 of 2)" in err, err
    assert "agent-r2~1" in recorded_pids(run_dir)
    # Its vehicle stayed in the air (in OFFBOARD, or in PX4's offboard-loss action, Hold, if
    # the new agent took longer than COM_OF_LOSS_T) until the swarm landed, and was flown again:
    # its flight log goes on in the same file, past the kill.
    r2 = read_truth(truth_path)[2]
    after = [e for e in r2 if float(e["t"]) > killed_s]
    until_landing = after[:[e["mode"] for e in after].index("AUTO.LAND")]
    assert until_landing and all(not e["landed"] and e["armed"] for e in until_landing)
    assert {e["mode"] for e in until_landing} <= {"OFFBOARD", "AUTO.LOITER"}
    flown = [float(line.split(",")[0]) for line in
             (run_dir / "flight-r2.csv").read_text().splitlines()[1:]]
    assert max(flown) > killed_s + 1.0
    assert_all_landed_and_disarmed(truth_path, 3)
    assert_no_process_left(run_dir)


def test_run_lands_a_vehicle_whose_agent_dies_once_too_often(tmp_path, launch, port_bases):
    mission_path = reduced_fig3(tmp_path)
    mission = load_mission(mission_path)
    run_dir = tmp_path / "run"
    truth_path = tmp_path / "truth.jsonl"
    proc = launch(run_args(mission_path, run_dir, port_bases(3), "--truth", str(truth_path),
                           "--kinematics", "ideal", "--agent-restarts", "0"), run_dir)
    kill_agent_in_formation(run_dir, "r2")
    code, out, err = proc.finish(RUN_TIMEOUT_S)

    assert code == 1, f"exit {code}; stderr:\n{err[-4000:]}"
    summary = json.loads(out)
    assert summary["ok"] is False and summary["converged"] is False
    assert "agent r2 died" in err and "after 0 restarts; landing r2" in err, err
    assert "agent-r2~land" in recorded_pids(run_dir)
    # Every vehicle on the ground and disarmed, and the summary says so of each.
    assert {vid: (v["landed_disarmed"], v["restarts"]) for vid, v in summary["vehicles"].items()} \
        == {vid: (True, 0) for vid in mission.ids}
    assert_all_landed_and_disarmed(truth_path, 3)
    assert_no_process_left(run_dir)


PAIR_MISSION = """\
swarmlink: 1
name: e2e-pair
origin: {{lat: 47.397742, lon: 8.545594, alt: 488.0}}
control: {{task: relative_position, max_speed: 1.0, rate_hz: 20}}
graph: complete
vehicles:
  - {{id: a, start: [0.0, 0.0, -2.5], target: [0.0, 0.0, -2.5]{a_link}}}
  - {{id: b, start: [0.0, 4.0, -2.5], target: [0.0, 2.0, -2.5]{b_link}}}
convergence: {{tolerance: 0.01, timeout_s: 30, hold_s: 0.5}}
"""


def finished_summary(proc: Any, ids: tuple[str, ...], *, code: int, converged: bool,
                     restarts: dict[str, int] | None = None) -> tuple[dict[str, Any], str]:
    """Wait for a run to end; check its exit code, that it converged or not, and that every
    agent landed and exited 0 (after ``restarts``). Returns the JSON summary and stderr."""
    got, out, err = proc.finish(RUN_TIMEOUT_S)
    assert got == code, f"exit {got}; stderr:\n{err[-4000:]}"
    summary = json.loads(out)
    assert summary["converged"] is converged
    assert summary["ok"] is (code == 0)
    assert summary["vehicles"] == {vid: {**LANDED, "restarts": (restarts or {}).get(vid, 0)}
                                   for vid in ids}
    return summary, err


def pair_mission(tmp_path: Path, links: tuple[str, str] = ("", "")) -> Path:
    """Two vehicles 4 m apart closing to 2 m at 2.5 m altitude: a short flight."""
    path = tmp_path / "pair.yaml"
    path.write_text(PAIR_MISSION.format(a_link=links[0], b_link=links[1]))
    return path


def assert_all_landed_and_disarmed(truth_path: Path, count: int) -> None:
    truth = read_truth(truth_path)
    assert len(truth) == count, f"truth has sysids {sorted(truth)}"
    for sysid, entries in truth.items():
        assert entries[-1]["landed"] is True and entries[-1]["armed"] is False, (
            f"sysid {sysid} did not end landed and disarmed: {entries[-1]}")


def _sigterm_run(tmp_path: Path, launch: Any, port_bases: Any, mission_path: Path,
                 ready: Callable[[dict[int, list[dict[str, Any]]]], bool], what: str,
                 *extra: str) -> None:
    """Start a run, SIGTERM the launcher once ``ready(truth)``, check that everyone landed."""
    mission = load_mission(mission_path)
    run_dir = tmp_path / "run"
    truth_path = tmp_path / "truth.jsonl"
    proc = launch(run_args(mission_path, run_dir, port_bases(len(mission.vehicles)),
                           "--truth", str(truth_path), *extra), run_dir)

    def truth_ready() -> bool:
        try:
            truth = read_truth(truth_path)
        except (OSError, ValueError):  # a line may be half written
            return False
        return len(truth) == len(mission.vehicles) and ready(truth)

    wait_until(truth_ready, 60, what)
    proc.popen.send_signal(signal.SIGTERM)  # the launcher only, as a service manager would
    # The agents were asked to stop (SIGINT), not killed: they landed and exited 0.
    _, err = finished_summary(proc, mission.ids, code=1, converged=False)
    assert "interrupted" in err, err
    assert_all_landed_and_disarmed(truth_path, len(mission.vehicles))
    assert_no_process_left(run_dir)


def test_run_lands_everyone_and_fails_on_sigterm_in_formation_flight(tmp_path, launch,
                                                                    port_bases):
    # r1 and r2 fly from one process, r3 from its own: the signal reaches every vehicle of both
    # kinds of agent process (one flight for both, to spare the suite a second).
    _sigterm_run(tmp_path, launch, port_bases, reduced_fig3(tmp_path),
                 lambda truth: all(entries[-1]["mode"] == "OFFBOARD" for entries in truth.values()),
                 "every vehicle in OFFBOARD", "--vehicles-per-process", "2")
    assert sorted(p.name for p in (tmp_path / "run").glob("agent*.out")) == [
        "agent-r3.out", "agents-r1..r2.out"]


def test_run_lands_everyone_on_sigterm_during_takeoff(tmp_path, launch, port_bases):
    _sigterm_run(tmp_path, launch, port_bases, pair_mission(tmp_path),
                 lambda truth: all(not entries[-1]["landed"] for entries in truth.values()),
                 "every vehicle off the ground")


def test_run_no_mock_flies_the_vehicles_named_in_the_mission_with_mavsdk(tmp_path, launch, port_bases):
    onboard, bind = port_bases(2)
    links = (f", mavlink: 'udpin://127.0.0.1:{onboard}', sysid: 7",
             f", mavlink: 'udpin://127.0.0.1:{onboard + 1}', sysid: 8")
    mission_path = pair_mission(tmp_path, links)
    truth_path = tmp_path / "truth.jsonl"
    # The "real" vehicles: a fleet the launcher knows nothing about, on sysids 7 and 8, on a
    # field 3 m above the mission origin's altitude (488 m).
    fleet = launch(["--count", "2", "--sysid", "7", "--home", "47.397742,8.545594,491",
                    "--spawn", "0,0", "0,4", "--onboard-port", str(onboard),
                    "--bind-port", str(bind), "--no-gcs", "--truth", str(truth_path),
                    "--param", *FAST_LANDING], module="mock_vehicle")
    run_dir = tmp_path / "run"
    # The onboard ports are the mission's; point the SITL defaults somewhere unused anyway.
    # MAVSDK here (pymavlink flies the other tests): --backend reaches the agents.
    proc = launch(["run", str(mission_path), "--json", "--no-mock", "--run-dir", str(run_dir),
                   "--mavlink-port-base", str(bind + 10), "--backend", "mavsdk"], run_dir)
    code, out, err = proc.finish(RUN_TIMEOUT_S)

    assert code == 0, f"exit {code}; stderr:\n{err[-4000:]}"
    summary = json.loads(out)
    assert summary["converged"] is True
    # Nothing sees these vehicles' truth: the summary says so rather than guess.
    assert summary["vehicles"] == {vid: {"exit_code": 0, "final_phase": "landed", "restarts": 0,
                                         "landed_disarmed": None, "forced_disarm": False}
                                   for vid in ("a", "b")}
    assert "mock" not in recorded_pids(run_dir)
    assert "--backend mavsdk" in (run_dir / "agent-a.cmd").read_text()
    assert_no_process_left(run_dir)
    fleet.popen.send_signal(signal.SIGINT)
    assert fleet.finish(30)[0] == 0
    assert_all_landed_and_disarmed(truth_path, 2)
    assert sorted(read_truth(truth_path)) == [7, 8]
    # They took off 2.5 m above the ground they stand on (the truth's down is about it), not to
    # 2.5 m above the origin's altitude, which is 0.5 m underground here.
    for sysid, entries in read_truth(truth_path).items():
        highest = max(-float(e["down"]) for e in entries)
        assert 2.0 < highest < 3.2, (sysid, highest)
    assert "the ground it stands on is +3.0 m from the mission origin's altitude" in (
        run_dir / "agent-a.log").read_text()


def test_run_says_which_port_is_taken_and_starts_no_vehicle(tmp_path, launch, port_bases):
    onboard, bind = port_bases(3)
    mission_path = reduced_fig3(tmp_path)
    run_dir = tmp_path / "run"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as squatter:
        squatter.bind(("127.0.0.1", onboard + 1))
        code, out, err = launch(run_args(mission_path, run_dir, (onboard, bind)),
                                run_dir).finish(30)
    assert code == 1
    assert out == ""
    assert f"127.0.0.1:{onboard + 1}" in err and "--mavlink-port-base" in err, err
    assert "mock" not in recorded_pids(run_dir)


def test_run_ends_a_holding_swarm_on_ctrl_c_as_a_success(tmp_path, launch, port_bases):
    mission_path = pair_mission(tmp_path)
    mission_path.write_text(mission_path.read_text() + "on_converged: hold\n")
    run_dir = tmp_path / "run"
    truth_path = tmp_path / "truth.jsonl"
    proc = launch(run_args(mission_path, run_dir, port_bases(2), "--truth", str(truth_path)),
                  run_dir)

    def holding() -> bool:
        logs = [run_dir / f"agent-{vid}.log" for vid in ("a", "b")]
        return all(p.exists() and "-> holding" in p.read_text() for p in logs)

    wait_until(holding, 60, "both agents holding the converged formation")
    proc.popen.send_signal(signal.SIGINT)  # Ctrl-C: the children are in sessions of their own
    code, out, err = proc.finish(RUN_TIMEOUT_S)

    assert code == 0, f"exit {code}; stderr:\n{err[-4000:]}"
    summary = json.loads(out)
    assert summary["converged"] is True
    assert "holding" in summary["phases"]
    assert summary["vehicles"] == {vid: LANDED
                                   for vid in ("a", "b")}
    assert_all_landed_and_disarmed(truth_path, 2)
    assert_no_process_left(run_dir)


class RecordingView:
    """A RunView that keeps what the launcher reported (the CLI's view prints the same)."""

    def __init__(self) -> None:
        self.events: list[str] = []
        self.statuses = 0

    def status(self, status: Any) -> None:
        self.statuses += 1

    def event(self, text: str) -> None:
        self.events.append(text)


def test_run_mission_times_out_lands_everyone_and_leaves_nothing(tmp_path, port_bases,
                                                                 monkeypatch):
    # In-process, to shrink the start-up and landing allowances the CLI keeps at 60 s.
    monkeypatch.chdir(REPO)
    mission_path = pair_mission(tmp_path)
    mission_path.write_text(mission_path.read_text().replace("timeout_s: 30", "timeout_s: 0.5"))
    mission = load_mission(mission_path)
    onboard, bind = port_bases(2)
    run_dir = tmp_path / "run"
    view = RecordingView()
    result = run_mission(mission, RunOptions(
        onboard_port_base=onboard, mock_bind_port_base=bind, run_dir=str(run_dir),
        mock_params=tuple(FAST_LANDING), startup_allowance_s=2.0, landing_allowance_s=0.0),
        view=view)

    assert not result.ok
    assert result.failure is not None and result.failure.startswith("timeout"), result.failure
    assert any(e.startswith("stopping: timeout") for e in view.events), view.events
    assert view.statuses > 10
    assert result.summary["converged"] is False
    assert_all_landed_and_disarmed(run_dir / "truth.jsonl", 2)
    assert_no_process_left(run_dir)


def test_a_landing_that_stalls_is_force_disarmed_on_the_ground_and_reported(tmp_path, launch,
                                                                             port_bases):
    # The mock's estimate sinks faster than PX4's land detector allows (MOCK_EKF_Z_DRIFT): on
    # the ground, PX4 would say "in the air" for ever. The agent forces the disarm and says so.
    run_dir, truth_path, out = fly_to_exit_0(launch, port_bases, tmp_path, pair_mission(tmp_path),
                                             "--mock-param", "MOCK_EKF_Z_DRIFT=0.5")
    summary = json.loads(out)
    assert summary["ok"] is True
    assert summary["vehicles"] == {vid: {**LANDED, "forced_disarm": True} for vid in ("a", "b")}
    assert "landing stalled" in (run_dir / "agent-a.log").read_text()
    # Truly on the ground when disarmed (the truth, not the sinking estimate).
    for sysid, entries in read_truth(truth_path).items():
        last_armed = max(k for k, e in enumerate(entries) if e["armed"])
        disarmed = entries[last_armed + 1]
        assert not disarmed["armed"] and disarmed["down"] > -0.2, (sysid, disarmed)
    assert_no_process_left(run_dir)
