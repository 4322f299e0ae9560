"""The mock vehicle flies a full MAVSDK mission, seen only from outside.

A black-box check of ``python -m mock_vehicle`` with the native ``mavsdk`` 4.x binding
(its synchronous API, a ctypes layer over libcmavsdk) acting as the ground station,
exactly as a swarmlink agent or the stock MAVSDK offboard example would: wait for
``health_all_ok``, arm, take off, start offboard after one setpoint, fly a velocity leg,
stop offboard (Hold), land and watch PX4's auto-disarm. Displacements are checked twice:
against MAVSDK's telemetry and against the mock's ``--truth`` ground truth.

Three set-ups: one vehicle; two vehicles of one process, one reached over ``udpin`` and one
over ``udpout``; and two processes sending to one MAVSDK port, so that one connection carries
both systems and each vehicle sees the other's commands and setpoints.

The expected behaviour is real PX4's (``docs/px4-facts.md`` §4, §13, §14),
not whatever the mock happens to do. Only MIS_TAKEOFF_ALT is lowered to shorten the
flight; every other timing (COM_DISARM_LAND 2 s, MPC_LAND_SPEED, heartbeat 1 Hz) is PX4's.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from mavsdk import ComponentType, Configuration, Mavsdk, System
from mavsdk.plugins.action import Action
from mavsdk.plugins.offboard import Offboard, VelocityNedYaw
from mavsdk.plugins.param import Param
from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry

from _helpers import MockProcess, read_truth, start_mock, truth_for, wait_until

TAKEOFF_ALT_M = 1.0
LEG_SPEED_M_S = 1.0
LEG_DURATION_S = 3.0
#: The --truth JSON-lines fields of the CLI contract.
TRUTH_FIELDS = frozenset(
    {"t", "sysid", "north", "east", "down", "v_north", "v_east", "v_down", "yaw", "mode", "armed", "landed"}
)
#: PX4's COM_DISARM_LAND default: disarm 2 s after touchdown.
COM_DISARM_LAND_S = 2.0
#: MAVSDK learns armed/in_air from 1 Hz HEARTBEAT / EXTENDED_SYS_STATE (Action sets the latter
#: to 1 Hz), so a state change can reach the client up to ~1 s late; allow for it once.
TELEMETRY_LATENCY_S = 1.1


@pytest.fixture
def mock_factory(tmp_path: Path) -> Iterator[object]:
    """Start mock processes; SIGINT (then SIGKILL) every one of them at teardown."""
    started: list[MockProcess] = []

    def start(
        count: int, first_sysid: int, extra_args: tuple[str, ...] = (), onboard_port: int | None = None
    ) -> MockProcess:
        run_dir = tmp_path / f"mock{len(started)}"
        run_dir.mkdir()
        mock = start_mock(
            run_dir,
            count=count,
            first_sysid=first_sysid,
            params={"MIS_TAKEOFF_ALT": TAKEOFF_ALT_M},
            # fly_mission checks distances against speed x time and telemetry against the
            # truth to 5 cm: the ideal kinematics (PX4's: test_mock_px4_dynamics.py).
            extra_args=("--kinematics", "ideal", *extra_args),
            onboard_port=onboard_port,
        )
        started.append(mock)
        return mock

    yield start
    for mock in started:
        mock.stop()


@pytest.fixture
def gcs() -> Iterator[Mavsdk]:
    """A MAVSDK instance acting as ground station (sysid 245 / compid 190), destroyed after."""
    configuration = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    sdk = Mavsdk(configuration)
    try:
        yield sdk
    finally:
        sdk.destroy()
        configuration.destroy()


def wait_for_systems(sdk: Mavsdk, mock: MockProcess, sysids: set[int], timeout_s: float) -> dict[int, System]:
    """Wait until MAVSDK sees an autopilot for every sysid; fail early if the mock died."""
    found: dict[int, System] = {}

    def all_found() -> bool:
        assert mock.alive(), f"mock exited during discovery\n{mock.describe()}"
        for system in sdk.get_systems():
            sysid = system.get_system_id()
            if sysid in sysids and sysid not in found and system.has_autopilot() and system.is_connected():
                found[sysid] = system
        return set(found) == sysids

    wait_until(
        all_found,
        timeout_s,
        f"MAVSDK to discover autopilots {sorted(sysids)}; got {sorted(found)}",
        poll_s=0.05,
    )
    return found


@dataclass
class Flight:
    """One vehicle under test: its MAVSDK plugins and what the test recorded about it."""

    sysid: int
    system: System
    leg_ned_m_s: tuple[float, float, float]
    mock: MockProcess
    action: Action = field(init=False)
    telemetry: Telemetry = field(init=False)
    offboard: Offboard = field(init=False)

    def __post_init__(self) -> None:
        self.action = Action(self.system)
        self.telemetry = Telemetry(self.system)
        self.offboard = Offboard(self.system)

    def ned_m(self) -> tuple[float, float, float]:
        p = self.telemetry.position_velocity_ned().position
        return (p.north_m, p.east_m, p.down_m)

    def speed_m_s(self) -> float:
        v = self.telemetry.position_velocity_ned().velocity
        return math.sqrt(v.north_m_s**2 + v.east_m_s**2 + v.down_m_s**2)

    def mode(self) -> FlightMode:
        return FlightMode(self.telemetry.flight_mode())

    def __str__(self) -> str:
        return (
            f"sysid {self.sysid}: mode {self.mode().name}, armed {self.telemetry.armed()}, "
            f"landed {LandedState(self.telemetry.landed_state()).name}, ned {self.ned_m()}"
        )


def wait_all(flights: list[Flight], predicate, timeout_s: float, what: str) -> None:
    """Wait until ``predicate(flight)`` holds for every flight; say which did not."""

    def check() -> bool:
        for f in flights:
            assert (
                f.mock.alive()
            ), f"mock of sysid {f.sysid} exited while waiting for {what}\n{f.mock.describe()}"
        return all(predicate(f) for f in flights)

    try:
        wait_until(check, timeout_s, what, poll_s=0.02)
    except AssertionError as exc:
        states = "; ".join(str(f) for f in flights)
        raise AssertionError(f"{exc}; vehicle states: {states}") from None


def displacement(a: tuple[float, float, float], b: tuple[float, float, float]) -> tuple[float, float, float]:
    return (b[0] - a[0], b[1] - a[1], b[2] - a[2])


def truth_at_rest(f: Flight) -> tuple[float, float, float]:
    """The newest truth position of ``f``; the caller has waited for it to be at rest."""
    mock, sysid = f.mock, f.sysid
    assert mock.truth_path is not None
    records = truth_for(read_truth(mock.truth_path), sysid)
    assert records, f"no truth records for sysid {sysid} in {mock.truth_path}"
    last = records[-1]
    speed = math.sqrt(sum(float(last[k]) ** 2 for k in ("v_north", "v_east", "v_down")))
    assert speed < 0.05, f"truth says sysid {sysid} is still moving at {speed:.3f} m/s: {last}"
    return (float(last["north"]), float(last["east"]), float(last["down"]))


def wait_truth_settled(flights: list[Flight]) -> None:
    """Wait until each vehicle's truth file has a fresh at-rest record for it."""
    start_len = {f.sysid: len(truth_for(read_truth(f.mock.truth_path), f.sysid)) for f in flights}

    def settled() -> bool:
        for f in flights:
            mine = truth_for(read_truth(f.mock.truth_path), f.sysid)
            # Two new records at 10 Hz: the newest one was written after the caller's wait.
            if len(mine) < start_len[f.sysid] + 2:
                return False
            last = mine[-1]
            if math.sqrt(sum(float(last[k]) ** 2 for k in ("v_north", "v_east", "v_down"))) >= 0.05:
                return False
        return True

    sysids = [f.sysid for f in flights]
    wait_until(settled, 3.0, f"fresh at-rest truth records for sysids {sysids}", poll_s=0.05)


def fly_mission(flights: list[Flight]) -> None:
    """Arm, take off, offboard velocity leg, stop, land, auto-disarm: all vehicles in lockstep."""

    wait_all(flights, lambda f: f.telemetry.health_all_ok(), 10.0, "health_all_ok")
    for f in flights:
        # MIS_TAKEOFF_ALT was set with --param; read it back over the param protocol.
        assert f.action.get_takeoff_altitude() == pytest.approx(TAKEOFF_ALT_M, abs=1e-6)
        assert f.mode() == FlightMode.HOLD, f"PX4 boots in Hold (AUTO.LOITER): {f}"
    ground_ned = {f.sysid: f.ned_m() for f in flights}

    # One at a time: MAVSDK sends every command to every remote of a connection, so a vehicle
    # sharing it that does not filter on target_system would arm with its neighbour
    # (docs/px4-facts.md §1).
    for i, f in enumerate(flights):
        f.action.arm()
        wait_all([f], lambda f: f.telemetry.armed(), 2.0 + TELEMETRY_LATENCY_S, "armed")
        later = flights[i + 1 :]
        if later:
            seen_at = time.monotonic()

            def others_stayed_disarmed() -> bool:
                for other in later:
                    assert (
                        not other.telemetry.armed()
                    ), f"sysid {other.sysid} armed with sysid {f.sysid}: {other}"
                return time.monotonic() - seen_at >= TELEMETRY_LATENCY_S

            wait_until(others_stayed_disarmed, TELEMETRY_LATENCY_S + 1.0, "one heartbeat period")

    for f in flights:
        f.action.takeoff()
    # MPC_TKO_SPEED 1.5 m/s to 1 m takes under a second; allow the landed detector and 1 Hz telemetry.
    wait_all(
        flights,
        lambda f: f.telemetry.in_air()
        and f.mode() == FlightMode.HOLD
        and abs(f.ned_m()[2] - (ground_ned[f.sysid][2] - TAKEOFF_ALT_M)) < 0.15
        and f.speed_m_s() < 0.1,
        8.0,
        f"in the air, Hold, at {TAKEOFF_ALT_M} m and at rest after takeoff",
    )

    for f in flights:
        # MAVSDK's own pattern: one setpoint, then start() at once
        # (docs/px4-facts.md §6, §13.10).
        f.offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        f.offboard.start()
    wait_all(flights, lambda f: f.mode() == FlightMode.OFFBOARD and f.offboard.is_active(), 2.0, "OFFBOARD")
    wait_truth_settled(flights)
    hover_telemetry = {f.sysid: f.ned_m() for f in flights}
    hover_truth = {f.sysid: truth_at_rest(f) for f in flights}

    leg_start = time.monotonic()
    for f in flights:
        f.offboard.set_velocity_ned(VelocityNedYaw(*f.leg_ned_m_s, 0.0))

    def leg_over() -> bool:
        for f in flights:
            # MAVSDK stops streaming if the heartbeat does not show OFFBOARD
            # (docs/px4-facts.md §4).
            assert f.mode() == FlightMode.OFFBOARD and f.offboard.is_active(), f"left offboard mid-leg: {f}"
        return time.monotonic() - leg_start >= LEG_DURATION_S

    wait_until(leg_over, LEG_DURATION_S + 1.0, "the velocity leg to end")
    for f in flights:
        f.offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
    leg_s = time.monotonic() - leg_start
    wait_all(flights, lambda f: f.speed_m_s() < 0.02, 3.0, "at rest after the leg (telemetry)")
    wait_truth_settled(flights)

    for f in flights:
        moved = displacement(hover_telemetry[f.sysid], f.ned_m())
        moved_truth = displacement(hover_truth[f.sysid], truth_at_rest(f))
        # Single integrator with equal accel/decel limits: distance = speed x commanded time.
        expected = tuple(v * leg_s for v in f.leg_ned_m_s)
        tol = 0.1 * LEG_SPEED_M_S * leg_s + 0.15
        for axis, name in enumerate(("north", "east", "down")):
            assert abs(moved[axis] - expected[axis]) <= tol, (
                f"sysid {f.sysid}: telemetry moved {moved} over a {leg_s:.2f} s leg at {f.leg_ned_m_s} m/s; "
                f"expected {expected} +- {tol:.2f} m on {name}"
            )
            assert (
                abs(moved_truth[axis] - moved[axis]) <= 0.05
            ), f"sysid {f.sysid}: truth displacement {moved_truth} disagrees with telemetry {moved} on {name}"
        # Takeoff and landing are vertical, so the horizontal peak belongs to the leg.
        records = truth_for(read_truth(f.mock.truth_path), f.sysid)
        peak = max(math.hypot(float(r["v_north"]), float(r["v_east"])) for r in records)
        print(
            f"sysid {f.sysid}: leg {leg_s:.2f} s, telemetry moved {tuple(round(x, 3) for x in moved)}, "
            f"truth moved {tuple(round(x, 3) for x in moved_truth)}, truth peak {peak:.3f} m/s"
        )
        assert (
            0.9 * LEG_SPEED_M_S <= peak <= 1.1 * LEG_SPEED_M_S
        ), f"sysid {f.sysid}: truth peak horizontal speed {peak:.3f} m/s for a {LEG_SPEED_M_S} m/s command"

    for f in flights:
        f.offboard.stop()
    wait_all(flights, lambda f: f.mode() == FlightMode.HOLD, 2.0, "Hold after offboard.stop()")

    for f in flights:
        f.action.land()
    on_ground_at: dict[int, float] = {}

    def on_ground(f: Flight) -> bool:
        if f.sysid not in on_ground_at and not f.telemetry.in_air():
            on_ground_at[f.sysid] = time.monotonic()
        return f.sysid in on_ground_at

    # 1 m at MPC_LAND_SPEED 0.7 m/s plus landed detection and 1 Hz EXTENDED_SYS_STATE.
    wait_all(flights, on_ground, 8.0, "landed (in_air false)")
    disarmed_at: dict[int, float] = {}

    def disarmed(f: Flight) -> bool:
        if f.sysid not in disarmed_at and not f.telemetry.armed():
            disarmed_at[f.sysid] = time.monotonic()
        return f.sysid in disarmed_at

    wait_all(
        flights, disarmed, COM_DISARM_LAND_S + 2 * TELEMETRY_LATENCY_S + 0.5, "auto-disarm after landing"
    )
    for f in flights:
        delay = disarmed_at[f.sysid] - on_ground_at[f.sysid]
        print(f"sysid {f.sysid}: auto-disarm seen {delay:.2f} s after the landing was seen")
        assert COM_DISARM_LAND_S - TELEMETRY_LATENCY_S <= delay <= COM_DISARM_LAND_S + TELEMETRY_LATENCY_S, (
            f"sysid {f.sysid}: disarmed {delay:.2f} s after MAVSDK saw the landing; PX4 waits COM_DISARM_LAND "
            f"= {COM_DISARM_LAND_S} s (+- {TELEMETRY_LATENCY_S} s of 1 Hz telemetry)"
        )
        assert LandedState(f.telemetry.landed_state()) == LandedState.ON_GROUND, str(f)
    # After an auto-disarm PX4 reports the last user mode that allows arming: Hold here.
    wait_all(flights, lambda f: f.mode() == FlightMode.HOLD, 2.0, "Hold after auto-disarm")

    wait_truth_settled(flights)
    for f in flights:
        records = truth_for(read_truth(f.mock.truth_path), f.sysid)
        last, first = records[-1], records[0]
        missing = TRUTH_FIELDS - set(first)
        assert not missing, f"truth records lack {sorted(missing)}: {first}"
        times = [float(r["t"]) for r in records]
        assert all(b > a for a, b in zip(times, times[1:])), f"sysid {f.sysid}: truth t not increasing"
        rate_hz = (len(times) - 1) / (times[-1] - times[0])
        assert (
            9.5 <= rate_hz <= 10.5
        ), f"sysid {f.sysid}: truth written at {rate_hz:.2f} Hz, contract says 10 Hz"
        assert not last["armed"] and last["landed"], f"truth at the end: {last}"
        assert (
            abs(float(last["down"]) - float(first["down"])) < 0.05
        ), f"sysid {f.sysid}: truth down {last['down']} after landing, started at {first['down']}"


def assert_clean_exit(mock: MockProcess) -> None:
    """SIGINT must end the mock promptly, without a traceback and not by the signal itself."""
    rc = mock.stop(timeout_s=5.0)
    assert rc is not None, f"mock did not exit within 5 s of SIGINT\n{mock.describe()}"
    assert rc in (0, 130), f"mock exited with {rc} after SIGINT\n{mock.describe()}"
    assert "Traceback" not in mock.stderr_text(), mock.describe()


@pytest.mark.e2e
def test_mavsdk_flies_one_vehicle_through_takeoff_offboard_leg_and_auto_disarm(
    mock_factory, gcs: Mavsdk
) -> None:
    home = (-35.363261, 149.165230, 584.0)  # southern/eastern hemisphere: signs must survive
    mock = mock_factory(count=1, first_sysid=7, extra_args=("--home", ",".join(map(str, home))))
    assert gcs.add_any_connection(f"udpin://127.0.0.1:{mock.onboard_port}") == 0
    systems = wait_for_systems(gcs, mock, {7}, timeout_s=10.0)
    # INT32 parameters travel byte-wise in the float field (docs/px4-facts.md §7); MAVSDK
    # decodes them so.
    param = Param(systems[7])
    assert param.get_param_int("MAV_SYS_ID") == 7
    param.set_param_int("COM_OBL_RC_ACT", 0)  # the default; MAVSDK checks the exact echo
    assert param.get_param_int("COM_OBL_RC_ACT") == 0
    flight = Flight(7, systems[7], (LEG_SPEED_M_S, 0.0, 0.0), mock)
    flight.action.set_takeoff_altitude(TAKEOFF_ALT_M)  # PARAM_SET MIS_TAKEOFF_ALT, echo compared
    wait_all([flight], lambda f: math.isfinite(f.telemetry.home().latitude_deg), 5.0, "HOME_POSITION")
    got = flight.telemetry.home()
    assert (got.latitude_deg, got.longitude_deg) == (
        pytest.approx(home[0], abs=1e-7),
        pytest.approx(home[1], abs=1e-7),
    )
    assert got.absolute_altitude_m == pytest.approx(
        home[2], abs=0.01
    ), f"home altitude {got.absolute_altitude_m}"
    fly_mission([flight])
    assert_clean_exit(mock)


@pytest.mark.e2e
def test_mavsdk_flies_two_vehicles_of_one_process_on_independent_legs(mock_factory, gcs: Mavsdk) -> None:
    # Vehicle 0 over udpin (it sends first), vehicle 1 over udpout (it must answer MAVSDK's
    # ephemeral port).
    mock = mock_factory(count=2, first_sysid=11, extra_args=("--spawn", "0,0", "0,4"))
    assert gcs.add_any_connection(f"udpin://127.0.0.1:{mock.onboard_port}") == 0
    assert gcs.add_any_connection(f"udpout://127.0.0.1:{mock.bind_port + 1}") == 0
    systems = wait_for_systems(gcs, mock, {11, 12}, timeout_s=10.0)
    north = Flight(11, systems[11], (LEG_SPEED_M_S, 0.0, 0.0), mock)
    east = Flight(12, systems[12], (0.0, LEG_SPEED_M_S, 0.0), mock)

    # --spawn 0,0 0,4: the second vehicle stands 4 m east of the first (global position).
    # The Telemetry plugin only caches what arrives after it was created: wait for a position.
    wait_all(
        [north, east],
        lambda f: f.telemetry.health_all_ok() and math.isfinite(f.telemetry.position().latitude_deg),
        10.0,
        "health_all_ok and a global position",
    )
    p0, p1 = north.telemetry.position(), east.telemetry.position()
    lat_m = (p1.latitude_deg - p0.latitude_deg) * 111_320.0
    lon_m = (p1.longitude_deg - p0.longitude_deg) * 111_320.0 * math.cos(math.radians(p0.latitude_deg))
    assert (
        abs(lat_m) < 0.3 and abs(lon_m - 4.0) < 0.3
    ), f"spawn offset seen as {lat_m:.2f} m N, {lon_m:.2f} m E"

    fly_mission([north, east])
    assert_clean_exit(mock)


@pytest.mark.e2e
def test_mavsdk_flies_two_vehicles_sharing_one_connection_without_crosstalk(
    mock_factory, gcs: Mavsdk
) -> None:
    # Two processes, one vehicle each, both sending to the same MAVSDK udpin port: one
    # connection sees two systems, and MAVSDK sends every command and setpoint to both
    # remotes (docs/px4-facts.md §1). Each vehicle must act only on what is addressed to its
    # sysid.
    first = mock_factory(count=1, first_sysid=31)
    second = mock_factory(count=1, first_sysid=32, onboard_port=first.onboard_port)
    assert gcs.add_any_connection(f"udpin://127.0.0.1:{first.onboard_port}") == 0
    systems = wait_for_systems(gcs, first, {31, 32}, timeout_s=10.0)
    assert second.alive(), second.describe()
    fly_mission(
        [
            Flight(31, systems[31], (LEG_SPEED_M_S, 0.0, 0.0), first),
            Flight(32, systems[32], (0.0, LEG_SPEED_M_S, 0.0), second),
        ]
    )
    assert_clean_exit(first)
    assert_clean_exit(second)
