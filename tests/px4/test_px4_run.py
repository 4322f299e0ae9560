"""``swarmlink run --px4-sitl``: a whole mission flown on real PX4 SITL SIH, judged on SIH's truth.

One run of paper-fig3 (three PX4 instances 0-2 on PX4's own ports, so these tests run one at a
time and never beside another PX4 SITL), one of the MAVSDK backend, and one of distance-3d (four
instances) with an agent killed in flight and started again. What it must show: the launcher boots, flies and stops
real PX4; the swarm converges and lands; SIH's true states land in the truth file in the mock's
format and mission frame; the summary's true figures are those of that file; nothing is left
running. The flight is judged exactly as tests/e2e judges the same mission on the PX4-like mock
(``judging.judge_fig3_run``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import _px4

from judging import judge_fig3_run, settling_fig3
from swarmlink import px4_sitl
from swarmlink.mission import load_mission
from swarmlink.truth import read_truth

pytestmark = pytest.mark.px4

REPO = Path(__file__).resolve().parents[2]
FIG3 = REPO / "missions" / "paper-fig3.yaml"
#: The tests' PX4 parameters (``_px4.FAST_LANDING``) as these runs set them at boot.
FAST_LANDING = ["--px4-param", *_px4.FAST_LANDING]


def px4_build() -> str:
    build = os.environ.get("SWARMLINK_PX4_SITL")
    if not build:
        pytest.skip("SWARMLINK_PX4_SITL unset: set it to a PX4 SITL build folder (bin/px4, etc) "
                    "to fly real PX4")
    return build


def px4_said(run_dir: Path, lines: int = 8) -> str:
    """What each PX4 instance's console said that explains a failure (its warnings, errors and
    failsafes, e.g. SIH's sensors going silent), for the assertion message."""
    said = []
    for console in sorted(run_dir.glob("px4-*.out")):
        notable = [line.strip() for line in console.read_text(errors="replace").splitlines()
                   if any(word in line for word in ("WARN", "ERROR", "Fail", "failsafe", "Failsafe"))
                   and "[param]" not in line]  # the build's missing optional parameters, at boot
        if notable:
            said.append(f"{console.name}:\n  " + "\n  ".join(notable[-lines:]))
    return "\n".join(said) or "(no PX4 console warnings)"


def live_px4(pids: dict[str, int]) -> list[str]:
    alive = []
    for name, pid in pids.items():
        try:
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            continue
        if b"px4" in cmdline:
            alive.append(f"{name} (pid {pid})")
    return alive


def starved(run_dir: Path, attempt: int) -> bool:
    """A first run that failed because SIH starved (a PX4 console says a simulated sensor fell
    silent, px4_sitl.sensors_lost: the machine's cores were busy, not our code) is flown once
    more; a second such failure fails the test."""
    lost = px4_sitl.sensors_lost(run_dir)
    if lost and attempt == 1:
        print(f"SIH starved on this machine ({lost}); flying the run once more")
        return True
    return False


def run_swarmlink(tmp_path: Path, mission_path: Path, build: str, *extra: str,
                  timeout_s: float) -> tuple[subprocess.CompletedProcess[str], Path, Path]:
    """``swarmlink run --px4-sitl`` to its end: (process, run folder, truth file)."""
    for attempt in (1, 2):
        run_dir, truth_path = tmp_path / f"run-{attempt}", tmp_path / f"truth-{attempt}.jsonl"
        proc = subprocess.run(
            [sys.executable, "-m", "swarmlink", "run", str(mission_path), "--px4-sitl", build,
             "--json", "--run-dir", str(run_dir), "--truth", str(truth_path), *FAST_LANDING,
             *extra], capture_output=True, text=True, timeout=timeout_s, cwd=tmp_path)
        if proc.returncode == 0 or not starved(run_dir, attempt):
            break
    return proc, run_dir, truth_path


def test_paper_fig3_on_px4_sitl_converges_lands_and_records_the_truth(tmp_path):
    build = px4_build()
    mission_path = settling_fig3(tmp_path)
    mission = load_mission(str(mission_path))
    proc, run_dir, truth_path = run_swarmlink(tmp_path, mission_path, build, timeout_s=420)
    pids = json.loads((run_dir / "pids.json").read_text())["children"]
    assert not live_px4(pids), f"PX4 left running: {live_px4(pids)}"
    assert sorted(n for n in pids if n.startswith("px4-")) == ["px4-0", "px4-1", "px4-2"]
    assert proc.returncode == 0, (f"exit {proc.returncode}\n{proc.stderr[-3000:]}\n"
                                  f"PX4 said:\n{px4_said(run_dir)}")
    figures = judge_fig3_run(mission, json.loads(proc.stdout), truth_path)
    print(f"fig3 on PX4 SITL: {figures}")
    # --px4-param reached every real instance: PX4's param command echoes each change at boot.
    for k in range(3):
        console = (run_dir / f"px4-{k}.out").read_text(errors="replace")
        assert "MPC_LAND_SPEED: curr: 0.7000 -> new: 1.2000" in console, console[-2000:]
        assert "COM_DISARM_LAND: curr: 2.0000 -> new: 0.5000" in console, console[-2000:]


PAIR = """\
swarmlink: 1
name: px4-pair
control: {task: relative_position, max_speed: 1.0, rate_hz: 20}
graph: complete
vehicles:
  - {id: a, start: [0.0, -3.0, -4.0], target: [0.0, -2.0, -4.0]}
  - {id: b, start: [2.0, 3.0, -4.0], target: [0.0, 2.0, -4.0]}
convergence: {tolerance: 0.05, timeout_s: 90, hold_s: 1.0}
"""


def test_the_mavsdk_backend_flies_every_phase_on_px4_sitl(tmp_path):
    build = px4_build()
    mission_path = tmp_path / "pair.yaml"
    mission_path.write_text(PAIR)
    proc, run_dir, truth_path = run_swarmlink(tmp_path, mission_path, build, "--backend", "mavsdk",
                                              timeout_s=300)
    pids = json.loads((run_dir / "pids.json").read_text())["children"]
    assert not live_px4(pids), f"PX4 left running: {live_px4(pids)}"
    assert proc.returncode == 0, (f"exit {proc.returncode}\n{proc.stderr[-3000:]}\n"
                                  f"PX4 said:\n{px4_said(run_dir)}")
    summary = json.loads(proc.stdout)
    phases = summary["phases"]
    order = ["connect", "arm", "takeoff", "offboard", "barrier", "formation", "converged",
             "landing", "landed"]
    assert [p for p in order if p in phases] == order, phases
    assert [phases[p] for p in order] == sorted(phases[p] for p in order), phases
    for vid in ("a", "b"):
        line = json.loads((run_dir / f"agent-{vid}.out").read_text().strip().splitlines()[-1])
        assert line["exit_code"] == 0 and line["final_phase"] == "landed", line
    tracks = read_truth(truth_path)
    assert sorted(tracks) == [1, 2]
    for sysid, track in tracks.items():
        assert not track.armed[-1] and track.landed[-1], f"sysid {sysid} did not land and disarm"
        assert track.pos_ned_m[:, 2].min() < -3.0, f"sysid {sysid} never climbed (truth)"
    # The pair formed on truth: 4 m apart east, level (each frame 0.1-0.5 m off the truth).
    t = summary["phases"]["converged"]
    pa, pb = ([np.interp(t, tracks[s].times_s, tracks[s].pos_ned_m[:, k]) for k in range(3)]
              for s in (1, 2))
    np.testing.assert_allclose(np.subtract(pb, pa), [0.0, 4.0, 0.0], atol=1.2)


def test_a_3d_mission_on_px4_sitl_survives_a_killed_agent(tmp_path):
    """distance-3d (four vehicles at 4-10 m) with d2's agent SIGKILLed in formation flight: PX4
    holds d2 in the offboard-loss action, the launcher starts the agent again, it takes the
    airborne vehicle over, and the swarm converges and lands (exit 0), kept apart on truth."""
    import signal
    import time

    build = px4_build()
    mission_path = REPO / "missions" / "distance-3d.yaml"
    mission = load_mission(str(mission_path))
    for attempt in (1, 2):
        run_dir, truth_path = tmp_path / f"run-{attempt}", tmp_path / f"truth-{attempt}.jsonl"
        proc = subprocess.Popen(
            [sys.executable, "-m", "swarmlink", "run", str(mission_path), "--px4-sitl", build,
             "--json", "--run-dir", str(run_dir), "--truth", str(truth_path), *FAST_LANDING],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
            start_new_session=True)
        out = err = ""
        killed_s = None
        try:
            log, deadline = run_dir / "flight-d2.csv", time.monotonic() + 120
            while time.monotonic() < deadline and proc.poll() is None:
                if log.exists() and len(log.read_text().splitlines()) > 20:  # 1 s of formation
                    break
                time.sleep(0.05)
            if log.exists():
                killed_s = float(log.read_text().splitlines()[-1].split(",")[0])
                os.kill(json.loads((run_dir / "pids.json").read_text())["children"]["agent-d2"],
                        signal.SIGKILL)
            out, err = proc.communicate(timeout=300)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGINT)
                out, err = proc.communicate(timeout=60)
        if (killed_s is not None and proc.returncode == 0) or not starved(run_dir, attempt):
            break
    assert killed_s is not None, (f"d2 never flew formation\n{err[-3000:]}\n"
                                  f"PX4 said:\n{px4_said(run_dir)}")
    pids = json.loads((run_dir / "pids.json").read_text())["children"]
    assert not live_px4(pids), f"PX4 left running: {live_px4(pids)}"
    assert proc.returncode == 0, f"exit {proc.returncode}\n{err[-3000:]}\nPX4 said:\n{px4_said(run_dir)}"
    summary = json.loads(out)
    assert summary["ok"] is True and summary["converged"] is True
    assert summary["vehicles"]["d2"]["restarts"] == 1 and "agent-d2~1" in pids
    assert all(v["landed_disarmed"] is True for v in summary["vehicles"].values()), summary
    # d2 stayed in the air (OFFBOARD, or PX4's offboard-loss Hold while no agent streamed)
    # until the swarm landed, and flew formation again (its flight log goes on past the kill).
    d2 = [json.loads(line) for line in truth_path.read_text().splitlines()
          if line.strip() and json.loads(line).get("sysid") == 2]
    after = [r for r in d2 if r["t"] > killed_s]
    until_landing = after[:[r["mode"] for r in after].index("AUTO.LAND")]
    assert until_landing and all(r["armed"] and not r["landed"] for r in until_landing)
    assert {r["mode"] for r in until_landing} <= {"OFFBOARD", "AUTO.LOITER"}, \
        {r["mode"] for r in until_landing}
    flown = [float(line.split(",")[0]) for line in log.read_text().splitlines()[1:]]
    assert max(flown) > killed_s + 1.0
    # Kept apart, and the distances formed: as the agents saw them (their reported positions),
    # to the mission's tolerance; on truth, to what PX4's estimates allow (each vehicle's is
    # up to 0.6 m off horizontally and 0.9 m vertically: README.md "What holds on real PX4").
    assert summary["truth"]["min_inter_agent_distance"] > 1.0, summary["truth"]
    targets, edges = mission.targets_ned_m(), mission.edge_array()
    want = np.linalg.norm(targets[edges[:, 0]] - targets[edges[:, 1]], axis=1)
    final = np.array([summary["final_positions"][vid] for vid in mission.ids])
    reported = np.linalg.norm(final[edges[:, 0]] - final[edges[:, 1]], axis=1)
    # (held within 4x the tolerance in V: twice the RMS edge error, all of it on one edge at worst)
    worst_m = 2 * np.sqrt(len(edges)) * mission.formation_error_m(mission.convergence.tolerance)
    np.testing.assert_allclose(reported, want, atol=worst_m + 0.05)
    tracks = read_truth(truth_path)
    t = summary["phases"]["converged"]
    pos = np.array([[np.interp(t, tracks[s].times_s, tracks[s].pos_ned_m[:, k]) for k in range(3)]
                    for s in range(1, len(mission.vehicles) + 1)])
    lengths = np.linalg.norm(pos[edges[:, 0]] - pos[edges[:, 1]], axis=1)
    np.testing.assert_allclose(lengths, want, atol=2.0)
