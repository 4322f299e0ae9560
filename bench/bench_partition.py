"""How soon a cut-off agent is heard again after the heal, and who waited meanwhile.

    sudo python bench/bench_partition.py                            # 2 s and 10 s cuts, 3 runs each
    sudo python bench/bench_partition.py --cut 2 10 --runs 5 --tcp-tuned

Each run flies a ring of N vehicles (default 6) across N + 1 machines (``tests/faults/_field.py``:
a router on one network namespace, each vehicle's agent and mock vehicle on one of its own, all
on veth links into a bridge), cuts v1 off silently at the switch 1 s into the formation for S
seconds (both directions dropped by nftables, nobody told), heals, and waits for every agent to
land. Per run it prints how many seconds after the heal v1 and its two ring neighbours resumed
formation flight (each agent's first formation step after its wait, from its flight log), which
vehicles waited at all (a gap of more than 0.25 s in formation steps), and the agents' exit codes.
``--tcp-tuned`` gives every machine the TCP re-send timers docs/swarm-bus.md gives a lossy link
(``swarmlink/transport/tcp_tuning.py``). Needs root and nftables; prints nothing it did not
measure.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))
sys.path.insert(0, str(REPO / "tests" / "faults"))

from _field import Field, flight_gaps, ring_mission  # noqa: E402  (shared with the fault tests)
from _netns import parse_bench_args  # noqa: E402
from swarmlink.mission import load_mission  # noqa: E402
from waiting import wait_until  # noqa: E402

FLIGHT_TIMEOUT_S = 180.0


def cut_once(n: int, cut_s: float, folder: Path, tcp_tuned: bool) -> dict[str, object]:
    path = folder / f"ring-{n}.yaml"
    path.write_text(ring_mission(n, hold_s=2.0))
    mission = load_mission(path)
    ids = mission.ids
    with Field(mission, folder, routers=("ground",), tune_tcp_for_loss=tcp_tuned) as field:
        field.start_routers()
        for k in range(n):
            field.start_vehicle(k)
        for k in range(n):
            field.start_agent(k)
        wait_until(lambda: all("-> formation" in field.log(f"agent-{v}") for v in ids), 90.0,
                   "every agent in formation flight", poll_s=0.1)
        time.sleep(1.0)
        field.lan.partition(ids[0])
        time.sleep(cut_s)
        field.lan.heal()
        healed_s = time.monotonic() - field.epoch_s
        wait_until(field.agents_done, FLIGHT_TIMEOUT_S, "every agent to land and exit", poll_s=0.1)
        codes = {v: field.procs[f"agent-{v}"].returncode for v in ids}
    resumed: dict[str, float] = {}
    waited = []
    for v in ids:
        gaps = flight_gaps(folder / f"flight-{v}.csv")
        if gaps:
            waited.append(v)
        after = [b for a, b in gaps if a < healed_s < b + 0.5]
        if after:
            resumed[v] = after[0] - healed_s
    return {"resumed": resumed, "waited": waited, "codes": codes, "ids": ids}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cut", nargs="+", type=float, default=[2.0, 10.0], help="cut lengths, s")
    parser.add_argument("--runs", type=int, default=3, help="runs per cut (default 3)")
    parser.add_argument("--vehicles", type=int, default=6, help="ring size (default 6)")
    args = parse_bench_args(parser, "bench_partition")
    if args is None:
        return 2
    print("| cut s | run | v1 heard again s after the heal | its neighbours resumed s | waited | exit codes |")
    print("| --- | --- | --- | --- | --- | --- |")
    for cut_s in args.cut:
        for run in range(1, args.runs + 1):
            print(f"bench_partition: {cut_s:g} s cut, run {run} ...", file=sys.stderr, flush=True)
            with tempfile.TemporaryDirectory(prefix="bench-partition-") as tmp:
                r = cut_once(args.vehicles, cut_s, Path(tmp), args.tcp_tuned)
            ids = r["ids"]
            resumed = r["resumed"]
            neighbours = [ids[1], ids[-1]]
            near = [resumed[v] for v in neighbours if v in resumed]  # type: ignore[index,operator]
            first = resumed.get(ids[0])  # type: ignore[attr-defined,index]
            print(f"| {cut_s:g} | {run} | {'-' if first is None else f'{first:.2f}'} "
                  f"| {', '.join(f'{x:.2f}' for x in near) or '-'} | {' '.join(r['waited']) or 'none'} "  # type: ignore[arg-type]
                  f"| {' '.join(str(c) for c in r['codes'].values())} |", flush=True)  # type: ignore[attr-defined]
    print("reproduce: sudo python bench/bench_partition.py --cut " + " ".join(f"{c:g}" for c in args.cut)
          + f" --runs {args.runs} --vehicles {args.vehicles}" + (" --tcp-tuned" if args.tcp_tuned else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
