"""Reaction latency of an agent: a neighbour's state published -> our setpoint on the socket.

Run by hand; prints figures, asserts nothing:

    python bench/bench_reaction_latency.py            # 20 s of formation flight
    python bench/bench_reaction_latency.py --seconds 60

One real agent (vehicle ``a`` of a two-vehicle relative-position mission) flies a real mock
vehicle over MAVLink and hears its neighbour ``b`` over a real Zenoh session on loopback; ``b``
is played by this script, publishing at the mission rate (20 Hz) from its own session. All
times are on this process's monotonic clock:

* zenoh:      b's publish -> a's bus callback stored it (the raw bus latency);
* processing: start of a's control tick -> its setpoint left the socket (what the agent adds
              once it looks);
* end to end: b's publish -> the first setpoint computed from it. The agent steps at a fixed
              rate, so this includes waiting for the next tick (up to one period, 50 ms).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from swarmlink.agent import Agent, AgentOptions, mission_origin, open_vehicle_link  # noqa: E402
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=20.0, help="formation flight measured")
    args = parser.parse_args()
    mission = parse_mission(json.dumps(MISSION), "latency.yaml")
    clock = MonotonicClock()
    onboard, bind = free_udp_port(), free_udp_port()
    mock = subprocess.Popen(
        [sys.executable, "-m", "mock_vehicle", "--count", "1", "--onboard-port", str(onboard),
         "--bind-port", str(bind), "--no-gcs", "--log-level", "WARNING"],
        cwd=Path(__file__).resolve().parents[1], start_new_session=True)
    published: dict[int, float] = {}
    stop = threading.Event()
    try:
        with Router("tcp/127.0.0.1:0") as router:
            endpoint = router.endpoints[0]
            options = AgentOptions(vehicle_id="a", mavlink_url=f"udpin://127.0.0.1:{onboard}", sysid=1,
                                   zenoh_connect=(endpoint,), zenoh_listen=("tcp/127.0.0.1:0",))
            neighbour = PeerBus(mission.name, "b", config=zenoh_config([endpoint], ["tcp/127.0.0.1:0"], None),
                                clock=clock, subscribe=False)

            def play_b() -> None:
                loop = RateLoop(20.0, clock)
                seq = 0
                while not stop.is_set():
                    loop.wait_next()
                    seq += 1
                    state = AgentState(sender="b", seq=seq, stamp_s=clock.wall_s(), phase="formation",
                                       pos_ned_m=(0.0, 20.0, -3.0), vel_ned_m_s=(0.0, 0.0, 0.0),
                                       yaw_rad=0.0, v_share=1.0, degraded=False)
                    published[seq] = clock.monotonic_s()
                    neighbour.publish(state)

            player = threading.Thread(target=play_b, daemon=True)
            player.start()
            with open_vehicle_link(mission, options, clock) as link, \
                    PeerBus(mission.name, "a", config=zenoh_config([endpoint], ["tcp/127.0.0.1:0"], None),
                            clock=clock, peers=mission.ids) as bus:
                agent = Agent(mission, "a", link, bus, clock, origin_alt_m=mission_origin(mission, options)[2])
                sent_at: list[float] = []
                original_send = link.send_velocity_ned

                def timed_send(vel):  # type: ignore[no-untyped-def]
                    ok = original_send(vel)
                    sent_at.append(clock.monotonic_s())
                    return ok

                link.send_velocity_ned = timed_send  # type: ignore[method-assign]
                loop = RateLoop(mission.control.rate_hz, clock)
                print("flying to the formation phase ...", flush=True)
                deadline = clock.monotonic_s() + 60.0
                while agent.phase.value != "formation" and clock.monotonic_s() < deadline:
                    loop.wait_next()
                    agent.tick(clock.monotonic_s())
                if agent.phase.value != "formation":
                    raise SystemExit(f"agent did not reach formation (phase {agent.phase.value})")
                print(f"measuring {args.seconds:g} s of formation flight ...", flush=True)
                zenoh_s: list[float] = []
                processing_s: list[float] = []
                end_to_end_s: list[float] = []
                last_seq = 0
                end = clock.monotonic_s() + args.seconds
                while clock.monotonic_s() < end:
                    loop.wait_next()
                    tick_start = clock.monotonic_s()
                    before = len(sent_at)
                    agent.tick(tick_start)
                    got = bus.snapshot().get("b")
                    if len(sent_at) == before or got is None:
                        continue
                    processing_s.append(sent_at[-1] - tick_start)
                    seq = got.state.seq
                    if seq != last_seq and seq in published:
                        zenoh_s.append(got.received_monotonic_s - published[seq])
                        end_to_end_s.append(sent_at[-1] - published[seq])
                        last_seq = seq
                agent.request_stop("benchmark done")
                while not agent.done and clock.monotonic_s() < end + 60:
                    loop.wait_next()
                    agent.tick(clock.monotonic_s())
            stop.set()
            player.join(2)
            neighbour.close()
    finally:
        mock.terminate()
        mock.wait(10)
    print(f"# reaction latency, loopback, agent at {mission.control.rate_hz:g} Hz, python "
          f"{sys.version.split()[0]}, {os.cpu_count()} cores")
    print(f"zenoh publish -> callback     {percentiles(zenoh_s)}")
    print(f"agent tick -> setpoint sent   {percentiles(processing_s)}")
    print(f"publish -> setpoint (e2e)     {percentiles(end_to_end_s)}")


if __name__ == "__main__":
    main()
