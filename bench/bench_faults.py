"""The swarm bus under random packet loss: formation time and hover seconds against loss rate.

    sudo python bench/bench_faults.py                       # paper-fig3 and ring-8, 0/10/30/50 %
    sudo python bench/bench_faults.py --missions paper-fig3 --loss 30 --runs 5
    sudo python bench/bench_faults.py --profiles swarmlink   # only the shipped settings
    sudo python bench/bench_faults.py --missions paper-fig3 --loss 30 --profiles swarmlink \
        --px4-sitl ../PX4-Autopilot/build/px4_sitl_default     # real PX4 SITL (SIH), judged on its truth

Each run is a whole ``swarmlink run MISSION --kinematics ideal`` inside a fresh network
namespace of its own (``tests/faults/_netns.py``), with nftables dropping N % of every packet
that arrives on any socket there, except MAVLink's (UDP to or from 14540-14599, the mock's
ports): all Zenoh traffic, in both directions (router, agents and monitor all inside). The
ideal mock keeps the vehicles out of it, so every difference from the 0 % run is the bus's.
With ``--tcp-tuned`` the namespace runs with the TCP re-send timers docs/swarm-bus.md gives a machine
on a lossy link (``swarmlink/transport/tcp_tuning.py``). With ``--px4-sitl DIR`` the vehicles are real PX4 SITL instances instead (``swarmlink run
--px4-sitl``), and every PX4, MAVLink and SIH truth port is spared: still only Zenoh is lost.

Two profiles, side by side:

* ``swarmlink``: the settings the project ships (``zenoh_bus.LOSSY_LINK_SETTINGS``: 30 s
  lease, 10 keep-alives per lease, 0.25-1 s reconnect; best-effort state publications);
* ``plain``: Zenoh's own defaults over the same TCP links (10 s lease, 4 keep-alives, 10 s
  open/accept timeouts, its reconnect schedule), passed with ``--zenoh-config``. A value equal
  to Zenoh's default counts as unset (swarmlink's would replace it), so this file sets them
  1 ms off.

And two buses (``--bus``): ``secure``, what ``swarmlink run`` flies by default (mutual TLS
with the run's throw-away credentials and per-vehicle access control, docs/swarm-bus.md), and
``plain`` (``swarmlink run --insecure``: Zenoh over TCP, as before credentials existed).

For each (mission, profile, bus, loss, run) it prints the exit code, ``ok``, the formation time
(``time_s``, from the agents' phase times) and its ratio to the 0 % run, the hover seconds
(summed over the agents: gaps of more than 0.25 s in their flight logs during formation flight,
where an agent sends no formation setpoint because a neighbour is stale), the monitor's blind
seconds (``monitor_gaps_s``), the true least clearance and pair distance, and how many vehicles
the truth shows landed and disarmed. Needs root and
nftables; prints nothing it did not measure.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))
sys.path.insert(0, str(REPO / "tests" / "faults"))

from _field import flight_gaps, ring_mission  # noqa: E402  (shared with the fault tests)
from _netns import Namespace, parse_bench_args  # noqa: E402

MAVLINK_PORTS = (14540, 14599)
#: Every UDP port range PX4 SITL instances and swarmlink's SIH truth recorder use on this
#: machine (PX4's MAVLink links, SIH's, the truth's; ``swarmlink/px4_sitl.py``): spared.
PX4_PORTS = [(13030, 13099), (14280, 14299), (14540, 14599), (18570, 18599), (19410, 19499)]
HOVER_GAP_S = 0.25
RUN_TIMEOUT_S = 600.0

PLAIN_ZENOH = """{
  // Zenoh 1.x's defaults, each 1 ms off so that swarmlink does not replace them
  transport: {
    link: { tx: { lease: 10001, keep_alive: 4 } },
    unicast: { open_timeout: 10001, accept_timeout: 10001 },
  },
  connect: { retry: { period_init_ms: 1001, period_max_ms: 4001, period_increase_factor: 2.0001 } },
}
"""


def mission_file(name: str, folder: Path, stale_after_s: float | None) -> Path:
    """The mission by name (ring-N is made here), with ``network.stale_after_s`` if given."""
    if name.startswith("ring-"):
        text = ring_mission(int(name.split("-")[1]))
    else:
        text = (REPO / "missions" / f"{name}.yaml").read_text()
    if stale_after_s is not None:
        if "\nnetwork:" in text:
            raise SystemExit(f"bench_faults: {name} sets network: already; --stale-after cannot")
        text += f"network: {{stale_after_s: {stale_after_s:g}}}\n"
    path = folder / f"{name}.yaml"
    path.write_text(text)
    return path


def hover_s(run_dir: Path) -> float:
    """Seconds without a formation setpoint, summed over the agents' flight logs."""
    return sum(b - a for log in run_dir.glob("flight-*.csv") for a, b in flight_gaps(log, HOVER_GAP_S))


def fly(mission: Path, loss: int, profile: str, folder: Path,
        px4_sitl: str | None = None, tcp_tuned: bool = False,
        bus: str = "secure") -> dict[str, object]:
    run_dir = folder / "run"
    argv = [sys.executable, "-m", "swarmlink", "run", str(mission), "--json", "--run-dir",
            str(run_dir)] + (["--insecure"] if bus == "plain" else [])
    if px4_sitl is not None:
        argv += ["--px4-sitl", px4_sitl, "--truth", str(folder / "truth.jsonl")]
    else:
        argv += ["--kinematics", "ideal", "--mock-param", "MPC_LAND_SPEED=1.5", "COM_DISARM_LAND=0.5"]
    if profile == "plain":
        config = folder / "plain.json5"
        config.write_text(PLAIN_ZENOH)
        argv += ["--zenoh-config", str(config)]
    with Namespace() as ns:
        if tcp_tuned:
            ns.tune_tcp_for_loss()
        if loss:
            ns.lose(loss, spare_udp_ports=PX4_PORTS if px4_sitl is not None else [MAVLINK_PORTS])
        started = time.monotonic()
        proc = ns.popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
        try:
            out, err = proc.communicate(timeout=RUN_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate(timeout=30)
        wall_s = time.monotonic() - started
    result: dict[str, object] = {"rc": proc.returncode, "wall_s": wall_s}
    try:
        summary = json.loads(out.strip().splitlines()[-1])
    except (ValueError, IndexError):
        result["error"] = (err.strip().splitlines() or ["no output"])[-1]
        return result
    truth = summary.get("truth") or {}
    if proc.returncode:
        result["error"] = next((ln for ln in reversed(err.splitlines()) if ln.startswith("error:")),
                               "exit without an error line")
    landed = [v.get("landed_disarmed") is True for v in summary["vehicles"].values()]
    result.update(ok=summary["ok"], time_s=summary["time_s"], gaps_s=summary["monitor_gaps_s"],
                  landed=f"{sum(landed)}/{len(landed)}",
                  hover_s=hover_s(run_dir), clearance=truth.get("min_obstacle_clearance"),
                  pair=truth.get("min_inter_agent_distance"))
    return result


def fmt(x: object, digits: int = 1) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.{digits}f}"
    return str(x)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--missions", nargs="+", default=["paper-fig3", "ring-8"],
                        help="shipped missions by name, or ring-N (default: paper-fig3 ring-8)")
    parser.add_argument("--loss", nargs="+", type=int, default=[0, 10, 30, 50], help="loss rates, %%")
    parser.add_argument("--profiles", nargs="+", choices=("swarmlink", "plain"),
                        default=["swarmlink", "plain"])
    parser.add_argument("--bus", nargs="+", choices=("secure", "plain"), default=["secure"],
                        help="secure (mutual TLS, swarmlink run's default) and/or plain "
                        "(--insecure); default secure")
    parser.add_argument("--runs", type=int, default=1, help="runs per cell (default 1)")
    parser.add_argument("--stale-after", type=float, metavar="S",
                        help="set the missions' network.stale_after_s (default: theirs, 0.5 s)")
    parser.add_argument("--px4-sitl", metavar="DIR",
                        help="fly real PX4 SITL (SIH) from this build folder instead of the ideal mock")
    args = parse_bench_args(parser, "bench_faults")
    if args is None:
        return 2
    print("| mission | profile | bus | loss % | run | exit | ok | time s | x 0 % | hover s "
          "| monitor blind s | true clearance m | closest true pair m | landed | wall s |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    with tempfile.TemporaryDirectory(prefix="bench-faults-") as tmp:
        for name in args.missions:
            mission = mission_file(name, Path(tmp), args.stale_after)
            for profile, bus in ((p, b) for p in args.profiles for b in args.bus):
                base: float | None = None
                for loss in args.loss:
                    for run in range(1, args.runs + 1):
                        folder = Path(tmp) / f"{name}-{profile}-{bus}-{loss}-{run}"
                        folder.mkdir()
                        print(f"bench_faults: {name} {profile} {bus} {loss} % run {run} ...",
                              file=sys.stderr, flush=True)
                        r = fly(mission, loss, profile, folder, args.px4_sitl, args.tcp_tuned, bus)
                        t = r.get("time_s")
                        if loss == 0 and base is None and r.get("ok"):
                            base = float(t)  # type: ignore[arg-type]
                        ratio = (float(t) / base) if (base and isinstance(t, (int, float))) else None  # type: ignore[arg-type]
                        print(f"| {name} | {profile} | {bus} | {loss} | {run} | {r['rc']} | {fmt(r.get('ok'))} "
                              f"| {fmt(t)} | {fmt(ratio, 2)} | {fmt(r.get('hover_s'))} "
                              f"| {fmt(r.get('gaps_s'))} | {fmt(r.get('clearance'), 2)} "
                              f"| {fmt(r.get('pair'), 2)} | {fmt(r.get('landed'))} | {fmt(r['wall_s'], 0)} |"
                              + (f" {r['error']}" if "error" in r else ""), flush=True)
    print("reproduce: sudo python bench/bench_faults.py --missions " + " ".join(args.missions)
          + " --loss " + " ".join(map(str, args.loss)) + " --profiles " + " ".join(args.profiles)
          + " --bus " + " ".join(args.bus)
          + f" --runs {args.runs}"
          + (f" --stale-after {args.stale_after:g}" if args.stale_after is not None else "")
          + (" --tcp-tuned" if args.tcp_tuned else "")
          + (f" --px4-sitl {args.px4_sitl}" if args.px4_sitl is not None else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
