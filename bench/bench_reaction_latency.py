"""Reaction latency of an agent: a neighbour's state published -> our setpoint on the socket,
on the plain swarm bus and on the secure one (mutual TLS and access control), side by side.

Run by hand; prints figures, asserts nothing:

    python bench/bench_reaction_latency.py                       # 20 s plain, then 20 s secure
    python bench/bench_reaction_latency.py --seconds 60 --security off
    python bench/bench_reaction_latency.py --seconds 20 --runs 3 # docs/benchmarks.md's figure

One real agent (vehicle ``a`` of a two-vehicle relative-position mission) flies a real mock
vehicle over MAVLink and hears its neighbour ``b`` over a real Zenoh session on loopback,
through a Zenoh router (with Zenoh's gossip, a and b then also link directly). ``b`` is played
by a second process (this script with ``--play-neighbour``) publishing at the mission rate
(20 Hz), each state at a random moment of its period: a real neighbour's phase against our
ticks is arbitrary, and a fixed one would sample a single phase. Times are CLOCK_MONOTONIC,
which both processes share:

* zenoh:      b's publish -> a's bus callback stored it (the raw bus latency);
* added:      a's bus callback stored it -> the first setpoint computed from it left the socket
              (what the agent adds: waking, the law, encoding, sending);
* end to end: b's publish -> that setpoint.

The agent runs its real loop (``agent.fly``): ticks at 20 Hz and a reaction step whenever b's
news arrives. Each setpoint is matched to the b state its step actually read; only states that
arrived during the measured formation flight count (the take-off before it, and with it the
first samples after the links came up, are left out).

Security modes (``--security``):

* ``off``:  plain ``tcp/`` endpoints, no credentials (as ``swarmlink run`` without them);
* ``on``:   the secure bus (``transport/zenoh_security.py``): fresh throw-away credentials
            are made in a temporary folder (removed at the end), the router, agent ``a`` and
            player ``b`` each present their own certificate on ``tls/`` endpoints, mutual TLS
            only, and every session applies the swarm's access control (``b`` may publish only
            ``agent/b/**``);
* ``both`` (default): the whole measurement plain, then secure, with the same code (one
            ``measure`` function; only the endpoints' scheme and the credentials differ).

Each run prints one block (a ``# security ...`` line, then the lines the bench always printed:
``# reaction latency ...``, ``zenoh publish -> callback ...``, ``callback -> setpoint sent ...``,
``publish -> setpoint (e2e) ...``, ``ticks ...``) and a ``setup:`` line (how long each Zenoh
session took to open, and when a first heard b). A single 20 s run's p99 rests on its ~4
largest of ~400 samples and is noisy, so ``--runs N`` repeats the measurement, alternating the
modes (plain, secure, plain, secure, ...), and the summary takes the median of the per-run
p99s. With ``both`` the summary lines are, per metric, plain p99, secure p99 and their
difference, and last::

    added p99 (secure - plain, publish -> setpoint): X.XXX ms (target < 1 ms)

The figure in docs/benchmarks.md: ``python bench/bench_reaction_latency.py --seconds 20 --runs 3`` on an
otherwise idle machine (six flights of about 35 s each).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from swarmlink.agent import Agent, AgentOptions, fly, mission_origin, open_vehicle_link  # noqa: E402
from swarmlink.clock import MonotonicClock, RateLoop  # noqa: E402
from swarmlink.messages import AgentState  # noqa: E402
from swarmlink.mission import Mission, parse_mission  # noqa: E402
from swarmlink.transport.zenoh_bus import PeerBus, Router, zenoh_config  # noqa: E402

if TYPE_CHECKING:  # the plain bus does not load the certificate code
    from swarmlink.transport.zenoh_security import BusSecurity

MISSION = {
    "swarmlink": 1, "name": "latency",
    "control": {"task": "relative_position", "gain": 0.5, "max_speed": 1.0, "rate_hz": 20},
    "graph": "path",
    "vehicles": [{"id": "a", "start": [0.0, 0.0, -3.0], "target": [0.0, 0.0, -3.0]},
                 {"id": "b", "start": [0.0, 20.0, -3.0], "target": [0.0, 4.0, -3.0]}],
    # A formation that is never reached, so the agent keeps computing real commands.
    "convergence": {"tolerance": 1e-9, "timeout_s": 600},
}
SWARM = MISSION["name"]
VEHICLES = tuple(v["id"] for v in MISSION["vehicles"])  # type: ignore[union-attr]

METRICS = (  # (label, Run attribute); the labels are the lines people parse
    ("zenoh publish -> callback      ", "zenoh_s"),
    ("callback -> setpoint sent      ", "added_s"),
    ("publish -> setpoint (e2e)      ", "end_to_end_s"),
)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def percentiles(values_s: list[float]) -> str:
    if not values_s:
        return "no samples"
    ms = np.asarray(values_s) * 1e3
    return (f"median {np.median(ms):7.3f} ms   p99 {np.percentile(ms, 99):7.3f} ms   "
            f"max {ms.max():7.3f} ms   (n={ms.size})")


def p99_ms(values_s: list[float]) -> float:
    return float(np.percentile(np.asarray(values_s) * 1e3, 99)) if values_s else float("nan")


def bus_security(credentials: Path | None, identity: str) -> BusSecurity | None:
    """``identity``'s ``BusSecurity`` on the swarm's secure bus, or None on the plain one."""
    if credentials is None:
        return None
    from swarmlink.security.credentials import CredentialLayout
    from swarmlink.transport.zenoh_security import BusSecurity

    return BusSecurity.of(CredentialLayout(credentials), identity, SWARM, VEHICLES)


def local_endpoint(credentials: Path | None) -> str:
    """Any free loopback port, ``tls/`` on the secure bus (it refuses every other link)."""
    return f"{'tcp' if credentials is None else 'tls'}/127.0.0.1:0"


def play_neighbour(endpoint: str, credentials: Path | None) -> None:
    """Publish b's state at 20 Hz until stdin closes; print '# open <s>' (how long b's session
    took to open), then 'seq monotonic_s' per publish."""
    import threading

    clock = MonotonicClock()
    done = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
    lines: list[str] = []
    config = zenoh_config([endpoint], [local_endpoint(credentials)], None,
                          security=bus_security(credentials, "b"))
    opening_s = clock.monotonic_s()
    with PeerBus(SWARM, "b", config=config, clock=clock, subscribe=False) as bus:
        lines.append(f"# open {clock.monotonic_s() - opening_s!r} {clock.monotonic_s()!r}")
        loop = RateLoop(20.0, clock)
        rng = np.random.default_rng(4)
        seq = 0
        while not done.is_set():
            loop.wait_next()
            clock.sleep_s(rng.uniform(0.0, 0.9 * loop.period_s))
            seq += 1
            state = AgentState(sender="b", seq=seq, stamp_s=clock.wall_s(), phase="formation",
                               pos_ned_m=(0.0, 20.0, -3.0), vel_ned_m_s=(0.0, 0.0, 0.0),
                               yaw_rad=0.0, v_share=1.0, degraded=False)
            lines.append(f"{seq} {clock.monotonic_s()!r}")
            bus.publish(state)
    print("\n".join(lines), flush=True)


@dataclass
class Run:
    """One measured flight: the three latencies (s) of every counted b state, and its setup."""

    secure: bool
    zenoh_s: list[float] = field(default_factory=list)
    added_s: list[float] = field(default_factory=list)
    end_to_end_s: list[float] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)
    router_open_s: float = float("nan")
    a_open_s: float = float("nan")
    b_open_s: float = float("nan")
    first_heard_s: float = float("nan")
    """From the later of a's and b's sessions being open to a storing b's first state [s]."""
    first_zenoh_s: float = float("nan")
    """That first state's publish -> callback [s]."""

    @property
    def mode(self) -> str:
        return "on" if self.secure else "off"


def measure(mission: Mission, seconds: float, credentials: Path | None) -> Run:
    """Fly agent ``a`` to formation and measure ``seconds`` of it; the secure bus (as each
    identity of ``credentials``) if that is given, else the plain one."""
    clock = MonotonicClock()
    run = Run(secure=credentials is not None)
    onboard, bind = free_udp_port(), free_udp_port()
    repo = Path(__file__).resolve().parents[1]
    listen = local_endpoint(credentials)
    mock = subprocess.Popen(
        [sys.executable, "-m", "mock_vehicle", "--count", "1", "--onboard-port", str(onboard),
         "--bind-port", str(bind), "--no-gcs", "--log-level", "WARNING"],
        cwd=repo, start_new_session=True)
    player: subprocess.Popen[str] | None = None
    received_log: list[tuple[int, float]] = []
    window = [float("inf"), float("inf")]
    summary: dict[str, Any] = {}
    try:
        opening_s = clock.monotonic_s()
        with Router(listen, security=bus_security(credentials, "@router")) as router:
            run.router_open_s = clock.monotonic_s() - opening_s
            endpoint = router.endpoints[0]
            command = [sys.executable, __file__, "--play-neighbour", endpoint]
            if credentials is not None:
                command += ["--credentials", str(credentials)]
            player = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                      text=True, start_new_session=True)
            options = AgentOptions(vehicle_id="a", mavlink_url=f"udpin://127.0.0.1:{onboard}", sysid=1,
                                   zenoh_connect=(endpoint,), zenoh_listen=(listen,))
            config = zenoh_config([endpoint], [listen], None, security=bus_security(credentials, "a"))
            with open_vehicle_link(mission, options, clock) as link:
                opening_s = clock.monotonic_s()
                with PeerBus(mission.name, "a", config=config, clock=clock, peers=mission.ids) as bus:
                    a_opened_s = clock.monotonic_s()
                    run.a_open_s = a_opened_s - opening_s
                    agent = Agent(mission, "a", link, bus, clock,
                                  origin_alt_m=mission_origin(mission, options)[2])
                    # Measurement hooks: which of b's states each step read, and when its setpoint left.
                    used_seq = [0]

                    def recording(read):  # type: ignore[no-untyped-def]
                        def wrapper(*args):  # type: ignore[no-untyped-def]
                            snap = read(*args)
                            got = snap.get("b")
                            used_seq[0] = got.state.seq if got is not None else 0
                            if got is not None:
                                received_log.append((got.state.seq, got.received_monotonic_s))
                            return snap
                        return wrapper

                    sent: list[tuple[float, int]] = []
                    original_send = link.send_velocity_ned

                    def timed_send(vel):  # type: ignore[no-untyped-def]
                        ok = original_send(vel)
                        sent.append((clock.monotonic_s(), used_seq[0]))
                        return ok

                    bus.snapshot = recording(bus.snapshot)  # type: ignore[method-assign]
                    bus.states = recording(bus.states)  # type: ignore[method-assign]
                    link.send_velocity_ned = timed_send  # type: ignore[method-assign]
                    give_up_s = clock.monotonic_s() + 60.0

                    def stop_when_done() -> str | None:
                        now_s = clock.monotonic_s()
                        if agent.phase.value == "formation" and window[0] == float("inf"):
                            window[0], window[1] = now_s, now_s + seconds
                            print(f"measuring {seconds:g} s of formation flight ...", flush=True)
                        if now_s > window[1]:
                            return "benchmark done"
                        if window[0] == float("inf") and now_s > give_up_s:
                            return "no formation phase within 60 s"
                        return None

                    print("flying to the formation phase ...", flush=True)
                    fly(agent, clock, stop_requested=stop_when_done)
                    summary = agent.summary()
            out, _ = player.communicate(timeout=10)
    finally:
        for child in (player, mock):
            if child is not None and child.poll() is None:
                child.terminate()
                try:
                    child.wait(10)
                except subprocess.TimeoutExpired:
                    child.kill()
                    child.wait(10)
    if window[0] == float("inf"):
        raise SystemExit(f"agent did not reach formation (phase {summary.get('final_phase')}, "
                         f"security {run.mode})")
    run.summary = summary
    published: dict[int, float] = {}
    b_opened_s = float("nan")
    for line in out.splitlines():
        if line.startswith("# open "):
            _, _, took, at = line.split()
            run.b_open_s, b_opened_s = float(took), float(at)
        elif line:
            seq, t = line.split()
            published[int(seq)] = float(t)
    if received_log:
        first_seq, first_t = min(received_log, key=lambda x: x[1])
        run.first_heard_s = first_t - max(a_opened_s, b_opened_s)
        if first_seq in published:
            run.first_zenoh_s = first_t - published[first_seq]
    received_at = {seq: t for seq, t in received_log if window[0] <= t <= window[1]}
    first_send: dict[int, float] = {}
    for t_s, seq in sent:
        first_send.setdefault(seq, t_s)
    for seq, t_s in received_at.items():
        if seq in published and seq in first_send:
            run.zenoh_s.append(t_s - published[seq])
            run.added_s.append(first_send[seq] - t_s)
            run.end_to_end_s.append(first_send[seq] - published[seq])
    return run


def print_run(run: Run, mission: Mission, index: int, runs: int) -> None:
    scheme = "tls/, mutual TLS and access control" if run.secure else "tcp/, plain"
    print(f"# security {run.mode} ({scheme}), run {index}/{runs}")
    print(f"# reaction latency, loopback, agent at {mission.control.rate_hz:g} Hz, python "
          f"{sys.version.split()[0]}, {os.cpu_count()} cores")
    print(f"zenoh publish -> callback       {percentiles(run.zenoh_s)}")
    print(f"callback -> setpoint sent       {percentiles(run.added_s)}   <- what the agent adds")
    print(f"publish -> setpoint (e2e)       {percentiles(run.end_to_end_s)}")
    s = run.summary
    print(f"ticks {s['ticks']}, reactions {s['reactions']}, setpoints {s['setpoints']}, "
          f"late ticks {s['late_ticks']}, worst tick {s['worst_tick_ms']} ms after its time")
    print(f"setup: router open {run.router_open_s * 1e3:.1f} ms, a's session {run.a_open_s * 1e3:.1f} ms, "
          f"b's session {run.b_open_s * 1e3:.1f} ms; a heard b {run.first_heard_s * 1e3:.1f} ms after "
          f"both were open (that first state: publish -> callback {run.first_zenoh_s * 1e3:.3f} ms)",
          flush=True)


def median_p99_ms(runs: list[Run], attr: str) -> float:
    return float(np.median([p99_ms(getattr(r, attr)) for r in runs]))


def print_summary(results: list[Run]) -> None:
    by_mode = {mode: [r for r in results if r.mode == mode] for mode in ("off", "on")}
    n = max(len(v) for v in by_mode.values())
    what = "p99" if n == 1 else f"median of {n} per-run p99s"
    print()
    print(f"# summary ({what})")
    for mode, runs in by_mode.items():
        if not runs:
            continue
        for label, attr in METRICS:
            per_run = "  ".join(f"{p99_ms(getattr(r, attr)):.3f}" for r in runs)
            print(f"security {mode:3s}  {label} p99 {median_p99_ms(runs, attr):7.3f} ms   "
                  f"(per run: {per_run} ms)")
    plain, secure = by_mode["off"], by_mode["on"]
    if not (plain and secure):
        return
    print()
    for label, attr in METRICS:
        a, b = median_p99_ms(plain, attr), median_p99_ms(secure, attr)
        print(f"{label}  plain p99 {a:7.3f} ms   secure p99 {b:7.3f} ms   difference {b - a:+7.3f} ms")
    added = median_p99_ms(secure, "end_to_end_s") - median_p99_ms(plain, "end_to_end_s")
    print(f"added p99 (secure - plain, publish -> setpoint): {added:.3f} ms (target < 1 ms)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=20.0, help="formation flight measured per run")
    parser.add_argument("--security", choices=("off", "on", "both"), default="both",
                        help="plain bus, secure bus (mutual TLS and access control), or both "
                             "(default: both, side by side)")
    parser.add_argument("--runs", type=int, default=1,
                        help="runs per security mode, alternating the modes; the summary takes the "
                             "median of the per-run p99s (default 1)")
    parser.add_argument("--play-neighbour", metavar="ENDPOINT", help=argparse.SUPPRESS)
    parser.add_argument("--credentials", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.play_neighbour:
        play_neighbour(args.play_neighbour, args.credentials)
        return
    if args.runs < 1:
        parser.error("--runs must be at least 1")
    mission = parse_mission(json.dumps(MISSION), "latency.yaml")
    modes = {"off": (False,), "on": (True,), "both": (False, True)}[args.security]
    with tempfile.TemporaryDirectory(prefix="swarmlink-latency-credentials-") as folder:
        credentials: Path | None = None
        if True in modes:
            from swarmlink.security.credentials import make_credentials

            started_s = time.monotonic()
            credentials = make_credentials(folder, SWARM, VEHICLES).root
            print(f"# throw-away credentials for {', '.join(VEHICLES)}, @router, @monitor made in "
                  f"{(time.monotonic() - started_s) * 1e3:.0f} ms", flush=True)
        results: list[Run] = []
        order = [secure for _ in range(args.runs) for secure in modes]
        for k, secure in enumerate(order):
            if k:
                print()
            run = measure(mission, args.seconds, credentials if secure else None)
            results.append(run)
            print_run(run, mission, sum(r.secure == secure for r in results), args.runs)
    print_summary(results)


if __name__ == "__main__":
    main()
