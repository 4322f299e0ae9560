"""The secure bus of ``swarmlink run`` against rogues that join during a flight.

A real run (mock vehicles, ideal kinematics, its own throw-away credentials) flies paper-fig3
while sessions in this test try to speak for r2 through the run's router, read from the run's
``bus.json``: one with r1's real certificate (an authorised member putting on another vehicle's
keys), one with the monitor's (which may only read), one with a certificate of another CA, and
one on plain TCP. Every forged state names an impossible position (the obstacle's centre), the
largest seq and a stamp from the future: had one reached an agent, r2's neighbours would have
steered toward it or locked the real r2 out. The run must fly as if the rogues were not there:
the simulator's time and shape, no message dropped (the forgeries never reached an agent's bus),
nobody stale.
"""

from __future__ import annotations

import dataclasses
import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from swarmlink.messages import AgentState, encode_state
from swarmlink.mission import load_mission
from swarmlink.security.credentials import MONITOR_IDENTITY, CredentialLayout, make_credentials
from swarmlink.sim import simulate
from swarmlink.transport.zenoh_bus import alive_key, state_key, state_selector
from swarmlink.transport.zenoh_security import secure_config

from _e2e_harness import wait_until
from test_run import LANDED, RUN_TIMEOUT_S, reduced_fig3, run_args

pytestmark = pytest.mark.e2e


def rogue_config(endpoint: str, layout: CredentialLayout | None, identity: str, swarm: str,
                 ids: tuple[str, ...], mode: str = "client") -> zenoh.Config:
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", "[]")  # a peer's default, tcp/, is no TLS link
    if layout is not None:
        secure_config(config, layout, identity, swarm, ids)
    return config


class Rogue:
    """A Zenoh client that publishes forged r2 states at 20 Hz (and holds r2's token) until
    stopped, and listens to every state it may read."""

    def __init__(self, name: str, config: zenoh.Config, swarm: str, forged: AgentState) -> None:
        self.name, self.swarm, self.forged = name, swarm, forged
        self.session: zenoh.Session | None = None
        self.error: str | None = None
        self.heard: list[str] = []
        self.puts = 0
        try:
            self.session = zenoh.open(config)
        except zenoh.ZError as exc:  # a client refused at the handshake raises at once
            self.error = str(exc)

    def run(self, stop: threading.Event) -> None:
        if self.session is None:
            return
        session, sender = self.session, self.forged.sender
        subscriber = session.declare_subscriber(state_selector(self.swarm),
                                                lambda s: self.heard.append(str(s.key_expr)))
        token = session.liveliness().declare_token(alive_key(self.swarm, sender))
        seq = self.forged.seq
        while not stop.is_set():
            state = dataclasses.replace(self.forged, seq=seq, stamp_s=time.time() + 3600.0)
            session.put(state_key(self.swarm, sender), encode_state(state))
            self.puts += 1
            seq += 1
            stop.wait(0.05)
        token.undeclare()
        subscriber.undeclare()


def test_rogues_on_the_bus_during_a_flight_change_nothing(tmp_path, launch, port_bases):
    mission_path = reduced_fig3(tmp_path)
    mission = load_mission(mission_path)
    run_dir = tmp_path / "run"
    proc = launch(run_args(mission_path, run_dir, port_bases(len(mission.vehicles)),
                           "--kinematics", "ideal"), run_dir)
    bus = wait_until(lambda: _read_json(run_dir / "bus.json"), 30.0, "the run's bus.json")
    assert bus["security"] == "mutual_tls" and bus["router"].startswith("tls/")
    creds = CredentialLayout(Path(bus["credentials"]))
    foreign = make_credentials(tmp_path / "foreign", mission.name, mission.ids)
    endpoint, plain = bus["router"], bus["router"].replace("tls/", "tcp/", 1)
    centre = mission.obstacles[0].center_ned_m
    forged = AgentState(sender="r2", seq=2**52, stamp_s=time.time(), phase="formation",
                        pos_ned_m=centre, vel_ned_m_s=(0.0, 0.0, 0.0), yaw_rad=0.0,
                        v_share=0.0, degraded=False)
    name, ids = mission.name, mission.ids
    rogues = [
        Rogue("r1 as r2", rogue_config(endpoint, creds, "r1", name, ids), name, forged),
        Rogue("monitor as r2", rogue_config(endpoint, creds, MONITOR_IDENTITY, name, ids), name,
              forged),
        # Peers keep dialling the whole flight; the router logs each kind of refusal once.
        Rogue("another swarm's CA", rogue_config(endpoint, foreign, "r2", name, ids, "peer"),
              name, forged),
        Rogue("plain tcp", rogue_config(plain, None, "", name, ids, "peer"), name, forged),
    ]
    stop = threading.Event()
    threads = [threading.Thread(target=r.run, args=(stop,), daemon=True) for r in rogues]
    for thread in threads:
        thread.start()
    try:
        code, out, err = proc.finish(RUN_TIMEOUT_S)
    finally:
        stop.set()
        for thread in threads:
            thread.join(5.0)
        for rogue in rogues:
            if rogue.session is not None:
                rogue.session.close()
    assert code == 0, f"exit {code}; stderr:\n{err[-4000:]}"
    summary = json.loads(out)

    members, outsiders = rogues[:2], rogues[2:]
    for rogue in members:  # authorised sessions: linked, hearing the swarm, putting all along
        assert rogue.error is None and rogue.puts > 100, (rogue.name, rogue.error, rogue.puts)
        assert any(k.endswith("/agent/r1/state") for k in rogue.heard), rogue.name
    for rogue in outsiders:  # refused at the handshake: no session, or one that hears no one
        others = [k for k in rogue.heard if not k.endswith("/agent/r2/state")]  # not its own
        assert rogue.error is not None or not others, (rogue.name, others[:3])
    refusals = [line for line in err.splitlines() if "refused a link from a peer" in line]
    # The router shows its certificate first, so the foreign peer is the one that refuses.
    assert any("trusts another CA" in line or "not signed by this swarm's CA" in line
               for line in refusals), err[-3000:]
    assert any("does not speak TLS" in line for line in refusals), err[-3000:]
    # "DATE TIME LEVEL [who] logger: message": the same warning twice is the same text after
    # the time stamp.
    warned = [line.split(" ", 2)[2] for line in refusals if line.split(" ", 3)[2:3] == ["WARNING"]]
    assert len(warned) == len(set(warned)) <= 3, warned  # once per reason, never per attempt

    # As if they were not there: the simulator's time and shape, nothing dropped, nobody stale.
    sim = simulate(mission)
    assert summary["converged"] and summary["ok"], summary
    assert summary["time_s"] == pytest.approx(sim.time_s, abs=1.5), (summary["time_s"], sim.time_s)
    flown = np.array([summary["final_positions"][vid] for vid in mission.ids])
    simulated = np.array([sim.final_positions_ned_m[vid] for vid in mission.ids])
    np.testing.assert_allclose(flown - flown.mean(axis=0), simulated - simulated.mean(axis=0),
                               atol=0.5)
    assert not any(summary["dropped"].values()), summary["dropped"]
    assert summary["vehicles"] == {vid: LANDED for vid in mission.ids}
    for vid in mission.ids:
        log = (run_dir / f"agent-{vid}.log").read_text()
        assert "stale" not in log, f"agent {vid} saw a neighbour go stale:\n{log[-2000:]}"


def _read_json(path: Path) -> dict[str, object] | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None
