"""Real PX4 SITL for the tests in ``tests/px4``: find the build, boot one SIH instance, read its truth.

Owns booting and stopping PX4 for a test and nothing else: what a build folder is, an
instance's ports, command line and environment come from ``swarmlink.px4_sitl``; starting it
in its own session, its console file and stopping its process group from
``swarmlink.processes``; SIH's ground truth from ``swarmlink.transport.px4_truth`` (the same
pieces ``swarmlink run --px4-sitl`` boots a run with, ``run_startup._start_px4``). It flies
nothing: the tests drive the vehicle through a ``VehicleLink``.

Which instances: only 5 and 6. ``swarmlink run --px4-sitl`` (test_px4_run.py, and anyone
flying a PX4 SITL swarm on this machine) takes instances 0..N-1, and PX4 fixes every port by the
instance number (``px4_sitl.instance_ports``: 14545, 14585, 18575, 14285, 13035, 19415, 19455
for 5), so these stay clear of a small swarm's numbers and fail, naming the port, rather than
fight another vehicle for them.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from swarmlink import px4_sitl
from swarmlink.geo import GeodeticPoint
from swarmlink.processes import ChildProcess, ProcessRegistry, log_tail
from swarmlink.transport.px4_truth import TruthRecorder
from waiting import wait_until  # tests/ is on sys.path (tests/conftest.py)

__all__ = [
    "ENV_VAR",
    "INSTANCES",
    "Px4Vehicle",
    "TruthLog",
    "find_build",
    "start_px4",
    "stop_px4",
]

ENV_VAR = "SWARMLINK_PX4_SITL"
"""Names the PX4 SITL build folder (``bin/px4``, ``etc``); unset, the tests here skip."""
INSTANCES = (5, 6)
"""The only PX4 instance numbers these tests may use (see the module docstring)."""
FAST_LANDING = ("MPC_LAND_SPEED=1.2", "COM_DISARM_LAND=0.5")
"""PX4 parameters the tests set at boot (``PX4_PARAM_NAME``; ``swarmlink run --px4-param``): a
landing at 1.2 m/s instead of PX4's 0.7, disarmed 0.5 s after touchdown instead of 2 s, to keep
the suite short."""

READY_TIMEOUT_S = 60.0
"""Boot to STANDBY takes ~5 s alone (docs/px4-facts.md §14); two cores shared with other PX4s
take longer."""
STOP_GRACE_S = 5.0
"""SIGINT, then this long, then SIGKILL to PX4's process group (``ProcessRegistry.stop``)."""
GONE_TIMEOUT_S = 5.0
"""After the SIGKILL: how long the process group and PX4's instance lock may take to go."""


def find_build(environ: Mapping[str, str] = os.environ) -> tuple[px4_sitl.Px4Build | None, str]:
    """The build named by ``SWARMLINK_PX4_SITL``, or None and a one-line reason to skip."""
    value = environ.get(ENV_VAR, "")
    if not value.strip():
        return None, (f"{ENV_VAR} unset: set it to a PX4 SITL build folder (bin/px4, etc) "
                      "to fly real PX4")
    try:
        return px4_sitl.find_px4_build(value), ""
    except px4_sitl.Px4BuildError as exc:
        # find_px4_build speaks to the CLI ("--px4-sitl DIR: ..."); name the variable instead
        why = str(exc).split(": ", 1)[1] if str(exc).startswith("--px4-sitl ") else str(exc)
        return None, f"{ENV_VAR}={value}: {why}".replace("\n", " ")


class TruthLog:
    """SIH's true states of one vehicle, read incrementally from the recorder's truth file.

    Each record is the truth file's JSON line (mission frame about the recorder's origin) plus
    ``"mono"``: its ``time.monotonic()`` (the recorder's ``t`` + its ``t0_s``).
    """

    def __init__(self, path: Path, sysid: int, t0_s: float) -> None:
        self.path = path
        self.sysid = sysid
        self.t0_s = t0_s
        self._records: list[dict[str, Any]] = []
        self._offset = 0
        self._partial = b""

    def records(self) -> list[dict[str, Any]]:
        """Every record so far (the list grows; read the new lines first)."""
        try:
            with open(self.path, "rb") as f:
                f.seek(self._offset)
                chunk = f.read()
        except FileNotFoundError:
            return self._records
        self._offset += len(chunk)
        *lines, self._partial = (self._partial + chunk).split(b"\n")
        for line in lines:
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue
            if rec.get("sysid") == self.sysid:
                rec["mono"] = rec["t"] + self.t0_s
                self._records.append(rec)
        return self._records

    def last(self) -> dict[str, Any] | None:
        """The newest record, or None before any."""
        records = self.records()
        return records[-1] if records else None

    def at(self, mono_s: float) -> dict[str, Any] | None:
        """The record nearest in time to ``time.monotonic()`` = ``mono_s`` (None before any)."""
        records = self.records()
        if not records:
            return None
        lo, hi = 0, len(records)
        while lo < hi:  # the first record at or after mono_s
            mid = (lo + hi) // 2
            if records[mid]["mono"] < mono_s:
                lo = mid + 1
            else:
                hi = mid
        near = records[max(lo - 1, 0):lo + 1]
        return min(near, key=lambda r: abs(r["mono"] - mono_s))

    @staticmethod
    def ned(rec: Mapping[str, Any]) -> np.ndarray:
        """(3,) [m; mission NED] of a record."""
        return np.array([rec["north"], rec["east"], rec["down"]], dtype=np.float64)

    @staticmethod
    def speed(rec: Mapping[str, Any]) -> float:
        """True speed [m/s] of a record."""
        return math.sqrt(rec["v_north"] ** 2 + rec["v_east"] ** 2 + rec["v_down"] ** 2)

    def describe(self) -> str:
        """The newest true state in one line, for a failure message."""
        rec = self.last()
        if rec is None:
            return f"truth: nothing from sysid {self.sysid} in {self.path}"
        return (f"truth (t {rec['t']:.1f} s): NED ({rec['north']:.2f}, {rec['east']:.2f}, "
                f"{rec['down']:.2f}) m, velocity ({rec['v_north']:.2f}, {rec['v_east']:.2f}, "
                f"{rec['v_down']:.2f}) m/s, mode {rec['mode']}, "
                f"{'armed' if rec['armed'] else 'disarmed'}, "
                f"{'landed' if rec['landed'] else 'in the air'}")


@dataclass
class Px4Vehicle:
    """One booted PX4 SITL SIH instance and its ground truth."""

    instance: int
    sysid: int
    home: GeodeticPoint
    """Where it booted, on the ground."""
    origin: GeodeticPoint
    """The mission origin its truth is recorded about."""
    run_dir: Path
    """``px4-K.out`` (console), ``px4-K.log`` (stderr), ``pids.json``, ``truth.jsonl``, ``px4-K/``."""
    registry: ProcessRegistry
    child: ChildProcess
    recorder: TruthRecorder
    truth: TruthLog
    ready_after_s: float = math.nan
    """Seconds from start to STANDBY with a true state."""
    stopped: bool = field(default=False)

    @property
    def mavlink_url(self) -> str:
        """Where the agent listens for this instance's onboard link (as the launcher passes it)."""
        return f"udpin://127.0.0.1:{px4_sitl.ONBOARD_REMOTE_PORT_BASE + self.instance}"

    def console_tail(self, lines: int = 12) -> str:
        """The last lines of PX4's console (its stdout), indented."""
        assert self.child.out_path is not None
        return log_tail(self.child.out_path, lines)


def _check_free(k: int) -> None:
    if px4_sitl.instance_running(k):
        pytest.fail(f"PX4 instance {k} is already running on this machine (it holds "
                    f"/tmp/px4_lock-{k}); these tests boot their own instance {k}: stop that PX4 "
                    "first (it is not ours)", pytrace=False)
    taken = px4_sitl.taken_ports(k)
    if taken:
        pytest.fail(f"PX4 instance {k} needs UDP ports on 127.0.0.1 that are taken: "
                    f"{', '.join(taken)}; is another PX4 SITL, run or QGroundControl link using "
                    "them?", pytrace=False)


def start_px4(build: px4_sitl.Px4Build, instance: int, home: GeodeticPoint, origin: GeodeticPoint,
              run_dir: Path, started: list[Px4Vehicle]) -> Px4Vehicle:
    """Boot PX4 SITL ``instance`` (SIH quadcopter) on the ground at ``home`` and wait until it
    is ready to arm: STANDBY and a true state from SIH (bounded by ``READY_TIMEOUT_S``).

    The vehicle is appended to ``started`` as soon as anything runs, so that the caller's
    teardown stops it whatever happens here.

    Fails the test (no hang) if the instance runs already, its ports are taken, PX4 exits or
    is not ready in time; the message then ends with PX4's console.
    """
    if instance not in INSTANCES:
        raise ValueError(f"instance must be one of {INSTANCES} (others are in use on this "
                         f"machine); got {instance}")
    _check_free(instance)
    run_dir.mkdir(parents=True, exist_ok=True)
    workdir = run_dir / f"px4-{instance}"  # PX4 writes parameters, logs and dataman here
    workdir.mkdir()
    t0_s = time.monotonic()
    truth_path = run_dir / "truth.jsonl"
    try:
        recorder = TruthRecorder([instance], origin, truth_path, t0_s,
                                 px4_sitl.TRUTH_PORT_BASE, px4_sitl.SIH_LINK_PORT_BASE)
    except OSError as exc:
        pytest.fail(f"cannot record SIH's truth of PX4 instance {instance} on "
                    f"127.0.0.1:{px4_sitl.TRUTH_PORT_BASE + instance}: {exc.strerror or exc}",
                    pytrace=False)
    registry = ProcessRegistry(run_dir, t0_s)
    try:
        recorder.start()
        bin_dir = px4_sitl.prepare_bin_dir(build, run_dir / "px4-bin")  # links: the build's are flat
        child = registry.start(f"px4-{instance}", px4_sitl.instance_argv(build, bin_dir, instance),
                               capture_stdout=True, cwd=workdir,
                               env=px4_sitl.instance_env(home, params=FAST_LANDING))
    except BaseException:
        recorder.close()
        raise
    vehicle = Px4Vehicle(instance, instance + 1, home, origin, run_dir, registry, child, recorder,
                         TruthLog(truth_path, instance + 1, t0_s))
    started.append(vehicle)
    try:
        wait_until(lambda: registry.poll(child) is not None or recorder.ready(vehicle.sysid),
                   READY_TIMEOUT_S, "")
        ready = True
    except AssertionError:
        ready = False
    if not ready:
        heard = "heard, but never STANDBY" if recorder.heard(vehicle.sysid) else "never heard"
        pytest.fail(f"PX4 instance {instance} not ready to arm within {READY_TIMEOUT_S:g} s "
                    f"(SIH link {heard}); its console {child.out_path}:\n"
                    f"{vehicle.console_tail()}", pytrace=False)
    if child.exit_code is not None:
        pytest.fail(f"PX4 instance {instance} exited with {child.exit_code} before it was ready; "
                    f"its console {child.out_path}:\n{vehicle.console_tail()}", pytrace=False)
    vehicle.ready_after_s = time.monotonic() - t0_s
    return vehicle


def stop_px4(vehicle: Px4Vehicle) -> str | None:
    """Stop PX4's whole process group (SIGINT, grace, SIGKILL) and the truth recorder.

    Returns:
        None once nothing of the instance is left, else what is (for the teardown to report).
    """
    if vehicle.stopped:
        return None
    vehicle.stopped = True
    try:
        vehicle.registry.stop([vehicle.child], STOP_GRACE_S)
    finally:
        vehicle.recorder.close()
    pgid = vehicle.child.popen.pid  # a new session: its leader's PID is the group's id

    def gone() -> bool:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return not px4_sitl.instance_running(vehicle.instance)
        return False

    try:
        wait_until(gone, GONE_TIMEOUT_S, "")
    except AssertionError:
        return (f"PX4 instance {vehicle.instance} (process group {pgid}) still there "
                f"{GONE_TIMEOUT_S:g} s after SIGKILL")
    return None
