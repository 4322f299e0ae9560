"""PX4's response to velocity setpoint steps, measured on the simulator's truth, beside the mock's.

Run by hand; prints figures and asserts nothing::

    python bench/bench_px4_response.py --px4-sitl DIR --instance 7
    python bench/bench_px4_response.py --mock --kinematics ideal
    python bench/bench_px4_response.py --both --px4-sitl DIR --instance 7 \\
        --mock-param MOCK_ATT_TAU=0.2
    python bench/bench_px4_response.py --fit /tmp/calib/px4-a.json /tmp/calib/px4-b.json

One vehicle flies a fixed sequence of offboard velocity steps, through the agents' own link
(``MavlinkVehicleLink``, udpin on the port the vehicle sends to): wait until ready (STANDBY, on
the ground; 3 s of boot figures), COM_OBL_RC_ACT = 5, arm, NAV_TAKEOFF to 5 m (an AMSL altitude,
as ``agent.py`` computes it), wait for PX4's own end of take-off (Hold), stream zero velocity
at 20 Hz, OFFBOARD, settle 3 s, then hold each step 6 s and zero 5 s: north 0.5, 1, 2 m/s;
east 1; diagonal (0.707, 0.707); south 1; up 0.5; down 0.5; a reversal (1 north for 6 s, then
straight to 1 south); then land and wait for the disarm (about 2.5 minutes in all).

Vehicles: ``--px4-sitl DIR [--instance K]`` boots a real PX4 SITL SIH instance K as
``swarmlink run --px4-sitl`` does (``swarmlink.px4_sitl`` + ``ProcessRegistry``; truth from
SIH's HIL_STATE_QUATERNION via ``TruthRecorder``); ``--mock`` starts ``python -m mock_vehicle``
with ``--kinematics px4|ideal`` and ``--mock-param NAME=VALUE`` on free ports (truth from its
``--truth`` file, whose clock is aligned to ours by the smallest read delay of its lines);
``--both`` flies PX4, then the mock, and prints them side by side.

Figures per step, on the TRUE velocity and again on the REPORTED one (LOCAL_POSITION_NED); a
step's fraction is the velocity along the step direction, from the velocity just before the
step (0.2 s mean) to the setpoint:

* dead: time to 5 % of the step; t63, t90: to 63 % and 90 %; peak and overshoot over the hold;
  @1s, @2s, @5s: the fraction at those times;
* lag: the time shift that best aligns the velocity with the setpoint over the step and its
  stop (least squares, 10 ms grid); the same over the whole sequence, shift only and with a
  best gain;
* stop: after the zero setpoint, time to |v| < 0.1 m/s and the distance travelled along the
  step direction (braking distance).

Estimator (reported position in the mission frame minus true position): at boot (on the
ground, before arming), mean and std over the offboard flight, drift rate (linear fit, m/min),
horizontal and vertical separately; reported minus true velocity: mean and std.

Raw traces (setpoints, true and reported position and velocity, events, PX4's gains as read
from the vehicle) go to ``--out`` as JSON. ``--fit FILE...`` fits the mock's model structure to
the PX4 traces in those files: PX4's velocity PID (PositionControl::_velocityControl with
MPC_XY_VEL_*_ACC / MPC_Z_VEL_*_ACC and the D term on the 5 Hz filtered acceleration), a
first-order attitude (thrust-direction) lag tau, a pure delay, and SIH's linear drag KDV/MASS
(fixed at SIH's values, or free), against a plain first-order lag; it prints the best fit and
the RMS velocity error per step, and the estimator error sizes.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

from ports import free_udp_port_block  # noqa: E402  (shared with the tests)

from swarmlink import px4_sitl  # noqa: E402
from swarmlink.geo import GeodeticPoint  # noqa: E402
from swarmlink.launcher import PX4_SITL_HOME  # noqa: E402
from swarmlink.processes import ChildProcess, ProcessRegistry, log_tail  # noqa: E402
from swarmlink.transport.mavlink_link import MavlinkVehicleLink  # noqa: E402
from swarmlink.transport.px4_truth import TruthRecorder  # noqa: E402
from swarmlink.transport.vehicle_link import FlightMode, LandedState, MavlinkEndpoint  # noqa: E402

__all__ = ["main"]

# Longer than STYLE's ~600 lines on purpose: flight, analysis and the --fit mode share the
# trace format and the step definitions, so they stay in one file, in marked sections.

HOME = GeodeticPoint(*PX4_SITL_HOME)
SETPOINT_PERIOD_S = 0.05  # 20 Hz, as the agents stream
SETTLE_S, HOLD_S, ZERO_S = 3.0, 6.0, 5.0
STEPS: tuple[tuple[str, tuple[float, float, float]], ...] = (
    ("N 0.5", (0.5, 0.0, 0.0)), ("N 1", (1.0, 0.0, 0.0)), ("N 2", (2.0, 0.0, 0.0)),
    ("E 1", (0.0, 1.0, 0.0)), ("diag 1", (0.707, 0.707, 0.0)), ("S 1", (-1.0, 0.0, 0.0)),
    ("up 0.5", (0.0, 0.0, -0.5)), ("down 0.5", (0.0, 0.0, 0.5)))
REVERSAL = (("rev N 1", (1.0, 0.0, 0.0)), ("rev N>S 1", (-1.0, 0.0, 0.0)))
STOP_SPEED_M_S = 0.1
GRID_S = 0.02
#: Ports this machine's other PX4 users hold (instances 0-6, QGroundControl): never bound here.
FORBIDDEN_PORTS = frozenset([*range(14540, 14547), 14550, *range(14580, 14587), *range(18570, 18577),
                             *range(19410, 19417)])
#: Read from the vehicle before arming (PX4 answers; the mock answers the ones it has).
PARAMS_TO_READ = ("MPC_XY_VEL_P_ACC", "MPC_XY_VEL_I_ACC", "MPC_XY_VEL_D_ACC", "MPC_Z_VEL_P_ACC",
                  "MPC_Z_VEL_I_ACC", "MPC_Z_VEL_D_ACC", "MPC_VELD_LP", "MPC_TILTMAX_AIR",
                  "MPC_THR_HOVER", "MC_ROLL_P", "SIH_KDV", "SIH_MASS", "SIH_T_TAU")


class BenchError(RuntimeError):
    """The bench could not go on (a vehicle did not boot, a command failed, a timeout)."""


def say(t0: float, text: str) -> None:
    print(f"[{time.monotonic() - t0:6.1f} s] {text}", file=sys.stderr, flush=True)


def schedule() -> list[tuple[str, tuple[float, float, float], float]]:
    """(label, setpoint [m/s NED], duration [s]) of every segment after OFFBOARD."""
    zero = (0.0, 0.0, 0.0)
    segs = [("settle", zero, SETTLE_S)]
    for label, v in STEPS:
        segs += [(label, v, HOLD_S), (f"{label} stop", zero, ZERO_S)]
    return segs + [(REVERSAL[0][0], REVERSAL[0][1], HOLD_S), (REVERSAL[1][0], REVERSAL[1][1], HOLD_S),
                   ("rev stop", zero, ZERO_S)]


# ----------------------------------------------------------------------------- vehicles


class TruthTail:
    """Reads a truth file (the mock's or ``TruthRecorder``'s JSON lines) as it grows."""

    def __init__(self, path: Path, sysid: int) -> None:
        self.path, self.sysid = path, sysid
        self.rows: list[list[float]] = []
        """[t (file clock), north, east, down, v_north, v_east, v_down, armed, landed, yaw]."""
        self.min_delay_s = math.inf
        """Least (our clock when read - the line's t): the file clock's offset, to a few ms."""
        self._file: Any = None
        self._buf = ""

    def read(self, now_rel_s: float) -> None:
        if self._file is None:
            try:
                self._file = open(self.path, encoding="utf-8")  # noqa: SIM115 - closed in close()
            except FileNotFoundError:
                return
        chunk = self._file.read()
        if not chunk:
            return
        *lines, self._buf = (self._buf + chunk).split("\n")
        for line in lines:
            try:
                d = json.loads(line)
            except ValueError:
                continue
            if d.get("sysid") != self.sysid:
                continue
            self.rows.append([d["t"], d["north"], d["east"], d["down"], d["v_north"], d["v_east"],
                              d["v_down"], float(d["armed"]), float(d["landed"]), d.get("yaw", math.nan)])
            self.min_delay_s = min(self.min_delay_s, now_rel_s - d["t"])

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


class Px4Vehicle:
    """A real PX4 SITL SIH instance booted as ``swarmlink run --px4-sitl`` boots one."""

    kind = "px4"

    def __init__(self, build_dir: str, instance: int, run_dir: Path, t0: float) -> None:
        if not 0 <= instance < px4_sitl.MAX_INSTANCES:
            raise BenchError(f"--instance must be 0..{px4_sitl.MAX_INSTANCES - 1}; got {instance}")
        self.build = px4_sitl.find_px4_build(build_dir)
        self.k, self.run_dir, self.t0 = instance, run_dir, t0
        self.sysid = instance + 1
        self.endpoint = MavlinkEndpoint("udpin", "127.0.0.1", px4_sitl.ONBOARD_REMOTE_PORT_BASE + instance)
        self.truth_path = run_dir / f"truth-px4-{instance}.jsonl"
        self.truth_clock_exact = True  # the recorder stamps lines on our clock (t0)
        self.processes = ProcessRegistry(run_dir, t0)
        self.recorder: TruthRecorder | None = None
        self.child: ChildProcess | None = None
        self.describe = f"PX4 SITL SIH instance {instance} (sysid {self.sysid}) from {self.build.root}"

    def start(self) -> None:
        k = self.k
        if px4_sitl.instance_running(k):
            raise BenchError(f"a PX4 instance {k} is already running (it holds /tmp/px4_lock-{k})")
        try:
            self.recorder = TruthRecorder([k], HOME, self.truth_path, self.t0,
                                          px4_sitl.TRUTH_PORT_BASE, px4_sitl.SIH_LINK_PORT_BASE)
        except OSError as exc:
            raise BenchError(f"cannot record SIH's truth on port {px4_sitl.TRUTH_PORT_BASE + k}: {exc}") from exc
        self.recorder.start()
        taken = [p for p in px4_sitl.taken_ports(k) if not p.startswith("SIH truth")]
        if taken:
            raise BenchError(f"PX4 instance {k} needs UDP ports that are taken: {', '.join(taken)}")
        bin_dir = px4_sitl.prepare_bin_dir(self.build, self.run_dir / "px4-bin")
        workdir = self.run_dir / f"px4-{k}"
        workdir.mkdir(exist_ok=True)
        self.child = self.processes.start(f"px4-{k}", px4_sitl.instance_argv(self.build, bin_dir, k),
                                          capture_stdout=True, cwd=workdir, env=px4_sitl.instance_env(HOME))
        say(self.t0, f"px4-{k}: started, PID {self.child.popen.pid}; waiting for STANDBY")
        deadline = time.monotonic() + 60.0
        while not self.recorder.ready(self.sysid):
            self.check_alive()
            if time.monotonic() > deadline:
                raise BenchError(f"PX4 instance {k} not ready to arm within 60 s; see {self.child.out_path}")
            time.sleep(0.1)

    def check_alive(self) -> None:
        if self.child is not None and self.processes.poll(self.child) is not None:
            raise BenchError(f"PX4 instance {self.k} exited with {self.child.exit_code}; its console "
                             f"{self.child.out_path}:\n{log_tail(self.child.out_path) if self.child.out_path else ''}")

    def stop(self) -> None:
        if self.child is not None:
            self.processes.stop([self.child], grace_s=10.0)
        if self.recorder is not None:
            self.recorder.close()


class MockVehicle:
    """``python -m mock_vehicle --count 1`` on free, non-default ports."""

    kind = "mock"

    def __init__(self, kinematics: str, params: Sequence[str], seed: int | None, run_dir: Path,
                 t0: float) -> None:
        self.t0, self.run_dir = t0, run_dir
        self.sysid = 1
        onboard = free_udp_port_block(1, avoid=FORBIDDEN_PORTS)
        bind = free_udp_port_block(1, avoid=FORBIDDEN_PORTS | {onboard})
        self.endpoint = MavlinkEndpoint("udpin", "127.0.0.1", onboard)
        self.truth_path = run_dir / "truth-mock.jsonl"
        self.truth_clock_exact = False
        self.argv = [sys.executable, "-m", "mock_vehicle", "--count", "1", "--sysid", "1", "--home",
                     f"{HOME.lat_deg:.7f},{HOME.lon_deg:.7f},{HOME.alt_m:.3f}", "--spawn", "0,0",
                     "--no-gcs", "--truth", str(self.truth_path), "--onboard-port", str(onboard),
                     "--bind-port", str(bind), "--kinematics", kinematics]
        if seed is not None:
            self.argv += ["--seed", str(seed)]
        if params:
            self.argv += ["--param", *params]
        self.processes = ProcessRegistry(run_dir, t0)
        self.child: ChildProcess | None = None
        self.describe = f"mock vehicle: {shlex.join(self.argv[1:])}"

    def start(self) -> None:
        self.child = self.processes.start("mock", self.argv, capture_stdout=False, cwd=REPO)
        say(self.t0, f"mock: started, PID {self.child.popen.pid}")

    def check_alive(self) -> None:
        if self.child is not None and self.processes.poll(self.child) is not None:
            raise BenchError(f"the mock exited with {self.child.exit_code}; its log {self.child.log_path}:\n"
                             f"{log_tail(self.child.log_path)}")

    def stop(self) -> None:
        if self.child is not None:
            self.processes.stop([self.child], grace_s=5.0)


# ----------------------------------------------------------------------------- flight


class Flight:
    """Polls the link, tails the truth, streams the setpoint and records everything."""

    def __init__(self, vehicle: Any, link: MavlinkVehicleLink, t0: float) -> None:
        self.vehicle, self.link, self.t0 = vehicle, link, t0
        self.tail = TruthTail(vehicle.truth_path, vehicle.sysid)
        self.reported: list[list[float]] = []
        self.setpoints: list[list[float]] = []
        self.segments: list[dict[str, Any]] = []
        self.events: dict[str, float] = {}
        self.watches: list[tuple[str, Callable[[], bool]]] = []
        self.setpoint: np.ndarray | None = None
        self._next_sp_s = 0.0
        self._last_position_s = -math.inf

    def now(self) -> float:
        return time.monotonic() - self.t0

    def mark(self, name: str) -> float:
        self.events[name] = t = self.now()
        return t

    def watch(self, name: str, predicate: Callable[[], bool]) -> None:
        """Record the first time ``predicate`` holds as event ``name``."""
        self.watches.append((name, predicate))

    def set_setpoint(self, v: Sequence[float] | None, label: str | None = None) -> None:
        self.setpoint = None if v is None else np.asarray(v, dtype=np.float64)
        self._next_sp_s = 0.0  # the first setpoint of a segment goes now: its start is that send
        if label is not None and v is not None:
            self.segments.append({"label": label, "v": [float(x) for x in v], "t": math.nan})

    def step(self) -> None:
        mono = time.monotonic()
        now = mono - self.t0
        self.link.poll(mono)
        self.tail.read(now)
        tel = self.link.telemetry
        if tel.position_s != self._last_position_s and tel.origin_known:
            self._last_position_s = tel.position_s
            self.reported.append([tel.position_s - self.t0, *map(float, tel.pos_ned_m), *map(float, tel.vel_ned_m_s),
                                  float(tel.yaw_rad)])
        if self.setpoint is not None and mono >= self._next_sp_s:
            if self.link.send_velocity_ned(self.setpoint):
                t = time.monotonic() - self.t0
                self.setpoints.append([t, *map(float, self.setpoint)])
                if self.segments and math.isnan(self.segments[-1]["t"]):
                    self.segments[-1]["t"] = t
            nxt = self._next_sp_s + SETPOINT_PERIOD_S
            self._next_sp_s = nxt if nxt > mono else mono + SETPOINT_PERIOD_S  # no bursts after a stall
        for name, pred in list(self.watches):
            if name not in self.events and pred():
                self.events[name] = now

    def run(self, until: Callable[[], bool], timeout_s: float, what: str) -> float:
        deadline = time.monotonic() + timeout_s
        next_alive = 0.0
        while True:
            self.step()
            if until():
                return self.now()
            mono = time.monotonic()
            if mono >= next_alive:
                self.vehicle.check_alive()
                next_alive = mono + 0.5
            if mono > deadline:
                t = self.link.telemetry
                texts = "; ".join(x[2] for x in list(self.link.status_texts)[-4:])
                raise BenchError(f"{what} not within {timeout_s:g} s (mode {t.mode.value}, armed {t.armed}, "
                                 f"landed {t.landed_state.name}, system_status {t.system_status}"
                                 + (f"; PX4 said: {texts}" if texts else "") + ")")
            time.sleep(0.002)

    def run_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        self.run(lambda: time.monotonic() >= end, seconds + 5.0, "waiting")


def fly(vehicle: Any, t0: float, alt_m: float) -> dict[str, Any]:
    """Fly the sequence; return the run's record (with ``error`` set if it stopped early)."""
    run: dict[str, Any] = {"kind": vehicle.kind, "vehicle": vehicle.describe, "error": None}
    with MavlinkVehicleLink(vehicle.endpoint, vehicle.sysid, mission_origin=tuple(PX4_SITL_HOME),
                            offboard_loss="hold") as link:
        f = Flight(vehicle, link, t0)
        params: dict[str, Any] = {}
        try:
            _sequence(f, link, alt_m, params)
        except BenchError as exc:
            run["error"] = str(exc)
            say(t0, f"{vehicle.kind}: stopped early: {exc}")
        finally:
            f.tail.close()
        offset = 0.0 if vehicle.truth_clock_exact else f.tail.min_delay_s
        truth = [[r[0] + offset, *r[1:]] for r in f.tail.rows]
        run.update(events=f.events, segments=f.segments, setpoints=f.setpoints, reported=f.reported,
                   truth=truth, truth_clock_offset_s=offset, params=params, takeoff_alt_m=alt_m,
                   truth_columns="t north east down v_north v_east v_down armed landed yaw",
                   reported_columns="t north east down v_north v_east v_down yaw (mission frame; yaw from ATTITUDE)",
                   link_drops=dict(link.drops), status_texts=[x[2] for x in link.status_texts])
    return run


def _sequence(f: Flight, link: MavlinkVehicleLink, alt_m: float, params: dict[str, Any]) -> None:
    t0, kind = f.t0, f.vehicle.kind
    link.wait_connected(60.0)
    f.mark("connected")
    tel = lambda: link.telemetry  # noqa: E731
    f.run(lambda: tel().system_status == 3 and tel().landed_state is LandedState.ON_GROUND
          and tel().origin_known and math.isfinite(tel().pos_ned_m[0]), 60.0, "ready to arm (STANDBY, on the ground)")
    t_ready = f.mark("ready")
    say(t0, f"{kind}: ready to arm; 3 s of boot figures on the ground, reading the gains")
    reads = {name: link.read_param(name) for name in PARAMS_TO_READ}
    f.run(lambda: f.now() >= t_ready + 3.0 and all(h.done for h in reads.values()), 15.0, "boot window")
    params.update({n: h.value for n, h in reads.items() if h.ok})
    f.mark("boot_end")
    if tel().mode is not FlightMode.HOLD:
        link.hold()  # PX4 refuses to arm in a mode that cannot run (docs/px4-facts.md §14)
    f.mark("arm_cmd")
    arm = link.arm()  # sets COM_OBL_RC_ACT = 5 (hold) first
    f.run(lambda: tel().armed or (arm.done and not arm.ok), 15.0, "armed")
    if not tel().armed:
        raise BenchError(f"arming: {arm.result.value}; {[x[2] for x in link.status_texts][-3:]}")
    f.mark("armed")
    f.watch("in_air", lambda: tel().landed_state is LandedState.IN_AIR)
    f.watch("takeoff_mode", lambda: tel().mode is FlightMode.TAKEOFF)
    f.watch("reached_reported", lambda: abs(float(tel().pos_ned_m[2]) + alt_m) < 0.3)
    f.watch("reached_truth", lambda: bool(f.tail.rows) and -f.tail.rows[-1][3] > alt_m - 0.3)
    f.watch("takeoff_done", lambda: "takeoff_mode" in f.events and tel().mode is FlightMode.HOLD)
    f.mark("takeoff_cmd")
    link.takeoff(HOME.alt_m + alt_m)  # AMSL, as agent.py: origin altitude - start down
    say(t0, f"{kind}: armed; take-off to {alt_m:g} m")
    f.run(lambda: "in_air" in f.events and ("takeoff_done" in f.events or (
        "reached_reported" in f.events and f.now() > f.events["reached_reported"] + 15.0)),
          60.0, "take-off done (Hold, or 15 s at the altitude)")
    say(t0, f"{kind}: take-off done at {-float(tel().pos_ned_m[2]):.2f} m reported; OFFBOARD")
    f.set_setpoint((0.0, 0.0, 0.0))
    f.run(lambda: link.setpoints_sent >= 2, 5.0, "first setpoints")
    f.mark("offboard_cmd")
    retry = {"handle": link.start_offboard(), "sent_s": time.monotonic()}

    def offboard() -> bool:
        if tel().mode is FlightMode.OFFBOARD:
            return True
        if retry["handle"].done and time.monotonic() - retry["sent_s"] >= 1.0:
            retry.update(handle=link.start_offboard(), sent_s=time.monotonic())
        return False
    f.run(offboard, 10.0, "OFFBOARD")
    f.mark("offboard")
    busy0 = _cpu_times()
    for label, v, dur in schedule():
        f.set_setpoint(v, label)
        seg = f.segments[-1]

        def segment_over(seg: dict[str, Any] = seg, dur: float = dur) -> bool:
            return not math.isnan(seg["t"]) and f.now() >= seg["t"] + dur
        f.run(segment_over, dur + 5.0, f"segment {label}")
        if tel().mode is not FlightMode.OFFBOARD:
            raise BenchError(f"left OFFBOARD during {label}: mode {tel().mode.value}")
        if label.endswith("stop"):
            say(t0, f"{kind}: step {label[:-5]} done")
    f.mark("steps_end")
    busy1 = _cpu_times()
    params["_machine_busy_pct"] = 100.0 * (busy1[0] - busy0[0]) / max(1, busy1[1] - busy0[1])
    params["_loadavg"] = os.getloadavg()[0]
    f.set_setpoint(None)
    f.mark("land_cmd")
    landing = {"handle": link.land(), "sent_s": time.monotonic()}
    f.watch("landed", lambda: tel().landed_state is LandedState.ON_GROUND)

    def in_land() -> bool:
        if tel().mode is FlightMode.LAND or not tel().armed:
            return True
        if landing["handle"].done and time.monotonic() - landing["sent_s"] >= 1.0:
            landing.update(handle=link.land(), sent_s=time.monotonic())
        return False
    f.run(in_land, 10.0, "LAND")
    say(t0, f"{kind}: landing")

    disarm_sent = {"t": -math.inf}

    def disarmed() -> bool:
        landed_s = f.events.get("landed", math.inf)
        if tel().armed and f.now() > max(landed_s, disarm_sent["t"]) + 5.0:
            link.disarm()  # down but armed: PX4's landing disarm did not come
            disarm_sent["t"] = f.now()
        return not tel().armed and tel().landed_state in (LandedState.ON_GROUND, LandedState.UNDEFINED)
    f.run(disarmed, 90.0, "disarmed on the ground")
    f.mark("disarmed")
    say(t0, f"{kind}: disarmed")


def _cpu_times() -> tuple[int, int]:
    """(busy, total) jiffies of all cores from /proc/stat."""
    fields = [int(x) for x in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    idle = fields[3] + fields[4]
    return sum(fields) - idle, sum(fields)


# ----------------------------------------------------------------------------- analysis


def _zoh(t_sp: np.ndarray, v_sp: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The setpoint in force at each t (zero before the first)."""
    i = np.searchsorted(t_sp, t, side="right") - 1
    out = v_sp[np.clip(i, 0, None)]
    out[i < 0] = 0.0
    return out


def _interp(t_src: np.ndarray, x: np.ndarray, t: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(t, t_src, x[:, j]) for j in range(x.shape[1])], axis=1)


def _crossing(tau: np.ndarray, f: np.ndarray, level: float, below: bool = False) -> float:
    hit = np.nonzero(f <= level if below else f >= level)[0]
    if hit.size == 0:
        return math.nan
    i = int(hit[0])
    if i == 0:
        return float(tau[0])
    return float(tau[i - 1] + (level - f[i - 1]) / (f[i] - f[i - 1]) * (tau[i] - tau[i - 1]))


def _ls_shift(t: np.ndarray, vel: np.ndarray, t_sp: np.ndarray, v_sp: np.ndarray,
              gain: bool = False) -> tuple[float, float]:
    """Shift d [s] minimising mean |v(t) - k sp(t - d)|^2 (k = 1, or the best gain); (d, k)."""
    best = (math.inf, math.nan, math.nan)
    for d in np.arange(0.0, 2.0, 0.01):
        s = _zoh(t_sp, v_sp, t - d)
        k = float(np.sum(vel * s) / np.sum(s * s)) if gain and np.sum(s * s) > 0 else 1.0
        cost = float(np.mean(np.sum((vel - k * s) ** 2, axis=1)))
        if cost < best[0]:
            best = (cost, float(d), k)
    return best[1], best[2]


def steps_of(run: dict[str, Any]) -> list[dict[str, Any]]:
    """The measured steps: from the previous setpoint to a non-zero one, with the stop after."""
    segs, end = run["segments"], run["events"].get("steps_end", math.nan)
    out = []
    for i, seg in enumerate(segs):
        if i == 0 or not any(seg["v"]):
            continue
        t_end = segs[i + 1]["t"] if i + 1 < len(segs) else end
        stop = None
        if i + 1 < len(segs) and not any(segs[i + 1]["v"]):
            stop = (segs[i + 1]["t"], segs[i + 2]["t"] if i + 2 < len(segs) else end)
        out.append({"label": seg["label"], "v_from": segs[i - 1]["v"], "v_to": seg["v"],
                    "t_start": seg["t"], "t_end": t_end, "stop": stop})
    return out


def step_figures(t: np.ndarray, vel: np.ndarray, pos: np.ndarray, t_sp: np.ndarray, v_sp: np.ndarray,
                 st: dict[str, Any]) -> dict[str, float]:
    v_to, v_from = np.array(st["v_to"]), np.array(st["v_from"])
    u = (v_to - v_from) / np.linalg.norm(v_to - v_from)
    before = (t >= st["t_start"] - 0.2) & (t < st["t_start"])
    v_base = vel[before].mean(axis=0)
    amp = float((v_to - v_base) @ u)
    hold = (t >= st["t_start"]) & (t <= st["t_end"])
    tau, frac = t[hold] - st["t_start"], ((vel[hold] - v_base) @ u) / amp
    fig = {"cmd": float(np.linalg.norm(v_to)), "dead": _crossing(tau, frac, 0.05),
           "t63": _crossing(tau, frac, 0.63), "t90": _crossing(tau, frac, 0.90),
           "peak": float(frac.max()), "overshoot_pct": max(0.0, float(frac.max()) - 1.0) * 100.0}
    for s in (1, 2, 5):
        fig[f"at{s}"] = float(np.interp(s, tau, frac)) if s <= tau[-1] else math.nan
    t_win_end = st["stop"][1] if st["stop"] else st["t_end"]
    win = (t >= st["t_start"] - 0.5) & (t <= t_win_end)
    fig["lag"], _ = _ls_shift(t[win], vel[win], t_sp, v_sp)
    fig["stop"] = fig["brake"] = math.nan
    if st["stop"]:
        z0, z1 = st["stop"]
        m = (t >= z0) & (t <= z1)
        fig["stop"] = _crossing(t[m] - z0, np.linalg.norm(vel[m], axis=1), STOP_SPEED_M_S, below=True)
        fig["brake"] = float(np.max((pos[m] - pos[m][0]) @ (v_to / np.linalg.norm(v_to))))
    return fig


def _nan_stat(fn: Callable[[np.ndarray], Any], x: np.ndarray) -> float:
    """``fn`` of the finite values of x (NaN if none: traces recorded without yaw)."""
    x = x[np.isfinite(x)]
    return float(fn(x)) if x.size else math.nan


def estimator_figures(run: dict[str, Any]) -> dict[str, float]:
    ev = run["events"]
    tr, rp = np.array(run["truth"]), np.array(run["reported"])
    rp = rp[(rp[:, 0] >= tr[0, 0]) & (rp[:, 0] <= tr[-1, 0])]
    t = rp[:, 0]
    ep = rp[:, 1:4] - _interp(tr[:, 0], tr[:, 1:4], t)
    evel = rp[:, 4:7] - _interp(tr[:, 0], tr[:, 4:7], t)
    boot = (t >= ev["ready"]) & (t <= ev["boot_end"])
    fl = (t >= ev["offboard"]) & (t <= ev["steps_end"])
    b, m, s = ep[boot].mean(axis=0), ep[fl].mean(axis=0), ep[fl].std(axis=0)
    slope = [np.polyfit(t[fl], ep[fl, j], 1)[0] * 60.0 for j in range(3)]
    vm, vs = evel[fl].mean(axis=0), evel[fl].std(axis=0)
    yaw_err = np.full(len(t), math.nan)
    if rp.shape[1] > 7 and tr.shape[1] > 9:
        true_yaw = np.unwrap(tr[:, 9])
        yaw_err = np.degrees((rp[:, 7] - np.interp(t, tr[:, 0], true_yaw) + math.pi) % (2 * math.pi) - math.pi)
    ye = yaw_err[fl]
    return {"boot_n": b[0], "boot_e": b[1], "boot_d": b[2], "boot_h": math.hypot(b[0], b[1]),
            "boot_h_std": math.hypot(*ep[boot].std(axis=0)[:2]) / math.sqrt(2), "boot_d_std": ep[boot, 2].std(),
            "fl_n": m[0], "fl_e": m[1], "fl_d": m[2], "fl_h": math.hypot(m[0], m[1]),
            "fl_h_std": math.sqrt((s[0] ** 2 + s[1] ** 2) / 2), "fl_d_std": s[2],
            "drift_h": math.hypot(slope[0], slope[1]), "drift_n": slope[0], "drift_e": slope[1], "drift_d": slope[2],
            "vel_h_mean": math.hypot(vm[0], vm[1]), "vel_d_mean": vm[2],
            "vel_h_std": math.sqrt((vs[0] ** 2 + vs[1] ** 2) / 2), "vel_d_std": vs[2],
            "yaw_boot": _nan_stat(np.mean, yaw_err[boot]), "yaw_mean": _nan_stat(np.mean, ye),
            "yaw_std": _nan_stat(np.std, ye), "yaw_max": _nan_stat(np.max, np.abs(ye)),
            "samples_boot": int(boot.sum()), "samples_flight": int(fl.sum())}


def analyse(run: dict[str, Any]) -> dict[str, Any]:
    steps = steps_of(run)
    ev = run["events"]
    sp = np.array(run["setpoints"])
    t_sp, v_sp = sp[:, 0], sp[:, 1:4]
    t = np.arange(steps[0]["t_start"] - 1.0, ev["steps_end"], GRID_S)
    out: dict[str, Any] = {"steps": [s["label"] for s in steps]}
    for source in ("truth", "reported"):
        d = np.array(run[source])
        pos, vel = _interp(d[:, 0], d[:, 1:4], t), _interp(d[:, 0], d[:, 4:7], t)
        seq = (t >= steps[0]["t_start"])
        shift, _ = _ls_shift(t[seq], vel[seq], t_sp, v_sp)
        shift_g, k = _ls_shift(t[seq], vel[seq], t_sp, v_sp, gain=True)
        out[source] = {"figures": [step_figures(t, vel, pos, t_sp, v_sp, s) for s in steps],
                       "lag": shift, "lag_g": shift_g, "gain": k, "vel": vel}
    seq = t >= steps[0]["t_start"]
    tr = np.array(run["truth"])
    out["rep_vs_truth"], _ = _ls_shift(t[seq], out["reported"]["vel"][seq], tr[:, 0], tr[:, 4:7])
    out["estimator"] = estimator_figures(run)
    tl = {"boot_to_ready": ev["ready"] - ev.get("vehicle_start", 0.0),
          "arm": ev["armed"] - ev["arm_cmd"],
          "takeoff_reached_truth": ev.get("reached_truth", math.nan) - ev["takeoff_cmd"],
          "takeoff_reached_reported": ev.get("reached_reported", math.nan) - ev["takeoff_cmd"],
          "takeoff_done": ev.get("takeoff_done", math.nan) - ev["takeoff_cmd"],
          "offboard": ev["offboard"] - ev["offboard_cmd"],
          "landing": ev.get("landed", math.nan) - ev["land_cmd"],
          "land_to_disarm": ev["disarmed"] - ev["land_cmd"], "flight": ev["disarmed"] - ev["armed"]}
    out["timeline"] = tl
    tr_alt = -tr[(tr[:, 0] >= ev["offboard"]) & (tr[:, 0] < ev["offboard"] + 1.0), 3]
    out["hover_alt_truth"] = float(tr_alt.mean()) if tr_alt.size else math.nan
    return out


# ----------------------------------------------------------------------------- tables


def _f(x: float, spec: str = ".2f") -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, spec)


def print_tables(runs: list[dict[str, Any]], results: list[dict[str, Any]]) -> None:
    kinds = " / ".join(r["kind"] for r in runs)
    cols = [("dead", "dead s", ".2f"), ("t63", "t63 s", ".2f"), ("t90", "t90 s", ".2f"),
            ("peak", "peak", ".2f"), ("overshoot_pct", "overshoot %", ".0f"), ("at1", "@1s", ".2f"),
            ("at2", "@2s", ".2f"), ("at5", "@5s", ".2f"), ("lag", "lag s", ".2f"),
            ("stop", "stop s", ".2f"), ("brake", "brake m", ".2f")]
    for source, title in (("truth", "TRUE velocity (SIH / mock truth)"),
                          ("reported", "REPORTED velocity (LOCAL_POSITION_NED)")):
        print(f"\n### step response on {title}; cells: {kinds}")
        print("| step | cmd m/s | " + " | ".join(c[1] for c in cols) + " |")
        print("|---" * (len(cols) + 2) + "|")
        for i, label in enumerate(results[0]["steps"]):
            figs = [res[source]["figures"][i] for res in results]
            cells = [" / ".join(_f(fg[key], spec) for fg in figs) for key, _, spec in cols]
            print(f"| {label} | {figs[0]['cmd']:.2f} | " + " | ".join(cells) + " |")
    head = "| figure | " + " | ".join(r["kind"] for r in runs) + " |\n" + "|---" * (len(runs) + 1) + "|"
    print("\n### lag over the whole step sequence (least-squares time shift, 10 ms grid)")
    print(head)
    for label, fn in (
            ("truth vs setpoint, shift only [s]", lambda r: _f(r["truth"]["lag"])),
            ("truth vs setpoint, shift with best gain [s] (gain)",
             lambda r: f"{_f(r['truth']['lag_g'])} ({_f(r['truth']['gain'])})"),
            ("reported vs setpoint, shift only [s]", lambda r: _f(r["reported"]["lag"])),
            ("reported vs setpoint, shift with best gain [s] (gain)",
             lambda r: f"{_f(r['reported']['lag_g'])} ({_f(r['reported']['gain'])})"),
            ("reported vs truth velocity [s]", lambda r: _f(r["rep_vs_truth"]))):
        print(f"| {label} | " + " | ".join(fn(r) for r in results) + " |")
    print("\n### estimator: reported minus true (mission frame); flight = OFFBOARD until the land command")
    print(head)
    rows = [("boot offset N, E, D [m]", lambda e: f"{e['boot_n']:+.3f}, {e['boot_e']:+.3f}, {e['boot_d']:+.3f}"),
            ("boot offset horizontal / vertical [m]", lambda e: f"{e['boot_h']:.3f} / {e['boot_d']:+.3f}"),
            ("boot std horizontal (per axis) / vertical [m]",
             lambda e: f"{e['boot_h_std']:.3f} / {e['boot_d_std']:.3f}"),
            ("flight mean N, E, D [m]", lambda e: f"{e['fl_n']:+.3f}, {e['fl_e']:+.3f}, {e['fl_d']:+.3f}"),
            ("flight mean horizontal / vertical [m]", lambda e: f"{e['fl_h']:.3f} / {e['fl_d']:+.3f}"),
            ("flight std horizontal (per axis) / vertical [m]", lambda e: f"{e['fl_h_std']:.3f} / {e['fl_d_std']:.3f}"),
            ("drift rate horizontal / vertical [m/min]", lambda e: f"{e['drift_h']:.3f} / {e['drift_d']:+.3f}"),
            ("drift rate N, E [m/min]", lambda e: f"{e['drift_n']:+.3f}, {e['drift_e']:+.3f}"),
            ("velocity error mean horizontal / vertical [m/s]",
             lambda e: f"{e['vel_h_mean']:.3f} / {e['vel_d_mean']:+.3f}"),
            ("velocity error std horizontal (per axis) / vertical [m/s]",
             lambda e: f"{e['vel_h_std']:.3f} / {e['vel_d_std']:.3f}"),
            ("yaw error at boot; in flight mean / std / max |.| [deg]",
             lambda e: f"{_f(e['yaw_boot'], '+.1f')}; {_f(e['yaw_mean'], '+.1f')} / {_f(e['yaw_std'], '.1f')}"
                       f" / {_f(e['yaw_max'], '.1f')}"),
            ("samples boot / flight", lambda e: f"{e['samples_boot']} / {e['samples_flight']}")]
    for label, fn in rows:
        print(f"| {label} | " + " | ".join(fn(r["estimator"]) for r in results) + " |")
    print("\n### timeline [s]")
    print(head)
    for key, label in (("boot_to_ready", "process start -> ready to arm (STANDBY)"), ("arm", "arm command -> armed"),
                       ("takeoff_reached_truth", "take-off command -> truth within 0.3 m of the altitude"),
                       ("takeoff_reached_reported", "take-off command -> reported within 0.3 m"),
                       ("takeoff_done", "take-off command -> Hold (take-off done)"),
                       ("offboard", "OFFBOARD command -> mode OFFBOARD"), ("landing", "land command -> landed"),
                       ("land_to_disarm", "land command -> disarmed"), ("flight", "armed -> disarmed")):
        print(f"| {label} | " + " | ".join(_f(r["timeline"][key], ".1f") for r in results) + " |")
    print("| true altitude at OFFBOARD [m] | " + " | ".join(_f(r["hover_alt_truth"]) for r in results) + " |")
    print("| machine busy during the steps [% of all cores] (load average) | " + " | ".join(
        f"{_f(r['params'].get('_machine_busy_pct'), '.0f')} ({_f(r['params'].get('_loadavg'), '.2f')})"
        for r in runs) + " |")


# ----------------------------------------------------------------------------- fitting
#
# The model structure the mock is being given, simulated on PX4's recorded setpoints:
#
#   e      = v_sp(t - delay) - v
#   a_sp   = P e + I int(e) - D a_f            (PositionControl::_velocityControl; a_f: the
#                                              velocity derivative through MPC_VELD_LP)
#   a_att' = (a_sp - a_att) / tau              (attitude / thrust-direction lag)
#   v'     = a_att - (KDV / MASS) v            (SIH: F_drag = -SIH_KDV v, mass SIH_MASS)
#
# per axis (the tilt limit, 45 deg, is far from reached at 2 m/s), with the gains PX4 reported
# (or PX4's source defaults). Horizontal (N, E) and vertical (D) are fitted apart. Candidates are
# simulated all at once (numpy, one array row each) and scored by the mean squared velocity
# error against the truth over the step sequence.

#: PX4 main 02e73e3b6f defaults (multicopter_position_control_gain_params.c, _params.c,
#: sih_params.c), used only when a trace lacks the value PX4 reported.
PX4_SOURCE_DEFAULTS = {"MPC_XY_VEL_P_ACC": 1.8, "MPC_XY_VEL_I_ACC": 0.4, "MPC_XY_VEL_D_ACC": 0.2,
                       "MPC_Z_VEL_P_ACC": 4.0, "MPC_Z_VEL_I_ACC": 2.0, "MPC_Z_VEL_D_ACC": 0.0,
                       "MPC_VELD_LP": 5.0, "SIH_KDV": 1.0, "SIH_MASS": 1.0}
FIT_DT_S = 0.01


def _fit_data(run: dict[str, Any]) -> dict[str, Any]:
    ev, steps = run["events"], steps_of(run)
    sp, tr, rp = np.array(run["setpoints"]), np.array(run["truth"]), np.array(run["reported"])
    t = np.arange(ev["offboard"] + 1.0, ev["steps_end"], FIT_DT_S)
    p = {n: float(run["params"].get(n, v)) for n, v in PX4_SOURCE_DEFAULTS.items()}
    v = _interp(tr[:, 0], tr[:, 4:7], t)
    return {"t": t, "sp": _zoh(sp[:, 0], sp[:, 1:4], t), "v": v,
            "err": _interp(rp[:, 0], rp[:, 4:7], t) - v,  # what PX4's controller sees on top of v
            "mask": t >= steps[0]["t_start"] - 1.0, "steps": steps, "params": p,
            "from_vehicle": sorted(n for n in PX4_SOURCE_DEFAULTS if n in run["params"])}


def simulate(sp: np.ndarray, v0: np.ndarray, model: str, cand: dict[str, np.ndarray],
             gains: tuple[float, float, float], lp_hz: float, err: np.ndarray | None = None,
             v_ref: np.ndarray | None = None, mask: np.ndarray | None = None) -> np.ndarray:
    """Simulate C candidates on setpoints ``sp`` (K, A) [m/s]; ``err`` (K, A): the estimator's
    velocity error added to what the controller sees (None: it sees the truth). Returns the
    cost (C,) against ``v_ref`` over ``mask``, or (no ``v_ref``) the first candidate's (K, A)."""
    n_c = len(next(iter(cand.values())))
    k_steps, n_a = sp.shape
    err = np.zeros_like(sp) if err is None else err
    delay = np.rint(cand["delay"] / FIT_DT_S).astype(int)
    v = np.repeat(v0[None, :], n_c, axis=0)
    v_int, a_att, a_f = np.zeros_like(v), np.zeros_like(v), np.zeros_like(v)
    p_gain, i_gain, d_gain = gains
    alpha = FIT_DT_S / (FIT_DT_S + 1.0 / (2.0 * math.pi * lp_hz)) if lp_hz > 0 else 1.0
    c_tau = np.minimum(1.0, FIT_DT_S / np.maximum(cand.get("tau", np.zeros(n_c)), 1e-9))[:, None]
    drag = cand.get("kdv", np.zeros(n_c))[:, None]
    cost = np.zeros(n_c)
    trace = np.empty((k_steps, n_a)) if v_ref is None else None
    for k in range(k_steps):
        s = sp[np.clip(k - delay, 0, None)]  # (C, A): each candidate's delayed setpoint
        if model == "pid":
            v_seen = v + err[k]
            e = s - v_seen
            a_sp = p_gain * e + v_int - d_gain * a_f
            v_int += i_gain * e * FIT_DT_S
            a_att += (a_sp - a_att) * c_tau
            v = v + (a_att - drag * v) * FIT_DT_S
            a_f += alpha * ((v + err[min(k + 1, k_steps - 1)] - v_seen) / FIT_DT_S - a_f)
        else:  # first-order lag with time constant tau
            v = v + (s - v) * c_tau
        if v_ref is None:
            trace[k] = v[0]
        elif mask is None or mask[k]:
            cost += np.sum((v - v_ref[k][None, :]) ** 2, axis=1)
    return trace if trace is not None else cost / max(1, int(mask.sum()) if mask is not None else k_steps)


def _grid(spec: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    mesh = np.meshgrid(*spec.values(), indexing="ij")
    return {name: m.ravel() for name, m in zip(spec, mesh)}


def _gains(p: dict[str, float], axes: list[int]) -> tuple[float, float, float]:
    if axes == [2]:
        return p["MPC_Z_VEL_P_ACC"], p["MPC_Z_VEL_I_ACC"], p["MPC_Z_VEL_D_ACC"]
    return p["MPC_XY_VEL_P_ACC"], p["MPC_XY_VEL_I_ACC"], p["MPC_XY_VEL_D_ACC"]


def _candidates(cand: dict[str, np.ndarray], model: str, fixed_kdv: bool, p: dict[str, float]) -> dict[str, np.ndarray]:
    c = dict(cand)
    if model == "pid" and fixed_kdv:
        c["kdv"] = np.full(len(cand["delay"]), p["SIH_KDV"] / p["SIH_MASS"])
    return c


def fit_axes(data: list[dict[str, Any]], axes: list[int], model: str, spec: dict[str, np.ndarray],
             fixed_kdv: bool, with_err: bool) -> tuple[dict[str, float], float]:
    """Grid search, then a finer grid around the best; joint over every trace. (best, RMS)."""
    def score(cand: dict[str, np.ndarray]) -> np.ndarray:
        total = np.zeros(len(cand["delay"]))
        for d in data:
            p = d["params"]
            total += simulate(d["sp"][:, axes], d["v"][0, axes], model, _candidates(cand, model, fixed_kdv, p),
                              _gains(p, axes), p["MPC_VELD_LP"], d["err"][:, axes] if with_err else None,
                              d["v"][:, axes], d["mask"])
        return total / len(data)

    cand = _grid(spec)
    cost = score(cand)
    best = {n: float(a[int(np.argmin(cost))]) for n, a in cand.items()}
    fine = {}
    for n, a in spec.items():
        step = float(a[1] - a[0]) if len(a) > 1 else 0.0
        fine[n] = np.unique(np.clip(np.linspace(best[n] - step, best[n] + step, 9), a[0], a[-1])) if step else a
    cand = _grid(fine)
    cost = score(cand)
    i = int(np.argmin(cost))
    return {n: float(a[i]) for n, a in cand.items()}, math.sqrt(float(cost[i]) / len(axes))


FIT_MODELS: tuple[tuple[str, str, bool, bool, bool, bool], ...] = (
    # name, model, fixed drag, fit drag, estimator error injected, delay fitted
    ("PX4 PID + SIH drag + attitude lag; controller sees the truth", "pid", True, False, False, True),
    ("PX4 PID + SIH drag + attitude lag; controller sees the reported velocity", "pid", True, False, True, True),
    ("same, no delay (tau alone)", "pid", True, False, True, False),
    ("PX4 PID + drag fitted + attitude lag; controller sees the reported velocity", "pid", False, True, True, True),
    ("first-order lag + delay (no PID, no estimator)", "lag", False, False, False, True),
)


def run_fit(paths: list[str], kind: str) -> int:
    runs = []
    for path in paths:
        doc = json.loads(Path(path).read_text())
        runs += [(path, r) for r in doc["runs"] if r["kind"] == kind and not r.get("error")]
    if not runs:
        print(f"error: no complete {kind} run in {', '.join(paths)}", file=sys.stderr)
        return 2
    data = [_fit_data(r) for _, r in runs]
    print(f"# fit to {len(runs)} {kind} trace(s): {', '.join(p for p, _ in runs)}")
    print(f"gains used (from the vehicle: {', '.join(data[0]['from_vehicle']) or 'none'}; else PX4 source "
          f"defaults): " + ", ".join(f"{n} {v:g}" for n, v in data[0]["params"].items()))
    tau_g, delay_g = np.arange(0.0, 0.61, 0.02), np.arange(0.0, 0.31, 0.02)
    fits = []
    for name, model, fixed, free_kdv, with_err, fit_delay in FIT_MODELS:
        t_start = time.monotonic()
        delays = delay_g if fit_delay else np.zeros(1)
        spec = ({"tau": np.arange(0.05, 3.01, 0.05), "delay": delays} if model == "lag" else
                {"tau": tau_g, "delay": delays, **({"kdv": np.arange(0.0, 2.01, 0.1)} if free_kdv else {})})
        bh, rms_h = fit_axes(data, [0, 1], model, spec, fixed, with_err)
        bz, rms_z = fit_axes(data, [2], model, spec, fixed, with_err)
        say(t_start, f"fitted: {name}")
        fits.append((name, model, bh, bz, rms_h, rms_z, fixed, with_err))
    kdv = data[0]["params"]["SIH_KDV"] / data[0]["params"]["SIH_MASS"]
    print(f"\n### best fits, joint over the traces (SIH drag KDV/MASS = {kdv:g} 1/s where fixed); "
          "RMS = per-axis true-velocity error over the step sequence")
    print("| model | horizontal fit | RMS N,E m/s | vertical fit | RMS D m/s |\n|---|---|---|---|---|")

    def desc(b: dict[str, float]) -> str:
        return ", ".join(f"{n} {v:.2f}" + (" 1/s" if n == "kdv" else " s") for n, v in b.items())
    for name, _, bh, bz, rms_h, rms_z, _, _ in fits:
        print(f"| {name} | {desc(bh)} | {rms_h:.3f} | {desc(bz)} | {rms_z:.3f} |")
    for (path, _), d in zip(runs, data):
        labels = [s["label"] for s in d["steps"]]
        print(f"\n### RMS of |v_model - v_true| per step (step + its stop) [m/s], {Path(path).name}")
        print("| model | " + " | ".join(labels) + " | all |")
        print("|---" * (len(labels) + 2) + "|")
        for name, model, bh, bz, _, _, fixed, with_err in fits:
            p = d["params"]
            v_sim = np.zeros_like(d["v"])
            for axes, b in (([0, 1], bh), ([2], bz)):
                c = _candidates({n: np.array([v]) for n, v in b.items()}, model, fixed, p)
                v_sim[:, axes] = simulate(d["sp"][:, axes], d["v"][0, axes], model, c, _gains(p, axes),
                                          p["MPC_VELD_LP"], d["err"][:, axes] if with_err else None)
            err = np.linalg.norm(v_sim - d["v"], axis=1)
            cells = []
            for s in d["steps"]:
                end = s["stop"][1] if s["stop"] else s["t_end"]
                m = (d["t"] >= s["t_start"]) & (d["t"] <= end)
                cells.append(f"{math.sqrt(float(np.mean(err[m] ** 2))):.3f}")
            cells.append(f"{math.sqrt(float(np.mean(err[d['mask']] ** 2))):.3f}")
            print(f"| {name} | " + " | ".join(cells) + " |")
    print_estimator_fit(runs)
    return 0


def _moving_average(x: np.ndarray, n: int) -> np.ndarray:
    kernel = np.ones(n) / n
    return np.stack([np.convolve(np.pad(x[:, j], (n // 2, n - 1 - n // 2), mode="edge"), kernel, "valid")
                     for j in range(x.shape[1])], axis=1)


def _gauss_markov(x: np.ndarray, rate_hz: float) -> tuple[float, float]:
    """(RMS about the mean, 1/e time of the autocorrelation [s]) of samples x (n, cols)."""
    x = x - x.mean(axis=0)
    acf = np.array([np.mean(np.sum(x[: len(x) - lag] * x[lag:], axis=1)) for lag in range(len(x) // 2)])
    below = np.nonzero(acf < acf[0] / math.e)[0]
    return math.sqrt(float(acf[0]) / x.shape[1]), (below[0] / rate_hz if below.size else math.nan)


def print_estimator_fit(runs: list[tuple[str, dict[str, Any]]]) -> None:
    """Estimator error sizes: boot offset, slow (Gauss-Markov) part, white noise, yaw."""
    rate = 30.0
    print("\n### estimator error model (reported - true), over the offboard flight; h = per horizontal axis")
    print("| trace | boot offset N, E, D m | pos slow std h / v m | pos slow 1/e time h / v s "
          "| pos drift rate h / v m/min | pos white std h / v m | vel error std h / v m/s "
          "| vel error 1/e time h / v s | vel white std h / v m/s | yaw error boot; mean / std deg |")
    print("|---" * 10 + "|")
    for path, run in runs:
        ev = run["events"]
        tr, rp = np.array(run["truth"]), np.array(run["reported"])
        rp = rp[(rp[:, 0] >= ev["offboard"]) & (rp[:, 0] <= ev["steps_end"])]
        t = rp[:, 0]
        grid = np.arange(t[0], t[-1], 1.0 / rate)
        ep = _interp(t, rp[:, 1:4] - _interp(tr[:, 0], tr[:, 1:4], t), grid)
        evel = _interp(t, rp[:, 4:7] - _interp(tr[:, 0], tr[:, 4:7], t), grid)
        est = estimator_figures(run)
        slow = _moving_average(ep, int(rate))  # 1 s
        (ph_std, ph_tau), (pv_std, pv_tau) = _gauss_markov(slow[:, :2], rate), _gauss_markov(slow[:, 2:], rate)
        (vh_std, vh_tau), (vv_std, vv_tau) = _gauss_markov(evel[:, :2], rate), _gauss_markov(evel[:, 2:], rate)
        wp, wv = ep - slow, evel - _moving_average(evel, int(rate))
        h = lambda a: math.sqrt(float(np.mean(a[:, :2] ** 2)))  # noqa: E731
        print(f"| {Path(path).name} | {est['boot_n']:+.3f}, {est['boot_e']:+.3f}, {est['boot_d']:+.3f} "
              f"| {ph_std:.3f} / {pv_std:.3f} | {_f(ph_tau, '.1f')} / {_f(pv_tau, '.1f')} "
              f"| {est['drift_h']:.3f} / {est['drift_d']:+.3f} | {h(wp):.4f} / {float(np.std(wp[:, 2])):.4f} "
              f"| {vh_std:.3f} / {vv_std:.3f} | {_f(vh_tau, '.1f')} / {_f(vv_tau, '.1f')} "
              f"| {h(wv):.4f} / {float(np.std(wv[:, 2])):.4f} "
              f"| {_f(est['yaw_boot'], '+.1f')}; {_f(est['yaw_mean'], '+.1f')} / {_f(est['yaw_std'], '.1f')} |")
    boots = [estimator_figures(r) for _, r in runs]
    print(f"boot offset over {len(runs)} boots: horizontal {min(b['boot_h'] for b in boots):.3f}.."
          f"{max(b['boot_h'] for b in boots):.3f} m, vertical {min(b['boot_d'] for b in boots):+.3f}.."
          f"{max(b['boot_d'] for b in boots):+.3f} m; slow = 1 s moving average, white = the rest; 1/e "
          "times beyond about a third of the ~100 s window are not resolved")


# ----------------------------------------------------------------------------- main


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     epilog="See the module docstring for what is measured.")
    kind = parser.add_mutually_exclusive_group(required=True)
    kind.add_argument("--px4-sitl", metavar="DIR", help="a PX4 SITL build folder: fly real PX4 (SIH)")
    kind.add_argument("--mock", action="store_true", help="fly the bundled mock vehicle")
    kind.add_argument("--fit", nargs="+", metavar="TRACES.json", help="fit the mock's model to recorded traces")
    parser.add_argument("--both", action="store_true", help="with --px4-sitl: fly PX4, then the mock")
    parser.add_argument("--instance", type=int, default=7, metavar="K", help="PX4 instance number (default 7)")
    parser.add_argument("--kinematics", default="px4", choices=["px4", "ideal"], help="the mock's kinematics (default px4)")
    parser.add_argument("--mock-param", action="append", default=[], metavar="NAME=VALUE",
                        help="a mock parameter (repeatable)")
    parser.add_argument("--seed", type=int, default=None, help="the mock's random seed (its estimator errors)")
    parser.add_argument("--alt", type=float, default=5.0, help="take-off altitude above home, m (default 5)")
    parser.add_argument("--fit-kind", default="px4", choices=["px4", "mock"], help="which runs --fit uses")
    parser.add_argument("--run-dir", default=None, help="working folder (default: a new /tmp/bench-px4-response-*)")
    parser.add_argument("--out", default=None, help="traces JSON (default RUN_DIR/traces.json)")
    args = parser.parse_args(argv)
    command = shlex.join(["python", "bench/bench_px4_response.py", *(sys.argv[1:] if argv is None else argv)])
    if args.fit:
        print(f"command: {command}")
        code = run_fit(args.fit, args.fit_kind)
        print(f"\nreproduce: {command}")
        return code
    if args.both and not args.px4_sitl:
        parser.error("--both needs --px4-sitl DIR")
    t0 = time.monotonic()
    run_dir = Path(args.run_dir) if args.run_dir else Path(tempfile.mkdtemp(prefix="bench-px4-response-"))
    run_dir.mkdir(parents=True, exist_ok=True)
    out = Path(args.out) if args.out else run_dir / "traces.json"
    plan: list[str] = (["px4"] if args.px4_sitl else []) + (["mock"] if args.mock or args.both else [])
    notes: list[str] = []
    print(f"command: {command}")
    print(f"machine: {os.cpu_count()} cores, python {sys.version.split()[0]}; run folder {run_dir}")
    runs, results = [], []
    for kind_name in plan:
        vehicle: Any = (Px4Vehicle(args.px4_sitl, args.instance, run_dir, t0) if kind_name == "px4" else
                        MockVehicle(args.kinematics, args.mock_param, args.seed, run_dir, t0))
        try:
            vehicle.start()
            start_s = vehicle.child.started_s if vehicle.child else 0.0
            run = fly(vehicle, t0, args.alt)
            run["events"]["vehicle_start"] = start_s
        except BenchError as exc:
            print(f"error: {kind_name}: {exc}", file=sys.stderr)
            run = {"kind": kind_name, "vehicle": vehicle.describe, "error": str(exc)}
        finally:
            vehicle.stop()
        runs.append(run)
        print(f"vehicle: {run['vehicle']}" + (f"  -- STOPPED EARLY: {run['error']}" if run.get("error") else ""))
    out.write_text(json.dumps({"bench": "px4_response", "version": 1, "command": command, "notes": notes,
                               "runs": runs}) + "\n")
    for note in notes:
        print(f"note: {note}")
    complete = [r for r in runs if not r.get("error")]
    for r in complete:
        results.append(analyse(r))
    if complete:
        print_tables(complete, results)
    print(f"\ntraces: {out}")
    print(f"reproduce: {command}")
    return 0 if len(complete) == len(runs) else 1


if __name__ == "__main__":
    sys.exit(main())
