"""How a flown run's vehicles followed their setpoints and how far their estimates were off,
from its flight logs and its ground truth: the figures that say whether the mock flies as PX4.

Run by hand on run folders of ``swarmlink run`` (mock or ``--px4-sitl``) or of
``bench/bench_px4_missions.py --out``; prints figures and asserts nothing::

    swarmlink run missions/paper-fig5.yaml --seed 1 --run-dir /tmp/f5-mock --json > /dev/null
    python bench/bench_px4_missions.py --px4-sitl DIR --missions paper-fig5 \\
        --runs 1 --out /tmp/f5-px4
    python bench/bench_flight_fidelity.py /tmp/f5-mock /tmp/f5-px4/paper-fig5-0

A folder needs ``flight-<id>.csv`` (the agents' flight logs, ``swarmlink/flight_log.py``),
``truth.jsonl`` (the mock's or SIH's true states) and the agents' ``agent*.cmd`` (their
``--vehicle`` and ``--sysid``), in it or in its ``run/``. Only formation flight (phases
formation and converged) is used. Per vehicle:

* lag: the first-order lag (dead time + time constant, fitted on a 0.05 s grid) from the
  setpoint the agent sent (the law's command plus its velocity-bias correction) to the
  velocity the vehicle reported, and the RMS misfit;
* velocity estimate off the truth: RMS of reported minus true velocity across the ground, over
  the whole of formation flight, and while the vehicle truly stood still (< 0.1 m/s); the angle
  between the reported and the true velocity while it truly moved (> 0.3 m/s), median and 90th
  percentile of its size;
* position estimate off the truth: RMS across the ground of believed minus true position, its
  mean (a fixed offset of the frame) taken out first.

Per run: the formation time as the summary's ``time_s`` counts it (from the first vehicle's
formation to the last vehicle's *first* convergence) beside the time to the convergence that
held (the last vehicle's *last* entry into ``converged``), and how often a vehicle converged:
a swarm whose V rings about the tolerance converges, loses the hold's band and converges again,
and only the last of those ended in its landing (``settled_times``).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
import sys
from pathlib import Path

import numpy as np

GRID_S = 0.05
STILL_M_S = 0.1
MOVING_M_S = 0.3
FLYING_PHASES = ("formation", "converged")


def run_files(folder: Path) -> Path:
    """The folder that holds the flight logs (``folder`` or ``folder/run``)."""
    for candidate in (folder, folder / "run"):
        if any(candidate.glob("flight-*.csv")):
            return candidate
    raise SystemExit(f"error: {folder}: no flight-<id>.csv in it or in its run/; "
                     "give a run folder of 'swarmlink run' or of bench_px4_missions.py --out")


def sysids(folder: Path) -> dict[str, int]:
    """Vehicle id -> sysid, from the agents' command lines."""
    found: dict[str, int] = {}
    for cmd in folder.glob("agent*.cmd"):
        text = cmd.read_text(errors="replace")
        for vehicle, sysid in re.findall(r"--vehicle (\S+) .*?--sysid (\d+)", text):
            found[vehicle] = int(sysid)
    return found


def read_true_velocity(path: Path) -> dict[int, np.ndarray]:
    """sysid -> (T, 5) rows t, north, east, v_north, v_east of the truth file, in time order."""
    rows: dict[int, list[tuple[float, ...]]] = {}
    for line in path.read_text(errors="replace").splitlines():
        try:
            e = json.loads(line)
            row = (float(e["t"]), float(e["north"]), float(e["east"]),
                   float(e["v_north"]), float(e["v_east"]))
            rows.setdefault(int(e["sysid"]), []).append(row)
        except (ValueError, KeyError, TypeError):
            continue
    return {k: np.array(sorted(v)) for k, v in rows.items()}


def fit_lag(t: np.ndarray, sent: np.ndarray, reported: np.ndarray) -> tuple[float, float, float]:
    """(dead time s, time constant s, RMS misfit m/s) of reported ~ lag(sent)."""
    grid = np.arange(t[0], t[-1], GRID_S)
    if len(grid) < 20:
        return math.nan, math.nan, math.nan
    u = np.stack([np.interp(grid, t, sent[:, k]) for k in range(2)], 1)
    y = np.stack([np.interp(grid, t, reported[:, k]) for k in range(2)], 1)
    best = (math.inf, math.nan, math.nan)
    for delay in range(0, 13):
        shifted = np.vstack([np.repeat(u[:1], delay, axis=0), u[: len(u) - delay]])
        for tau in np.arange(0.05, 1.51, 0.05):
            a = 1.0 - math.exp(-GRID_S / tau)
            model = np.empty_like(y)
            model[0] = y[0]
            for k in range(1, len(y)):
                model[k] = model[k - 1] + a * (shifted[k - 1] - model[k - 1])
            misfit = float(np.sqrt(np.mean(np.sum((model - y) ** 2, axis=1))))
            if misfit < best[0]:
                best = (misfit, delay * GRID_S, float(tau))
    return best[1], best[2], best[0]


def settled_times(folder: Path) -> tuple[float, float, int] | None:
    """(to the first convergence s, to the convergence that held s, most entries into converged
    of one vehicle) from the flight logs' phases, or None without a convergence."""
    starts, firsts, lasts, entries = [], [], [], []
    for log in folder.glob("flight-*.csv"):
        with log.open(newline="") as f:
            rows = [(float(r["t"]), r["phase"]) for r in csv.DictReader(f)]
        times = [t for t, phase in rows if phase == "formation"]
        entered = [t for (t, phase), (_, before) in zip(rows[1:], rows) if phase == "converged"
                   and before != "converged"]
        if not times or not entered:
            return None
        starts.append(times[0])
        firsts.append(entered[0])
        lasts.append(entered[-1])
        entries.append(len(entered))
    if not starts:
        return None
    start = min(starts)
    return max(firsts) - start, max(lasts) - start, max(entries)


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(x ** 2, axis=1)))) if len(x) else math.nan


def vehicle_figures(log: Path, truth: np.ndarray) -> dict[str, float] | None:
    with log.open(newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["phase"] in FLYING_PHASES]
    if len(rows) < 20:
        return None

    def cols(*names: str) -> np.ndarray:
        return np.array([[float(r[n]) for n in names] for r in rows])

    t = cols("t")[:, 0]
    reported = cols("v_north", "v_east")
    sent = cols("cmd_north", "cmd_east") + cols("bias_north", "bias_east")
    believed = cols("north", "east")
    true_vel = np.stack([np.interp(t, truth[:, 0], truth[:, 3]), np.interp(t, truth[:, 0], truth[:, 4])], 1)
    true_pos = np.stack([np.interp(t, truth[:, 0], truth[:, 1]), np.interp(t, truth[:, 0], truth[:, 2])], 1)
    speed = np.linalg.norm(true_vel, axis=1)
    error = reported - true_vel
    moving = speed > MOVING_M_S
    cross = true_vel[:, 0] * reported[:, 1] - true_vel[:, 1] * reported[:, 0]
    angle = np.degrees(np.abs(np.arctan2(cross, np.sum(true_vel * reported, axis=1))))[moving]
    offset = believed - true_pos
    delay, tau, misfit = fit_lag(t, sent, reported)
    return {
        "s": float(t[-1] - t[0]), "delay": delay, "tau": tau, "misfit": misfit,
        "vel_rms": rms(error), "vel_still": rms(error[speed < STILL_M_S]),
        "angle_p50": float(np.median(angle)) if len(angle) else math.nan,
        "angle_p90": float(np.percentile(angle, 90)) if len(angle) else math.nan,
        "pos_rms": rms(offset - offset.mean(axis=0)),
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", type=Path, metavar="RUN_DIR")
    args = p.parse_args()
    print("| run | vehicle | formation s | lag: dead + tau s (misfit m/s) | velocity estimate off, "
          "RMS / still m/s | direction off moving, p50 / p90 deg | position estimate off, RMS m |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for folder in args.runs:
        files = run_files(folder)
        truth_path = next((c for c in (files / "truth.jsonl", folder / "truth.jsonl") if c.exists()), None)
        if truth_path is None:
            print(f"error: {folder}: no truth.jsonl", file=sys.stderr)
            return 2
        truth = read_true_velocity(truth_path)
        ids = sysids(files)
        settled = settled_times(files)
        print(f"| {folder} | all | " + ("no convergence in the flight logs" if settled is None else
              f"first convergence {settled[0]:.1f} s, the one that held {settled[1]:.1f} s, "
              f"converged up to {settled[2]} times") + " | | | | |")
        for log in sorted(files.glob("flight-*.csv")):
            vehicle = log.stem.removeprefix("flight-")
            if vehicle not in ids or ids[vehicle] not in truth:
                print(f"| {folder} | {vehicle} | no sysid or truth for it | | | | |")
                continue
            f = vehicle_figures(log, truth[ids[vehicle]])
            if f is None:
                print(f"| {folder} | {vehicle} | under 20 rows of formation flight | | | | |")
                continue
            g = {k: ("-" if math.isnan(v) else f"{v:.0f}" if k.startswith("angle") else f"{v:.2f}")
                 for k, v in f.items()}
            print(f"| {folder} | {vehicle} | {f['s']:.1f} | {g['delay']} + {g['tau']} "
                  f"({g['misfit']}) | {g['vel_rms']} / {g['vel_still']} | "
                  f"{g['angle_p50']} / {g['angle_p90']} | {g['pos_rms']} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
