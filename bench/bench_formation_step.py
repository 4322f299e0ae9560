"""Benchmark of one agent's formation step (``swarmlink/formation_step.py``): microseconds per step.

Run by hand; prints figures, asserts nothing:

    python bench/bench_formation_step.py
    python bench/bench_formation_step.py --sizes 30 50 --steps 5000

What a live agent pays for each step of the law (docs/benchmarks.md, "Swarm size": an agent in formation steps
2.5-2.8 times per tick): vehicle 0 of the ring that ``bench/bench_swarm.py`` flies, at its
targets with 0.3 m of noise, every other vehicle moving at 1 m/s, builds the spheres of the
vehicles near it (``vehicle_spheres``) and takes the step (``formation_step``), back to back.
"approach cap" is the mission as written (avoidance.response_time 0.6 s: every vehicle within
the cap's reach is a sphere); "no cap" the same with response_time 0 (only those within the
trigger distance).
"""

from __future__ import annotations

import dataclasses
import os
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
sys.path.insert(0, os.path.dirname(__file__))

from bench_args import machine, sizes_parser  # noqa: E402
from bench_swarm import mission_yaml  # noqa: E402

from swarmlink.control.law import initial_blend  # noqa: E402
from swarmlink.control.obstacles import empty_spheres  # noqa: E402
from swarmlink.formation_step import Star, formation_step, vehicle_spheres  # noqa: E402
from swarmlink.mission import parse_mission  # noqa: E402
from swarmlink.sim import SwarmModel, agent_reach_m  # noqa: E402


def time_steps(n: int, cap: bool, steps: int, repeats: int) -> tuple[float, int]:
    """(median microseconds per step over ``repeats``, spheres in each step)."""
    mission = parse_mission(mission_yaml(n, True), f"bench-swarm-{n}.yaml")
    if not cap:
        mission = dataclasses.replace(
            mission, avoidance=dataclasses.replace(mission.avoidance, response_time_s=0.0))
    model = SwarmModel(mission)
    rng = np.random.default_rng(1)
    pos = mission.targets_ned_m() + rng.normal(0.0, 0.3, (n, 3))
    vel = rng.normal(0.0, 1.0, (n, 3))
    vel[:, 2] = 0.0
    neighbours = [n - 1, 1]
    star = Star.of(mission.control.task, tuple(mission.ids[j] for j in neighbours),
                   mission.targets_ned_m()[[0, *neighbours]], 2 if mission.planar else 3)
    others = list(range(1, n))
    ages = np.full(n - 1, 0.02)
    av = mission.avoidance
    reach = agent_reach_m(mission, model.params)

    def step() -> int:
        spheres = vehicle_spheres(empty_spheres(), pos[0], pos[others], vel[others], ages,
                                  sphere_radius_m=model.agent_sphere_radius_m,
                                  keep_out_m=av.agent_radius_m, reach_m=reach,
                                  planar=mission.planar)
        formation_step(star, pos[0], 0.0, pos[neighbours], spheres, model.params,
                       mission.control.gain, initial_blend(1), model.dt_s, vel[0])
        return len(spheres)

    rows = step()
    per_step = []
    for _ in range(repeats):
        started = time.perf_counter()
        for _ in range(steps):
            step()
        per_step.append((time.perf_counter() - started) / steps * 1e6)
    return statistics.median(per_step), rows


def main() -> None:
    p = sizes_parser(__doc__, [50], 5)
    p.add_argument("--steps", type=int, default=2000, help="steps per repeat (default 2000)")
    args = p.parse_args()
    print(f"# {machine()}, numpy {np.__version__}; median of {args.repeats} x {args.steps} steps")
    print(f"{'vehicles':>8} {'case':<13} {'spheres':>7} {'us/step':>9}")
    for n in args.sizes:
        for cap in (True, False):
            us, rows = time_steps(n, cap, args.steps, args.repeats)
            print(f"{n:>8} {'approach cap' if cap else 'no cap':<13} {rows:>7} {us:>9.0f}", flush=True)
    print(f"reproduce: python bench/bench_formation_step.py --sizes {' '.join(map(str, args.sizes))} "
          f"--steps {args.steps} --repeats {args.repeats}")


if __name__ == "__main__":
    main()
