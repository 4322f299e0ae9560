"""Parity: the same missions flown on the mock and on real PX4 SITL, side by side, on truth.

Run by hand; prints figures, asserts nothing:

    python bench/bench_px4_parity.py --px4-sitl DIR
    python bench/bench_px4_parity.py --px4-sitl DIR --missions paper-fig3 distance-3d --runs 3
    python bench/bench_px4_parity.py --px4-sitl DIR --kinematics ideal   # the old mock

Each run is a real ``swarmlink run MISSION --json`` (one agent process per vehicle over Zenoh),
once with the mock (``--kinematics px4`` unless told otherwise, ``--seed`` = the run's index) on
free ports and once with ``--px4-sitl DIR`` (PX4 instances 0..N-1 on PX4's own ports: nothing
else may run PX4 SITL meanwhile). For the pair it prints:

* formation time (``time_s``: formation start to V below the tolerance) on each, and their ratio;
  ``swarmlink sim``'s time (the ideal single integrator) for reference;
* final V as the agents reported it, and whether the run exited 0;
* true clearance (least distance to an obstacle's surface) and closest true pair, from each
  run's truth file (the mock's, SIH's);
* path difference: RMS over vehicles and over time of the distance between the two runs' true
  positions, at equal times since each run's formation start (both truth files are on the
  launcher's clock), up to the first of the two landings.

Targets (issue 10): formation time within 15 % and path RMS within 0.5 m on paper-fig3 and a
3-D mission.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

from ports import free_udp_port_block  # noqa: E402  (shared with the tests)

from swarmlink.mission import load_mission  # noqa: E402
from swarmlink.truth import read_truth  # noqa: E402

GRID_S = 0.1


def fly(mission: Path, out: Path, vehicle_args: list[str]) -> tuple[int, dict[str, object] | None, float]:
    """One ``swarmlink run``; returns its exit code, JSON summary and wall time."""
    out.mkdir(parents=True, exist_ok=True)
    argv = [sys.executable, "-m", "swarmlink", "run", str(mission), "--json", "--run-dir",
            str(out / "run"), "--truth", str(out / "truth.jsonl"), *vehicle_args]
    (out / "cmd").write_text(" ".join(argv) + "\n")
    start = time.monotonic()
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=900)
    (out / "stderr").write_text(proc.stderr)
    (out / "summary.json").write_text(proc.stdout)
    try:
        summary = json.loads(proc.stdout)
    except ValueError:
        summary = None
    return proc.returncode, summary, time.monotonic() - start


def sim_time(mission: Path) -> float | None:
    proc = subprocess.run([sys.executable, "-m", "swarmlink", "sim", str(mission), "--json"],
                          capture_output=True, text=True, timeout=300)
    try:
        return float(json.loads(proc.stdout)["time_s"])
    except (ValueError, KeyError):
        return None


def formation_window(summary: dict[str, object]) -> tuple[float, float] | None:
    """(formation start, first landing) on the launcher's clock [s], if the run got there."""
    phases = summary.get("phases")
    if not isinstance(phases, dict) or "formation" not in phases:
        return None
    end = phases.get("landing", phases.get("landed"))
    return float(phases["formation"]), float(end) if end is not None else math.inf


def path_rms(a_dir: Path, a: dict[str, object], b_dir: Path, b: dict[str, object],
             sysids: list[int]) -> float | None:
    wa, wb = formation_window(a), formation_window(b)
    ta, tb = read_truth(a_dir / "truth.jsonl"), read_truth(b_dir / "truth.jsonl")
    if wa is None or wb is None or any(s not in ta or s not in tb for s in sysids):
        return None
    length = min(wa[1] - wa[0], wb[1] - wb[0],
                 min(float(ta[s].times_s[-1]) for s in sysids) - wa[0],
                 min(float(tb[s].times_s[-1]) for s in sysids) - wb[0])
    if not length > 0:
        return None
    grid = np.arange(0.0, length, GRID_S)
    sq = []
    for s in sysids:
        pa = np.column_stack([np.interp(grid + wa[0], ta[s].times_s, ta[s].pos_ned_m[:, k])
                              for k in range(3)])
        pb = np.column_stack([np.interp(grid + wb[0], tb[s].times_s, tb[s].pos_ned_m[:, k])
                              for k in range(3)])
        sq.append(np.sum((pa - pb) ** 2, axis=1))
    return float(np.sqrt(np.mean(sq)))


def mission_path(name: str) -> Path:
    """A name in missions/ or a path to a mission file."""
    return Path(name) if name.endswith(".yaml") else REPO / "missions" / f"{name}.yaml"


def fmt(x: object, spec: str = ".2f") -> str:
    return "-" if x is None else format(x, spec) if isinstance(x, (int, float)) else str(x)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--px4-sitl", required=True, metavar="DIR", help="PX4 SITL build folder")
    p.add_argument("--missions", nargs="+", default=["paper-fig3", "distance-3d"],
                   help="names in missions/ or paths (default: paper-fig3 distance-3d)")
    p.add_argument("--runs", type=int, default=1, help="pairs per mission (default 1)")
    p.add_argument("--kinematics", choices=("px4", "ideal"), default="px4",
                   help="the mock's kinematics (default px4)")
    p.add_argument("--out", default=None, help="keep the runs here (default: a temp folder)")
    args = p.parse_args()
    out = Path(args.out or tempfile.mkdtemp(prefix="bench-px4-parity-"))
    print(f"runs under {out}", file=sys.stderr)
    rows = []
    paths: dict[str, Path] = {}
    for name in args.missions:
        mission = mission_path(name)
        paths[mission.stem] = mission
        n = len(load_mission(str(mission)).vehicles)
        reference = sim_time(mission)
        for i in range(args.runs):
            bases = free_udp_port_block(2 * n)
            mock_dir, px4_dir = out / f"{mission.stem}-{i}-mock", out / f"{mission.stem}-{i}-px4"
            print(f"{mission.stem} run {i + 1}/{args.runs}: mock ({args.kinematics}) ...",
                  file=sys.stderr, flush=True)
            m_rc, m_sum, m_wall = fly(mission, mock_dir, [
                "--kinematics", args.kinematics, "--seed", str(i),
                "--mavlink-port-base", str(bases), "--mock-bind-port-base", str(bases + n)])
            print(f"  mock: exit {m_rc} in {m_wall:.0f} s; PX4 SITL ...", file=sys.stderr,
                  flush=True)
            p_rc, p_sum, p_wall = fly(mission, px4_dir, ["--px4-sitl", args.px4_sitl])
            print(f"  px4: exit {p_rc} in {p_wall:.0f} s", file=sys.stderr, flush=True)
            rms = (path_rms(mock_dir, m_sum, px4_dir, p_sum, list(range(1, n + 1)))
                   if m_sum and p_sum else None)
            rows.append((mission.stem, i, reference, m_rc, m_sum, p_rc, p_sum, rms))

    print(f"\nmock kinematics: {args.kinematics}; PX4 SITL: {args.px4_sitl}")
    head = ("mission", "run", "sim s", "mock s", "px4 s", "px4/mock", "V mock", "V px4",
            "exit m/p", "clear mock", "clear px4", "pair mock", "pair px4", "path RMS m")
    print(" | ".join(head))
    print(" | ".join("---" for _ in head))
    ratios: dict[str, list[float]] = {}
    rmss: dict[str, list[float]] = {}
    for stem, i, reference, m_rc, m_sum, p_rc, p_sum, rms in rows:
        def get(s: dict[str, object] | None, key: str, sub: str | None = None) -> object:
            if s is None:
                return None
            v = s.get(key)
            return v.get(sub) if sub and isinstance(v, dict) else v
        tm, tp = get(m_sum, "time_s"), get(p_sum, "time_s")
        ratio = tp / tm if isinstance(tm, float) and isinstance(tp, float) and tm > 0 else None
        if ratio is not None:
            ratios.setdefault(stem, []).append(ratio)
        if rms is not None:
            rmss.setdefault(stem, []).append(rms)
        print(" | ".join([
            stem, str(i + 1), fmt(reference, ".1f"), fmt(tm, ".1f"), fmt(tp, ".1f"),
            fmt(ratio), fmt(get(m_sum, "final_V"), ".3g"), fmt(get(p_sum, "final_V"), ".3g"),
            f"{m_rc}/{p_rc}",
            fmt(get(m_sum, "truth", "min_obstacle_clearance"), ".3f"),
            fmt(get(p_sum, "truth", "min_obstacle_clearance"), ".3f"),
            fmt(get(m_sum, "truth", "min_inter_agent_distance")),
            fmt(get(p_sum, "truth", "min_inter_agent_distance")), fmt(rms)]))
    print()
    # The floor: how far two runs of the same vehicle kind differ (PX4 against PX4, the mock
    # against itself with another seed). No mock can match PX4 closer than PX4 matches itself.
    by_mission: dict[str, list[tuple[int, dict[str, object] | None, dict[str, object] | None]]] = {}
    for stem, i, _, _, m_sum, _, p_sum, _ in rows:
        by_mission.setdefault(stem, []).append((i, m_sum, p_sum))
    for stem, runs in by_mission.items():
        n = len(load_mission(str(paths[stem])).vehicles)
        for kind, pick in (("px4", 2), ("mock", 1)):
            floor = []
            for (i, *a), (j, *b) in zip(runs, runs[1:]):
                sa, sb = a[pick - 1], b[pick - 1]
                if sa and sb:
                    rms = path_rms(out / f"{stem}-{i}-{kind}", sa, out / f"{stem}-{j}-{kind}", sb,
                                   list(range(1, n + 1)))
                    ta, tb = sa.get("time_s"), sb.get("time_s")
                    ratio = tb / ta if isinstance(ta, float) and isinstance(tb, float) and ta > 0 else None
                    floor.append(f"runs {i + 1}/{j + 1}: path RMS {fmt(rms)} m, time ratio {fmt(ratio)}")
            if floor:
                print(f"{stem}: {kind} against itself: " + "; ".join(floor))
    for stem in dict.fromkeys(r[0] for r in rows):
        r, d = ratios.get(stem, []), rmss.get(stem, [])
        print(f"{stem}: time ratio px4/mock median {fmt(statistics.median(r) if r else None)} "
              f"(target 0.85-1.15), path RMS median {fmt(statistics.median(d) if d else None)} m "
              f"(target <= 0.5)")
    print(f"reproduce: python bench/bench_px4_parity.py --px4-sitl {args.px4_sitl} --missions "
          f"{' '.join(args.missions)} --runs {args.runs} --kinematics {args.kinematics}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
