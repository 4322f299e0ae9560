"""A swarm laid out as in the field, on one machine: every vehicle's agent and mock vehicle on
a "companion computer" of its own (a network namespace), routers on machines of their own, all
joined by veth links into one bridge (``_netns.Lan``). Used by the fault tests and
``bench/bench_partition.py``.

The bus is deployed as docs/swarm-bus.md's "Security" says: one ``swarmlink credentials`` folder on
the "ground station" (here ``out/credentials``), and on each machine a folder with only the
swarm's CA certificate and that machine's own certificate and key (``out/creds-NAME``); every
link is mutual TLS.
"""

from __future__ import annotations

import csv
import json
import math
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any

from _netns import Lan
from swarmlink.launcher import mission_home
from swarmlink.mission import Mission
from swarmlink.security.credentials import ROUTER_IDENTITY, CredentialLayout, make_credentials

__all__ = ["Field", "flight_gaps", "ring_mission"]

ROUTER_PORT = 7447
FAST_LANDING = ("MPC_LAND_SPEED=1.5", "COM_DISARM_LAND=0.5")


def ring_mission(n: int, *, hold_s: float = 2.0) -> str:
    """An n-vehicle ring (relative position; each vehicle hears its two ring neighbours), as
    YAML: from a squashed ring to a circle of 8 m, 0.05 m of formation error to converge."""
    radius_m = 8.0
    lines = ["swarmlink: 1", f"name: ring-{n}",
             "control: {task: relative_position, gain: 1.0, max_speed: 1.0, rate_hz: 20}",
             "graph: ring", "vehicles:"]
    for k in range(n):
        a = 2.0 * math.pi * k / n
        lines.append(f"  - {{id: v{k + 1}, start: [{0.6 * radius_m * math.cos(a):.3f}, "
                     f"{1.3 * radius_m * math.sin(a):.3f}, -5.0], target: "
                     f"[{radius_m * math.cos(a):.3f}, {radius_m * math.sin(a):.3f}, -5.0]}}")
    lines.append("avoidance: {agent_radius: 0.5}")
    lines.append(f"convergence: {{tolerance_m: 0.05, timeout_s: 120, hold_s: {hold_s:g}}}")
    return "\n".join(lines) + "\n"


def deploy(ground: CredentialLayout, identity: str, to: Path) -> CredentialLayout:
    """What one machine gets of the ground station's credentials: the CA certificate and its
    own folder (never the CA's key, nor anyone else's key), in the same layout."""
    machine = CredentialLayout(to)
    to.mkdir(parents=True, exist_ok=True)
    subprocess.run(["cp", "-a", "--parents", str(ground.ca_cert.relative_to(ground.root)),
                    str(ground.folder(identity).relative_to(ground.root)), str(to.resolve())],
                   cwd=ground.root, check=True)
    return machine


def flight_gaps(flight_log: Path, longer_than_s: float = 0.25) -> list[tuple[float, float]]:
    """(from, to) of every gap in an agent's formation setpoints (its flight log has a row per
    formation step; a hovering agent, whose neighbour is stale, steps none)."""
    with flight_log.open() as f:
        times = [float(row["t"]) for row in csv.DictReader(f)
                 if row["phase"] in ("formation", "converged", "holding")]
    return [(a, b) for a, b in zip(times, times[1:]) if b - a > longer_than_s]


class Field:
    """Routers, mock vehicles and agents of ``mission`` on a ``Lan``; everything it started is
    stopped on exit (SIGINT, then SIGKILL after a grace).

    Args:
        mission: the mission (``mission.source`` is the file the agents read).
        out: folder for each process's ``NAME.out`` / ``NAME.log``, the truth files
            (``truth-ID.jsonl``) and the agents' flight logs.
        routers: names of the router machines; the first is the ground station, every other
            one connects to it.
        kinematics: the mock vehicles' (``ideal`` or ``px4``).
        tune_tcp_for_loss: every machine runs with docs/swarm-bus.md's TCP timers for a lossy link.
    """

    def __init__(self, mission: Mission, out: Path, *, routers: Sequence[str] = ("ground", "relay"),
                 kinematics: str = "ideal", tune_tcp_for_loss: bool = False) -> None:
        self.mission = mission
        self.out = out
        self.router_names = tuple(routers)
        self.kinematics = kinematics
        self.lan = Lan([*self.router_names, *mission.ids], tune_tcp_for_loss=tune_tcp_for_loss)
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self._files: list[IO[bytes]] = []
        self.epoch_s = time.monotonic()
        home = mission_home(mission)
        self.home_arg = f"{home.lat_deg:.7f},{home.lon_deg:.7f},{home.alt_m:.7f}"

    def __enter__(self) -> Field:
        self.lan.__enter__()
        self.routers = [f"tls/{self.lan.address[h]}:{ROUTER_PORT}" for h in self.router_names]
        ground = make_credentials(self.out / "credentials", self.mission.name, self.mission.ids)
        self.credentials = {name: deploy(ground, ROUTER_IDENTITY, self.out / f"creds-{name}")
                            for name in self.router_names}
        self.credentials.update((vid, deploy(ground, vid, self.out / f"creds-{vid}"))
                                for vid in self.mission.ids)
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.stop_all()
        self.lan.close()

    def start(self, name: str, host: str, argv: list[str]) -> subprocess.Popen[bytes]:
        out = open(self.out / f"{name}.out", "wb")
        err = open(self.out / f"{name}.log", "wb")
        self._files.extend((out, err))
        proc = self.lan.hosts[host].popen(argv, stdout=out, stderr=err)
        self.procs[name] = proc
        return proc

    def start_routers(self) -> None:
        for k, name in enumerate(self.router_names):
            argv = [sys.executable, "-m", "swarmlink", "router", "--listen", self.routers[k],
                    "--mission", str(self.mission.source),
                    "--credentials", str(self.credentials[name].root)]
            if k:
                argv += ["--connect", self.routers[0]]
            self.start(f"router-{name}", name, argv)

    def start_vehicle(self, k: int) -> None:
        """The mock vehicle of vehicle k on its own machine (sysid k + 1, PX4's ports)."""
        vehicle = self.mission.vehicles[k]
        self.start(f"mock-{vehicle.id}", vehicle.id, [
            sys.executable, "-m", "mock_vehicle", "--count", "1", "--sysid", str(k + 1),
            "--home", self.home_arg, "--spawn", f"{vehicle.start_ned_m[0]},{vehicle.start_ned_m[1]}",
            "--onboard-port", "14540", "--bind-port", "14580", "--no-gcs",
            "--kinematics", self.kinematics, "--truth", str(self.out / f"truth-{vehicle.id}.jsonl"),
            "--truth-epoch", f"{self.epoch_s:.6f}", "--param", *FAST_LANDING])

    def start_agent(self, k: int, routers: Sequence[str] | None = None) -> None:
        """Vehicle k's agent, joined to ``routers`` (default: all of them)."""
        vehicle_id = self.mission.ids[k]
        argv = [sys.executable, "-m", "swarmlink", "agent", "--mission", str(self.mission.source),
                "--vehicle", vehicle_id, "--mavlink", "udpin://0.0.0.0:14540",
                "--sysid", str(k + 1), "--origin", self.home_arg,
                "--zenoh-listen", f"tls/{self.lan.address[vehicle_id]}:0",
                "--credentials", str(self.credentials[vehicle_id].root),
                "--flight-log-dir", str(self.out), "--epoch", f"{self.epoch_s:.6f}"]
        for endpoint in (self.routers if routers is None else routers):
            argv += ["--zenoh-connect", endpoint]
        self.start(f"agent-{vehicle_id}", vehicle_id, argv)

    def log(self, name: str) -> str:
        return (self.out / f"{name}.log").read_text(errors="replace")

    def agents_done(self) -> bool:
        return all(self.procs[f"agent-{v}"].poll() is not None
                   for v in self.mission.ids if f"agent-{v}" in self.procs)

    def exit_line(self, vehicle_id: str) -> dict[str, Any]:
        text = (self.out / f"agent-{vehicle_id}.out").read_text().strip()
        assert text, f"agent {vehicle_id} printed no exit line; its log:\n{self.log('agent-' + vehicle_id)[-3000:]}"
        return dict(json.loads(text.splitlines()[-1]))

    def stop_all(self, grace_s: float = 15.0) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        deadline = time.monotonic() + grace_s
        for proc in self.procs.values():
            try:
                proc.wait(timeout=max(deadline - time.monotonic(), 0.1))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
        for f in self._files:
            f.close()
        self._files.clear()
