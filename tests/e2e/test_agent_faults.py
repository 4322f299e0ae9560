"""Agents under faults: one agent killed mid-formation, and hostile messages on the bus.

Real processes on loopback: an in-process Zenoh router, one mock fleet, one ``swarmlink agent``
per vehicle. The flight is judged on the mock's ground truth (``--truth``); the agents' own
closing JSON lines supply the drop counts.
"""

from __future__ import annotations

import json
import math
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from swarmlink.clock import MonotonicClock
from swarmlink.messages import AgentState, encode_state
from swarmlink.mission import load_mission
from swarmlink.sim import simulate
from swarmlink.transport.zenoh_bus import PeerBus, Router, state_key, zenoh_config

from _e2e_harness import REPO, wait_until

pytestmark = pytest.mark.e2e

ORIGIN = "47.397742,8.545594,488.0"
FAST_LANDING = ["MPC_LAND_SPEED=1.5", "COM_DISARM_LAND=0.5"]
COM_OF_LOSS_T_S = 1.0


def fig3(tmp_path: Path, hold_s: float = 0.5) -> Path:
    text = (REPO / "missions" / "paper-fig3.yaml").read_text()
    old = "convergence: {tolerance: 0.01, timeout_s: 120}"
    assert old in text
    path = tmp_path / "fig3.yaml"
    path.write_text(text.replace(old, f"convergence: {{tolerance: 0.01, timeout_s: 60, hold_s: {hold_s}}}"))
    return path


class Swarm:
    """Router + mock fleet + one agent process per vehicle, for one test."""

    def __init__(self, launch, port_bases, tmp_path: Path, mission_path: Path) -> None:
        self.mission = load_mission(mission_path)
        self.ids = self.mission.ids
        onboard, bind = port_bases(len(self.ids))
        self.router = Router("tcp/127.0.0.1:0")
        self.endpoint = self.router.endpoints[0]
        self.truth = tmp_path / "truth.jsonl"
        spawn = [f"{v.start_ned_m[0]},{v.start_ned_m[1]}" for v in self.mission.vehicles]
        self.mock = launch(["--count", str(len(self.ids)), "--home", ORIGIN, "--spawn", *spawn,
                            "--onboard-port", str(onboard), "--bind-port", str(bind), "--no-gcs",
                            "--truth", str(self.truth), "--param", *FAST_LANDING, "--log-level",
                            # Exact positions: these tests judge the agents' reactions to
                            # centimetres and seconds, which the estimator errors of the
                            # PX4-like default would blur.
                            "WARNING", "--kinematics", "ideal"], module="mock_vehicle")
        self.agents = {
            vid: launch(["agent", "--mission", str(mission_path), "--vehicle", vid,
                         "--mavlink", f"udpin://127.0.0.1:{onboard + k}", "--sysid", str(k + 1),
                         "--origin", ORIGIN, "-e", self.endpoint, "-l", "tcp/127.0.0.1:0", "-q"])
            for k, vid in enumerate(self.ids)
        }
        self.monitor = PeerBus(self.mission.name, None, config=zenoh_config([self.endpoint], [], None),
                               clock=MonotonicClock())

    def phases(self) -> dict[str, str]:
        return {vid: r.state.phase for vid, r in self.monitor.snapshot().items()}

    def wait_all_in(self, phase: str, timeout_s: float) -> None:
        wait_until(lambda: all(self.phases().get(v) == phase for v in self.ids), timeout_s,
                   f"every agent in phase {phase}; phases {self.phases()}")

    def truth_rows(self) -> list[dict[str, object]]:
        rows = []
        for line in self.truth.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except ValueError:
                pass  # the line being written
        return rows

    def truth_now_s(self) -> float:
        """The mock's clock now (its truth lines are 10 Hz, so within 0.1 s)."""
        return float(self.truth_rows()[-1]["t"])

    def finish_agents(self, timeout_s: float) -> dict[str, dict[str, object]]:
        """Wait for every agent that is still running; their closing JSON lines."""
        out = {}
        for vid, proc in self.agents.items():
            if proc.popen.poll() is not None and proc.popen.returncode < 0:
                continue  # killed by the test
            code, stdout, stderr = proc.finish(timeout_s)
            lines = [ln for ln in stdout.splitlines() if ln.startswith("{")]
            assert lines, f"agent {vid} exited {code} without its summary; stderr:\n{stderr[-3000:]}"
            out[vid] = json.loads(lines[-1]) | {"returncode": code}
        return out

    def close(self) -> None:
        self.monitor.close()
        self.router.close()


@pytest.fixture
def swarm(launch, port_bases, tmp_path):
    made: list[Swarm] = []

    def make(mission_path: Path) -> Swarm:
        s = Swarm(launch, port_bases, tmp_path, mission_path)
        made.append(s)
        return s

    yield make
    for s in made:
        s.close()


def _speed_xy(row: dict[str, object]) -> float:
    return math.hypot(float(row["v_north"]), float(row["v_east"]))


def test_killing_an_agent_mid_formation_holds_its_vehicle_and_its_neighbours_hover(swarm, tmp_path):
    s = swarm(fig3(tmp_path))
    s.wait_all_in("formation", 60.0)
    time.sleep(1.0)  # let everyone get up to speed (1 m/s) before the kill
    victim = s.agents["r1"]
    os.killpg(victim.popen.pid, signal.SIGKILL)
    killed_at = s.truth_now_s()  # on the mock's clock, within one truth period (0.1 s)
    victim.popen.communicate(timeout=10)  # reaps it and closes its pipes

    # Neighbours notice within stale_after_s and say so on the bus.
    stale_after = s.mission.network.stale_after_s
    wait_until(lambda: all(s.monitor.snapshot()[v].state.degraded for v in ("r2", "r3")),
               stale_after + 2.0, "r2 and r3 report degraded")
    wait_until(lambda: s.truth_now_s() > killed_at + 3.0, 10.0, "three more seconds of truth")
    rows = s.truth_rows()
    by_sysid: dict[int, list[dict[str, object]]] = {}
    for row in rows:
        by_sysid.setdefault(int(row["sysid"]), []).append(row)

    # The killed agent's vehicle: offboard-loss failsafe (COM_OBL_RC_ACT = Hold) after
    # COM_OF_LOSS_T, plus one control period and the truth file's 10 Hz sampling.
    after = [r for r in by_sysid[1] if float(r["t"]) > killed_at]
    hold = next(r for r in after if r["mode"] != "OFFBOARD")
    assert hold["mode"] == "AUTO.LOITER", hold
    delay = float(hold["t"]) - killed_at
    assert COM_OF_LOSS_T_S - 0.15 <= delay <= COM_OF_LOSS_T_S + 0.05 + 0.25, delay
    settled = [r for r in after if float(r["t"]) > float(hold["t"]) + 1.5]
    assert settled and max(_speed_xy(r) for r in settled) < 0.1
    assert np.ptp([[r["north"], r["east"]] for r in settled], axis=0).max() < 0.2  # holds where it is
    assert all(r["armed"] and not r["landed"] for r in settled)

    # Its neighbours hover: horizontal speed ~0 once stale_after_s and braking have passed.
    for sysid in (2, 3):
        later = [r for r in by_sysid[sysid] if float(r["t"]) > killed_at + stale_after + 0.8]
        assert later and max(_speed_xy(r) for r in later) < 0.1, (sysid, max(_speed_xy(r) for r in later))
        assert all(r["mode"] == "OFFBOARD" for r in later)

    # Nobody collided.
    ts = sorted({float(r["t"]) for r in rows})
    pos = {int(r["sysid"]): {} for r in rows}
    for r in rows:
        pos[int(r["sysid"])][float(r["t"])] = (float(r["north"]), float(r["east"]), float(r["down"]))
    gaps = [math.dist(pos[a][t], pos[b][t]) for t in ts for a, b in ((1, 2), (1, 3), (2, 3))
            if t in pos[a] and t in pos[b]]
    assert min(gaps) > 1.0

    # The survivors land on request and exit cleanly.
    for vid in ("r2", "r3"):
        os.killpg(s.agents[vid].popen.pid, signal.SIGINT)
    results = s.finish_agents(90.0)
    assert {vid: r["returncode"] for vid, r in results.items()} == {"r2": 0, "r3": 0}
    assert all(r["final_phase"] == "landed" for r in results.values())


def _hostile_payloads(swarm_name: str) -> list[tuple[str, bytes, str]]:
    """(key, payload, the drop reason an agent must count) for each kind of bad message."""
    base = {"v": 1, "id": "r2", "sq": 10**9, "t": time.time(), "ph": "formation",
            "p": [50.0, 50.0, -5.0], "u": [0.0, 0.0, 0.0], "y": 0.0, "V": 0.0, "dg": False}
    key_r2 = state_key(swarm_name, "r2")
    key_r3 = state_key(swarm_name, "r3")
    wrong_version = dict(base, v=2)
    nan = json.dumps(base).replace("[50.0, 50.0, -5.0]", "[NaN, 50.0, -5.0]")
    return [
        (key_r2, b"\x00\xffgarbage{", "decode"),
        (key_r2, json.dumps(wrong_version).encode(), "version"),
        (key_r2, nan.encode(), "nonfinite"),
        (key_r3, json.dumps(base).encode(), "spoofed"),  # claims r2 on r3's key
    ]


def test_hostile_messages_on_the_bus_change_nothing_and_are_counted(swarm, tmp_path):
    mission_path = fig3(tmp_path)
    s = swarm(mission_path)
    payloads = _hostile_payloads(s.mission.name)
    # A valid message to check the wire format this test writes by hand is the real one.
    probe = encode_state(AgentState(sender="r2", seq=1, stamp_s=1.0, phase="formation",
                                    pos_ned_m=(0.0, 0.0, 0.0), vel_ned_m_s=(0.0, 0.0, 0.0),
                                    yaw_rad=0.0, v_share=0.0, degraded=False))
    assert set(json.loads(probe)) == set(json.loads(payloads[1][1])), "wire keys changed"

    stop = threading.Event()
    sent = {"n": 0}
    attacker = zenoh.open(zenoh_config([s.endpoint], [], None))

    def attack() -> None:
        while not stop.is_set():
            for key, payload, _ in payloads:
                attacker.put(key, payload)
                sent["n"] += 1
            stop.wait(0.02)

    thread = threading.Thread(target=attack, daemon=True)
    thread.start()
    try:
        results = s.finish_agents(120.0)
    finally:
        stop.set()
        thread.join(5)
        attacker.close()
    assert sent["n"] > 100
    assert {vid: r["returncode"] for vid, r in results.items()} == {v: 0 for v in s.ids}
    # Every agent counts the bad messages on the other agents' keys (its own key it ignores).
    for vid, r in results.items():
        dropped = r["dropped"]
        for key, _, reason in payloads:
            if not key.endswith(f"/{vid}/state"):
                assert dropped[reason] > 0, (vid, reason, dropped)

    # The flight is the one the simulator predicts: same formation, nobody near the obstacle.
    rows = s.truth_rows()
    final = {}
    for r in rows:
        final[int(r["sysid"])] = np.array([r["north"], r["east"]], dtype=float)
    expected = simulate(s.mission).final_positions_ned_m
    want = np.array([expected[v][:2] for v in s.ids])
    got = np.array([final[k + 1] for k in range(len(s.ids))])
    np.testing.assert_allclose(got - got.mean(axis=0), want - want.mean(axis=0), atol=0.3)
    centre = np.array(s.mission.obstacles[0].center_ned_m[:2])
    flying = [r for r in rows if not r["landed"]]
    clearance = min(math.dist((r["north"], r["east"]), centre) for r in flying) - s.mission.obstacles[0].radius_m
    assert clearance > 0.3
