"""Swarm size: how many vehicles one machine flies at 20 Hz with under 1 % of control ticks late.

Run by hand; prints figures, asserts nothing:

    python bench/bench_swarm.py                       # 10, 30 and 50 vehicles
    python bench/bench_swarm.py --sizes 50,75,100
    python bench/bench_swarm.py --sizes 50 --no-avoidance
    python bench/bench_swarm.py --sizes 50,55,60 --vehicles-per-process 10
    python bench/bench_swarm.py --sizes 30 --runs 3     # median and worst of three

Each size is a real ``swarmlink run`` (one mock-vehicle process hosting every vehicle, one agent
process per vehicle or per K with ``--vehicles-per-process K``, the launcher with its Zenoh router and monitor) of a generated mission
like ``missions/swarm-30.yaml``: N vehicles open from a flat ellipse into a circle, a
relative-position task over a ring graph at 20 Hz, with vehicle-to-vehicle avoidance unless
``--no-avoidance``. The circle's radius grows with N so neighbours stay about 4 m apart.

Figures, per size:

* late:     ticks whose work ended after the next tick was due, in formation flight (formation and
            converged) and over the whole flight, of every agent
            (the agents' exit lines; ticks never run because an agent fell a period behind count
            too), and the worst lateness of any tick;
* cpu:      CPU of one agent (all its threads) while it flew the formation, as % of one core
            (median over agents; from the exit lines' ``phase_cpu_s``), and of the mock process
            and the launcher (its Zenoh router and monitor);
* memory:   an agent's peak RSS (median) and its PSS sampled during the flight (shared pages
            divided among the processes that map them: what each agent really costs);
* machine:  busy % of all cores during formation flight (/proc/stat).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

from ports import free_udp_port_block  # noqa: E402  (shared with the tests)

sys.path.insert(0, str(REPO))
from swarmlink.run_summary import FORMATION_FLIGHT, tick_account  # noqa: E402

FORMATION_PHASES = FORMATION_FLIGHT  # (its missions land on convergence: no holding)


def mission_yaml(n: int, avoidance: bool) -> str:
    radius_m = max(20.0, 4.0 * n / (2.0 * math.pi))
    lines = [
        "swarmlink: 1",
        f"name: bench-swarm-{n}",
        "control: {task: relative_position, gain: 1.0, max_speed: 2.0, rate_hz: 20}",
        "graph: ring",
        "vehicles:",
    ]
    for k in range(n):
        a = 2.0 * math.pi * k / n
        start = (0.4 * radius_m * math.cos(a), 1.5 * radius_m * math.sin(a))
        target = (radius_m * math.cos(a), radius_m * math.sin(a))
        lines.append(f"  - {{id: v{k + 1:03d}, start: [{start[0]:.3f}, {start[1]:.3f}, -10.0], "
                     f"target: [{target[0]:.3f}, {target[1]:.3f}, -10.0]}}")
    if avoidance:
        lines.append("avoidance: {trigger_distance: 2.0, blend_rate: 3.0, margin: 0.5, agent_radius: 0.5}")
    lines.append("convergence: {tolerance_m: 0.25, timeout_s: 200}")
    return "\n".join(lines) + "\n"


def cpu_ticks(pid: int) -> int | None:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return int(fields[11]) + int(fields[12])  # utime + stime


def pss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
            if line.startswith("Pss:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def machine_busy() -> tuple[int, int]:
    fields = [int(x) for x in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    idle = fields[3] + fields[4]
    return sum(fields) - idle, sum(fields)


def window_pct(samples: list[tuple[float, int]], hz: int) -> float | None:
    """% of one core a process used between the first and last (time, CPU ticks) sample."""
    if len(samples) < 2 or samples[-1][0] <= samples[0][0]:
        return None
    return 100.0 * (samples[-1][1] - samples[0][1]) / hz / (samples[-1][0] - samples[0][0])


def fly(n: int, avoidance: bool, per_process: int) -> dict[str, object]:
    """One ``swarmlink run`` of N vehicles; its run folder is kept for inspection."""
    run_dir = Path(tempfile.mkdtemp(prefix=f"bench-swarm-{n}-"))
    mission = run_dir / "mission.yaml"
    mission.write_text(mission_yaml(n, avoidance))
    onboard = free_udp_port_block(2 * n)
    bind = onboard + n  # the mock's ports: the block after the agents' onboard ports
    argv = [sys.executable, "-m", "swarmlink", "run", str(mission), "--json", "--run-dir", str(run_dir),
            "--mavlink-port-base", str(onboard), "--mock-bind-port-base", str(bind),
            "--vehicles-per-process", str(per_process)]
    hz = os.sysconf("SC_CLK_TCK")
    t0 = time.monotonic()
    proc = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    pss: dict[str, list[float]] = {}
    mock_cpu: list[tuple[float, int]] = []
    launcher_cpu: list[tuple[float, int]] = []
    busy: list[tuple[float, int, int]] = []
    last_print = 0.0
    while proc.poll() is None:
        time.sleep(1.0)
        now = time.monotonic() - t0
        busy.append((now, *machine_busy()))
        if (ticks := cpu_ticks(proc.pid)) is not None:
            launcher_cpu.append((now, ticks))
        try:
            children = json.loads((run_dir / "pids.json").read_text()).get("children", {})
        except (OSError, ValueError):
            children = {}
        for name, pid in children.items():
            if name == "mock":
                ticks = cpu_ticks(pid)
                if ticks is not None:
                    mock_cpu.append((now, ticks))
            elif (m := pss_mb(pid)) is not None:
                pss.setdefault(name, []).append(m)
        if now - last_print >= 10.0:
            last_print = now
            print(f"  {n} vehicles: {now:5.0f} s", flush=True)
    out, err = proc.communicate()
    wall_s = time.monotonic() - t0
    try:
        summary = json.loads(out.strip().splitlines()[-1])
    except (ValueError, IndexError):
        summary = {}
    lines = []  # every vehicle's exit line, with how many vehicles shared its process
    for f in sorted(run_dir.glob("agent*.out")):
        exits = [x for x in map(json.loads, f.read_text().strip().splitlines() or []) if isinstance(x, dict)]
        lines += [{**x, "sharing": len(exits)} for x in exits]
    account = tick_account({str(x.get("vehicle")): x for x in lines}) or {}
    ticks, late = account.get("ticks", 0), account.get("late", 0)
    formation_ticks, formation_late = account.get("formation_ticks", 0), account.get("formation_late", 0)
    cpu_pct = []
    parts_pct: dict[str, list[float]] = {}
    for x in lines:
        started = x.get("phase_started_s", {})
        cpu = x.get("phase_cpu_s", {})
        order = sorted(started.items(), key=lambda kv: kv[1])
        spent = 0.0
        for k, (phase, t_s) in enumerate(order):
            if phase in FORMATION_PHASES and k + 1 < len(order):
                spent += order[k + 1][1] - t_s
        used = sum(float(cpu.get(p, 0.0)) for p in FORMATION_PHASES) / x["sharing"]
        if spent > 1.0:
            cpu_pct.append(100.0 * used / spent)
            for part, part_s in x.get("formation_part_cpu_s", {}).items():
                parts_pct.setdefault(part, []).append(100.0 * float(part_s) / spent)
    phases = summary.get("phases", {}) if isinstance(summary, dict) else {}
    f0, f1 = phases.get("formation"), phases.get("landing")
    busy_pct = mock_pct = launcher_pct = None
    if f0 is not None and f1 is not None and busy:
        window = [b for b in busy if f0 <= b[0] <= f1]
        if len(window) >= 2:
            busy_pct = 100.0 * (window[-1][1] - window[0][1]) / max(window[-1][2] - window[0][2], 1)
        mock_pct = window_pct([c for c in mock_cpu if f0 <= c[0] <= f1], hz)
        launcher_pct = window_pct([c for c in launcher_cpu if f0 <= c[0] <= f1], hz)
    return {
        "n": n, "exit": proc.returncode, "wall_s": wall_s, "run_dir": str(run_dir),
        "converged": summary.get("converged"), "time_s": summary.get("time_s"),
        "agents_reported": len(lines), "ticks": ticks, "late": late,
        "late_pct": 100.0 * late / ticks if ticks else math.nan,
        "formation_late": formation_late,
        "formation_late_pct": 100.0 * formation_late / formation_ticks if formation_ticks else math.nan,
        "worst_tick_ms": account.get("worst_ms", math.nan),
        "agent_cpu_pct": statistics.median(cpu_pct) if cpu_pct else math.nan,
        "agent_rss_mb": statistics.median(float(x.get("max_rss_mb", 0.0)) / x["sharing"] for x in lines)
        if lines else math.nan,
        "agent_pss_mb": statistics.median(statistics.median(v) for v in pss.values()) / per_process
        if pss else math.nan,
        "parts_pct": {part: statistics.median(v) for part, v in sorted(parts_pct.items())},
        "mock_cpu_pct": mock_pct, "launcher_cpu_pct": launcher_pct, "busy_pct": busy_pct,
        "stderr_tail": err.strip().splitlines()[-3:] if proc.returncode else [],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", default="10,30,50", help="comma-separated swarm sizes")
    parser.add_argument("--no-avoidance", action="store_true", help="no vehicle-to-vehicle avoidance")
    parser.add_argument("--vehicles-per-process", type=int, default=1, metavar="K",
                        help="vehicles each agent process flies (swarmlink run's flag; default 1)")
    parser.add_argument("--runs", type=int, default=1, metavar="R",
                        help="runs per size: each is printed, then the median and worst (default 1)")
    args = parser.parse_args()
    if args.runs < 1:
        parser.error(f"--runs must be at least 1; got {args.runs}")
    sizes = [int(s) for s in args.sizes.split(",") if s.strip()]
    results = []
    for n in sizes:
        for run in range(args.runs):
            print(f"flying {n} vehicles (run {run + 1} of {args.runs}) ...", flush=True)
            r = fly(n, not args.no_avoidance, args.vehicles_per_process)
            results.append(r)
            if r["exit"] != 0:
                print(f"  exit {r['exit']}: {' / '.join(r['stderr_tail'])}  (run folder {r['run_dir']})")

    def fmt(v: object, spec: str) -> str:
        return format(v, spec) if isinstance(v, (int, float)) and not (isinstance(v, float) and math.isnan(v)) else "-"

    print(f"# swarm size, {os.cpu_count()} cores, python {sys.version.split()[0]}, 20 Hz, ring graph, "
          f"{'no ' if args.no_avoidance else ''}agent avoidance, {args.vehicles_per_process} vehicle(s) per agent process")
    print(" vehicles  exit  converged  formation_s  late in formation  late whole flight  worst_ms  "
          "agent_cpu%  mock_cpu%  launcher_cpu%  busy%  agent_rss_MB  agent_pss_MB")
    for r in results:
        print(f" {r['n']:8d}  {r['exit']:4d}  {str(r['converged']):9s}  {fmt(r['time_s'], '11.1f')}  "
              f"{r['formation_late']:8d} {fmt(r['formation_late_pct'], '6.2f')}%  "
              f"{r['late']:8d} {fmt(r['late_pct'], '6.2f')}%  {fmt(r['worst_tick_ms'], '8.1f')}  "
              f"{fmt(r['agent_cpu_pct'], '10.2f')}  {fmt(r['mock_cpu_pct'], '9.1f')}  "
              f"{fmt(r['launcher_cpu_pct'], '13.1f')}  "
              f"{fmt(r['busy_pct'], '5.0f')}  {fmt(r['agent_rss_mb'], '12.0f')}  {fmt(r['agent_pss_mb'], '12.0f')}")
    print("# where one vehicle's CPU goes in formation flight, % of a core (agents: median over them;"
          " rest = Zenoh's threads and the agent's bookkeeping; mock and launcher: their process / N)")
    print(" vehicles  mavlink_in     law  mavlink_out  bus_publish    rest  | mock  launcher")
    for r in results:
        parts = r["parts_pct"]
        rest = r["agent_cpu_pct"] - sum(parts.values()) if parts else math.nan
        per = [None if v is None else v / r["n"] for v in (r["mock_cpu_pct"], r["launcher_cpu_pct"])]
        print(f" {r['n']:8d}  {fmt(parts.get('mavlink_in', math.nan), '10.2f')}  "
              f"{fmt(parts.get('law', math.nan), '6.2f')}  {fmt(parts.get('mavlink_out', math.nan), '11.2f')}  "
              f"{fmt(parts.get('bus_publish', math.nan), '11.2f')}  {fmt(rest, '6.2f')}  | "
              f"{fmt(per[0], '4.2f')}  {fmt(per[1], '8.2f')}")
    if args.runs > 1:
        print("# per size over its runs: median (worst) late %, in formation and whole flight; exits")
        for n in sizes:
            mine = [r for r in results if r["n"] == n]
            spread = {}
            for key in ("formation_late_pct", "late_pct"):
                values = [r[key] for r in mine if not math.isnan(r[key])]
                spread[key] = (f"{statistics.median(values):.2f} ({max(values):.2f})" if values else "-")
            print(f" {n:8d}  in formation {spread['formation_late_pct']}%  whole flight {spread['late_pct']}%"
                  f"  exits {','.join(str(r['exit']) for r in mine)}")
    argv = ["python", "bench/bench_swarm.py", "--sizes", ",".join(map(str, sizes)), "--runs", str(args.runs)]
    if args.no_avoidance:
        argv.append("--no-avoidance")
    if args.vehicles_per_process != 1:
        argv += ["--vehicles-per-process", str(args.vehicles_per_process)]
    print("reproduce: " + " ".join(argv))


if __name__ == "__main__":
    main()
