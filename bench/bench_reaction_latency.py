"""Reaction latency of an agent: a neighbour's state published -> our setpoint on the socket.

Run by hand; prints figures, asserts nothing:

    python bench/bench_reaction_latency.py            # 20 s of formation flight
    python bench/bench_reaction_latency.py --seconds 60

One real agent (vehicle ``a`` of a two-vehicle relative-position mission) flies a real mock
vehicle over MAVLink and hears its neighbour ``b`` over a real Zenoh session on loopback. ``b``
is played by a second process (this script with ``--play-neighbour``) publishing at the
mission rate (20 Hz), each state at a random moment of its period: a real neighbour's phase
against our ticks is arbitrary, and a fixed one would sample a single phase. Times are
CLOCK_MONOTONIC, which both processes share:

* zenoh:      b's publish -> a's bus callback stored it (the raw bus latency);
* added:      a's bus callback stored it -> the first setpoint computed from it left the socket
              (what the agent adds: waking, the law, encoding, sending);
* end to end: b's publish -> that setpoint.

The agent runs its real loop (``agent.fly``): ticks at 20 Hz and a reaction step whenever b's
news arrives. Each setpoint is matched to the b state its step actually read; only states that
arrived during the measured formation flight count.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from swarmlink.agent import Agent, AgentOptions, fly, mission_origin, open_vehicle_link  # noqa: E402
from swarmlink.clock import MonotonicClock, RateLoop  # noqa: E402
from swarmlink.messages import AgentState  # noqa: E402
from swarmlink.mission import parse_mission  # noqa: E402
from swarmlink.transport.zenoh_bus import PeerBus, Router, zenoh_config  # noqa: E402

MISSION = {
    "swarmlink": 1, "name": "latency",
    "control": {"task": "relative_position", "gain": 0.5, "max_speed": 1.0, "rate_hz": 20},
    "graph": "path",
    "vehicles": [{"id": "a", "start": [0.0, 0.0, -3.0], "target": [0.0, 0.0, -3.0]},
                 {"id": "b", "start": [0.0, 20.0, -3.0], "target": [0.0, 4.0, -3.0]}],
    # A formation that is never reached, so the agent keeps computing real commands.
    "convergence": {"tolerance": 1e-9, "timeout_s": 600},
}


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


def play_neighbour(endpoint: str) -> None:
    """Publish b's state at 20 Hz until stdin closes; print 'seq monotonic_s' per publish."""
    import threading

    clock = MonotonicClock()
    done = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
    lines: list[str] = []
    with PeerBus("latency", "b", config=zenoh_config([endpoint], ["tcp/127.0.0.1:0"], None),
                 clock=clock, subscribe=False) as bus:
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=20.0, help="formation flight measured")
    parser.add_argument("--play-neighbour", metavar="ENDPOINT", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.play_neighbour:
        play_neighbour(args.play_neighbour)
        return
    mission = parse_mission(json.dumps(MISSION), "latency.yaml")
    clock = MonotonicClock()
    onboard, bind = free_udp_port(), free_udp_port()
    repo = Path(__file__).resolve().parents[1]
    mock = subprocess.Popen(
        [sys.executable, "-m", "mock_vehicle", "--count", "1", "--onboard-port", str(onboard),
         "--bind-port", str(bind), "--no-gcs", "--log-level", "WARNING"],
        cwd=repo, start_new_session=True)
    player: subprocess.Popen[str] | None = None
    received_log: list[tuple[int, float]] = []
    window = [float("inf"), float("inf")]
    try:
        with Router("tcp/127.0.0.1:0") as router:
            endpoint = router.endpoints[0]
            player = subprocess.Popen([sys.executable, __file__, "--play-neighbour", endpoint],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                      start_new_session=True)
            options = AgentOptions(vehicle_id="a", mavlink_url=f"udpin://127.0.0.1:{onboard}", sysid=1,
                                   zenoh_connect=(endpoint,), zenoh_listen=("tcp/127.0.0.1:0",))
            with open_vehicle_link(mission, options, clock) as link, \
                    PeerBus(mission.name, "a", config=zenoh_config([endpoint], ["tcp/127.0.0.1:0"], None),
                            clock=clock, peers=mission.ids) as bus:
                agent = Agent(mission, "a", link, bus, clock, origin_alt_m=mission_origin(mission, options)[2])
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
                        window[0], window[1] = now_s, now_s + args.seconds
                        print(f"measuring {args.seconds:g} s of formation flight ...", flush=True)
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
                child.wait(10)
    if window[0] == float("inf"):
        raise SystemExit(f"agent did not reach formation (phase {summary['final_phase']})")
    published = {int(seq): float(t) for seq, t in (line.split() for line in out.splitlines() if line)}
    received_at = {seq: t for seq, t in received_log if window[0] <= t <= window[1]}
    first_send: dict[int, float] = {}
    for t_s, seq in sent:
        first_send.setdefault(seq, t_s)
    zenoh_s, added_s, end_to_end_s = [], [], []
    for seq, t_s in received_at.items():
        if seq in published and seq in first_send:
            zenoh_s.append(t_s - published[seq])
            added_s.append(first_send[seq] - t_s)
            end_to_end_s.append(first_send[seq] - published[seq])
    print(f"# reaction latency, loopback, agent at {mission.control.rate_hz:g} Hz, python "
          f"{sys.version.split()[0]}, {os.cpu_count()} cores")
    print(f"zenoh publish -> callback       {percentiles(zenoh_s)}")
    print(f"callback -> setpoint sent       {percentiles(added_s)}   <- what the agent adds")
    print(f"publish -> setpoint (e2e)       {percentiles(end_to_end_s)}")
    print(f"ticks {summary['ticks']}, reactions {summary['reactions']}, setpoints {summary['setpoints']}, "
          f"late ticks {summary['late_ticks']}, worst tick {summary['worst_tick_ms']} ms after its time")


if __name__ == "__main__":
    main()
