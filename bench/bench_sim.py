"""Benchmark of the offline simulator: agent-steps per second and real-time factor.

Run by hand; prints a table and asserts nothing:

    python bench/bench_sim.py                 # 10, 100, 1000 vehicles, 20 s simulated each
    python bench/bench_sim.py --sizes 1000 --sim-seconds 60

Each case is a ring graph, relative-position task: the vehicles start on a 4 m grid and each
must reach a shuffled grid point, so all fly at max speed (2 m/s) through each other.
"obstacles" adds one sphere per ten vehicles (at least three) between the grid points;
"agents" turns on vehicle-to-vehicle avoidance (agent_radius 0.5 m). Convergence is disabled (a
tolerance of 0) so every case flies exactly --sim-seconds.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import random
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from swarmlink.mission import parse_mission  # noqa: E402
from swarmlink.sim import simulate  # noqa: E402


def ring_mission(n: int, obstacles: bool, agents: bool, sim_seconds: float) -> str:
    """n vehicles on a 4 m grid; each vehicle's target is another grid point (a fixed shuffle),
    so ring neighbours want to be far from where they are: everyone flies at max speed and
    paths cross everywhere, which is the hard case for avoidance and neighbour search."""
    rng = random.Random(1)
    side = math.ceil(math.sqrt(n))
    grid = [(4.0 * (k // side), 4.0 * (k % side)) for k in range(n)]
    shuffled = grid[:]
    rng.shuffle(shuffled)
    vehicles = [
        {"id": f"v{k}", "start": [grid[k][0], grid[k][1], -10.0],
         "target": [shuffled[k][0], shuffled[k][1], -10.0]}
        for k in range(n)
    ]
    spheres = []
    if obstacles:
        cells = [(4.0 * i + 2.0, 4.0 * j + 2.0) for i in range(side - 1) for j in range(side - 1)]
        for north, east in rng.sample(cells, min(len(cells), max(3, n // 10))):
            spheres.append({"center": [north, east, -10.0], "radius": 0.6})
    doc = {
        "swarmlink": 1, "name": f"bench-{n}",
        "control": {"task": "relative_position", "gain": 1.0, "max_speed": 2.0, "rate_hz": 20},
        "graph": "ring", "vehicles": vehicles, "obstacles": spheres,
        "avoidance": {"trigger_distance": 2.0, "blend_rate": 3.0, "margin": 0.3,
                      "agent_radius": 0.5 if agents else 0.0},
        "convergence": {"tolerance": 1e-300, "timeout_s": sim_seconds},
    }
    return json.dumps(doc)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[10, 100, 1000])
    parser.add_argument("--sim-seconds", type=float, default=20.0)
    parser.add_argument("--repeats", type=int, default=3, help="best of N runs per case")
    args = parser.parse_args()
    print(f"# swarmlink sim benchmark, python {platform.python_version()}, {os.cpu_count()} cores, "
          f"{args.sim_seconds:g} s simulated per case at 20 Hz, best of {args.repeats}")
    print(f"{'vehicles':>8} {'case':<22} {'wall s':>8} {'cpu s':>7} {'agent-steps/s':>14} "
          f"{'x real time':>12} {'min clearance m':>16} {'min gap m':>10}")
    for n in args.sizes:
        for obstacles, agents in ((False, False), (True, False), (True, True)):
            mission = parse_mission(ring_mission(n, obstacles, agents, args.sim_seconds), "bench.yaml")
            best = math.inf
            best_cpu = math.inf
            for _ in range(args.repeats):
                started, started_cpu = time.perf_counter(), time.process_time()
                result = simulate(mission)
                best = min(best, time.perf_counter() - started)
                best_cpu = min(best_cpu, time.process_time() - started_cpu)
            case = "plain" if not obstacles else "obstacles" if not agents else "obstacles+agents"
            steps = result.ticks * n
            clearance = result.min_obstacle_clearance_m
            print(f"{n:>8} {case:<22} {best:>8.3f} {best_cpu:>7.3f} {steps / best:>14,.0f} "
                  f"{result.time_s / best:>12.0f} "
                  f"{'-' if clearance is None else f'{clearance:.3f}':>16} "
                  f"{result.min_inter_agent_distance_m:>10.3f}", flush=True)


if __name__ == "__main__":
    main()
