"""The shipped missions on real PX4 SITL, judged on SIH's truth: what the front page's (README.md) "What holds on
real PX4" tables come from.

Run by hand, one PX4 run at a time (PX4 instances 0..N-1 on PX4's own ports: nothing else may
run PX4 SITL meanwhile); prints figures, asserts nothing::

    python bench/bench_px4_missions.py --px4-sitl DIR
    python bench/bench_px4_missions.py --px4-sitl DIR --missions crossing-3d --runs 4
    python bench/bench_px4_missions.py --px4-sitl DIR --out /tmp/px4-missions   # keep the runs

Each run is a real ``swarmlink run MISSION --json --px4-sitl DIR --truth T`` (one agent process
per vehicle, the secure bus). Per run it prints the exit code, the formation time against
``swarmlink sim``'s (ideal vehicles) and their ratio, the true clearance and closest true pair
over the whole flight, the time to the convergence that held (the summary's ``time_s`` counts
the first, which a ringing V may lose again: ``bench_flight_fidelity.settled_times``), and how
far the vehicles' estimates were off the truth (the summary's
``truth.estimate_error``: the worst vehicle's 99th percentile, across the ground and in height,
against the mission's ``avoidance.position_error`` / ``vertical_position_error``). Per mission:
how many runs exited 0, the median and worst ratio, the least clearance and pair.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

from bench_flight_fidelity import settled_times
from bench_px4_parity import fly, fmt, mission_path, sim_time

from swarmlink.mission import load_mission

DEFAULT_MISSIONS = ["paper-fig3", "crossing-3d", "consensus-3d", "distance-3d", "paper-fig5"]


def worst_error(summary: dict[str, object], axis: str) -> float | None:
    truth = summary.get("truth")
    errors = truth.get("estimate_error") if isinstance(truth, dict) else None
    values = [float(e[f"{axis}_p99"]) for e in (errors or {}).values() if e]
    return max(values) if values else None


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--px4-sitl", required=True, metavar="DIR", help="PX4 SITL build folder")
    p.add_argument("--missions", nargs="+", default=DEFAULT_MISSIONS,
                   help="names in missions/ or paths (default: %(default)s)")
    p.add_argument("--runs", type=int, default=2, help="runs per mission (default 2)")
    p.add_argument("--out", type=Path, help="keep every run's folder, truth and summary here")
    args = p.parse_args()
    if args.out is not None and args.out.is_dir() and any(args.out.iterdir()):
        p.error(f"--out {args.out} is not empty: name a new folder (runs are kept, never mixed)")
    out_root = args.out or Path(tempfile.mkdtemp(prefix="bench-px4-missions-"))
    print(f"runs kept in {out_root}", flush=True)
    print("| mission | run | exit | formation s (sim s, ratio) | held s (converged n times) | true "
          "clearance m | closest true pair m | estimate off, p99 horizontal / vertical m (bound) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    totals: list[str] = []
    for index, name in enumerate(args.missions):
        path = mission_path(name)
        mission = load_mission(path)
        av = mission.avoidance
        bound = f"{av.position_error_m:g} / {av.vertical_error_m:g}"
        sim_s = sim_time(path)
        ratios: list[float] = []
        clearances: list[float] = []
        pairs: list[float] = []
        passed = 0
        for k in range(args.runs):
            # By the file's stem and place on the command line: two files of one mission name
            # (trial variants) must not share a folder (``swarmlink run`` refuses a used one).
            folder = out_root / f"{index}-{path.stem}-{k}"
            code, summary, _ = fly(path, folder, ["--px4-sitl", str(Path(args.px4_sitl).resolve())])
            passed += code == 0
            if summary is None:
                print(f"| {mission.name} | {k} | {code} | - | - | - | - | - |", flush=True)
                continue
            settled = settled_times(folder / "run")
            held = "-" if settled is None else f"{settled[1]:.1f} ({settled[2]})"
            time_s = float(summary["time_s"]) if summary.get("converged") else None
            ratio = time_s / sim_s if time_s is not None and sim_s else None
            truth = summary.get("truth") or {}
            clearance = truth.get("min_obstacle_clearance")
            pair = truth.get("min_inter_agent_distance")
            for bucket, value in ((ratios, ratio), (clearances, clearance), (pairs, pair)):
                if isinstance(value, (int, float)):
                    bucket.append(float(value))
            print(f"| {mission.name} | {k} | {code} | {fmt(time_s, '.1f')} ({fmt(sim_s, '.2f')}, "
                  f"{fmt(ratio)}x) | {held} | {fmt(clearance)} | {fmt(pair)} | "
                  f"{fmt(worst_error(summary, 'horizontal'))} / "
                  f"{fmt(worst_error(summary, 'vertical'))} ({bound})"
                  + (" WARNED" if truth.get("estimate_warning") else "") + " |", flush=True)
        totals.append(
            f"{mission.name}: {passed}/{args.runs} exit 0; ratio median "
            f"{fmt(statistics.median(ratios) if ratios else None)}, worst "
            f"{fmt(max(ratios) if ratios else None)}; least true clearance "
            f"{fmt(min(clearances) if clearances else None)} m, closest true pair "
            f"{fmt(min(pairs) if pairs else None)} m")
    print()
    for line in totals:
        print(line)
    print(f"reproduce: python bench/bench_px4_missions.py --px4-sitl {args.px4_sitl} --missions "
          f"{' '.join(args.missions)} --runs {args.runs}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
