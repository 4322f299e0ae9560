"""Benchmark of mission loading and of ``swarmlink sim`` as whole processes, on large swarms.

Run by hand; prints a table and asserts nothing::

    python bench/bench_mission_load.py                  # 100 and 1000 vehicles
    python bench/bench_mission_load.py --sizes 1000 --repeats 7 --sim-seconds 60

Each mission is written as a user writes one (block style, one flow mapping per vehicle, as in
missions/): a ring graph, relative_position, vehicles on a 4 m grid each bound for another grid
point, 10 obstacles, vehicle avoidance, convergence off (``tolerance`` 1e-300) so the simulator
flies exactly ``--sim-seconds``. Per size it prints the median (and worst) over ``--repeats``:

* ``load``: ``load_mission`` in this process (YAML, schema, whole-mission checks);
* ``validate``: ``python -m swarmlink validate`` as a process (interpreter and imports included);
* ``sim``: ``python -m swarmlink sim --json`` as a process, and simulated / wall time.

Targets (issue 15, 1000 vehicles): load under 0.15 s; sim at least 100x real time.
"""

from __future__ import annotations

import math
import random
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from bench_args import machine, sizes_parser  # noqa: E402
from swarmlink.mission import load_mission  # noqa: E402


def mission_text(n: int, sim_seconds: float) -> str:
    rng = random.Random(1)
    side = math.ceil(math.sqrt(n))
    grid = [(4.0 * (k // side), 4.0 * (k % side)) for k in range(n)]
    targets = grid[:]
    rng.shuffle(targets)
    lines = [f"# {n} vehicles on a ring (bench/bench_mission_load.py)", "swarmlink: 1",
             f"name: ring-{n}", "control:", "  task: relative_position", "  gain: 1.0",
             "  max_speed: 2.0", "  rate_hz: 20", "graph: ring", "vehicles:"]
    lines += [f"  - {{id: v{k}, start: [{grid[k][0]:.1f}, {grid[k][1]:.1f}, -10.0], "
              f"target: [{targets[k][0]:.1f}, {targets[k][1]:.1f}, -10.0]}}" for k in range(n)]
    cells = [(4.0 * i + 2.0, 4.0 * j + 2.0) for i in range(side - 1) for j in range(side - 1)]
    lines.append("obstacles:")
    lines += [f"  - {{center: [{a:.1f}, {b:.1f}, -10.0], radius: 0.6}}"
              for a, b in rng.sample(cells, min(10, len(cells)))]
    lines += ["avoidance: {trigger_distance: 2.0, blend_rate: 3.0, margin: 0.3, agent_radius: 0.5}",
              f"convergence: {{tolerance: 1e-300, timeout_s: {sim_seconds:g}}}"]
    return "\n".join(lines) + "\n"


def timed_process(argv: list[str]) -> float:
    """Wall time of one process; exit 1 is fine ("did not converge": the bench turns
    convergence off), anything else is an error."""
    started = time.perf_counter()
    proc = subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                          cwd=REPO)
    if proc.returncode not in (0, 1):
        raise SystemExit(f"{' '.join(argv)}: exit {proc.returncode}\n{proc.stderr}")
    return time.perf_counter() - started


def spread(values: list[float]) -> str:
    return f"{statistics.median(values):.3f} ({max(values):.3f})"


def main() -> None:
    p = sizes_parser(__doc__, [100, 1000], 5)
    p.add_argument("--sim-seconds", type=float, default=60.0,
                   help="simulated seconds per sim run (default 60)")
    args = p.parse_args()
    print(f"# {machine()}; median (worst) of {args.repeats}; sim flies {args.sim_seconds:g} s")
    print(f"{'vehicles':>8} {'load s':>16} {'validate s':>16} {'sim s':>16} {'x real time':>12}")
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.sizes:
            path = Path(tmp) / f"ring-{n}.yaml"
            path.write_text(mission_text(n, args.sim_seconds))
            load_mission(path)  # warm the imports and the OS file cache
            loads = []
            for _ in range(args.repeats):
                started = time.perf_counter()
                load_mission(path)
                loads.append(time.perf_counter() - started)
            validates = [timed_process([sys.executable, "-m", "swarmlink", "validate", str(path)])
                         for _ in range(args.repeats)]
            sims = [timed_process([sys.executable, "-m", "swarmlink", "sim", "--json", str(path)])
                    for _ in range(args.repeats)]
            factor = args.sim_seconds / statistics.median(sims)
            print(f"{n:>8} {spread(loads):>16} {spread(validates):>16} {spread(sims):>16} "
                  f"{factor:>12.0f}", flush=True)
    print(f"reproduce: python bench/bench_mission_load.py --sizes {' '.join(map(str, args.sizes))} "
          f"--repeats {args.repeats} --sim-seconds {args.sim_seconds:g}")


if __name__ == "__main__":
    main()
