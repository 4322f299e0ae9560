"""The mock vehicle survives 100 000 hostile frames and then flies normally.

Black box, over loopback UDP, against ``python -m mock_vehicle --count 2``. A fuzzer throws
random and mutated traffic at vehicle 0's port: random bytes, valid MAVLink 2 frames (from
pymavlink's codec) with bytes flipped, truncated, or with a bad CRC, unknown message ids,
MAVLink 1 and signed frames, valid messages whose fields are NaN/inf, commands and setpoints
addressed to other systems or components, and setpoints in frames PX4 does not support.

Then it checks what real PX4 would show (``docs/px4-facts.md`` §5, §6, §14):
the process is alive, HEARTBEAT still comes at 1 Hz and LOCAL_POSITION_NED at 30 Hz on both
vehicles, neither vehicle ever armed (nothing sent could legitimately arm them), and vehicle 0
flies a normal pymavlink mission (Hold, arm, takeoff, offboard velocity leg with junk
setpoints interleaved, land, auto-disarm). Finally SIGTERM must end the process cleanly.

The fuzzer is flow-controlled on the kernel's receive queue of the mock's socket
(``/proc/net/udp``) so that the frames are actually read by the mock instead of being dropped
by the kernel; the kernel's drop counter for that socket is reported.
"""

from __future__ import annotations

import math
import random
import signal
import socket
import subprocess
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from _fuzz_corpus import (
    ARMED_FLAG,
    GCS_COMPID,
    GCS_SYSID,
    HOLD_CUSTOM_MODE,
    INF,
    INT32_MAX,
    NAN,
    OFFBOARD_CUSTOM_MODE,
    VELOCITY_ONLY_MASK,
    FuzzCorpus,
    M,
    junk_setpoint,
)
from _helpers import MockProcess, start_mock, wait_until

FUZZ_FRAMES = 100_000
FUZZ_DEADLINE_S = 45.0
SEED = 20261213
FIRST_SYSID = 21
TAKEOFF_ALT_M = 1.0


# --------------------------------------------------------------------------- raw GCS client


@dataclass
class VehicleLink:
    """The test's end of one vehicle's onboard link: a socket where the vehicle sends."""

    sysid: int
    sock: socket.socket
    vehicle_addr: tuple[str, int]
    codec: M.MAVLink
    heartbeats: list[tuple[float, int, int, int]] = field(default_factory=list)  # t, base, custom, status
    lpn_times: list[float] = field(default_factory=list)
    lpn: object | None = None
    landed_state: int | None = None
    landed_states_seen: list[int] = field(default_factory=list)
    acks: list[object] = field(default_factory=list)
    bad_frames: int = 0
    foreign: int = 0
    ever_armed: bool = False
    setpoint: object | None = None
    junk_rng: random.Random | None = None
    next_hb_s: float = 0.0
    next_sp_s: float = 0.0

    def armed(self) -> bool:
        return bool(self.heartbeats) and bool(self.heartbeats[-1][1] & ARMED_FLAG)

    def heartbeat_modes(self) -> tuple[int, int, int] | None:
        """(base_mode, custom_mode, system_status) of the newest HEARTBEAT."""
        return self.heartbeats[-1][1:] if self.heartbeats else None

    def custom_mode(self) -> int | None:
        return self.heartbeats[-1][2] if self.heartbeats else None

    def ned_m(self) -> tuple[float, float, float]:
        assert self.lpn is not None, f"no LOCAL_POSITION_NED from sysid {self.sysid}"
        return (self.lpn.x, self.lpn.y, self.lpn.z)

    def speed_m_s(self) -> float:
        assert self.lpn is not None
        return math.sqrt(self.lpn.vx**2 + self.lpn.vy**2 + self.lpn.vz**2)

    def send(self, msg: object) -> None:
        self.sock.sendto(msg.pack(self.codec), self.vehicle_addr)  # type: ignore[attr-defined]

    def __str__(self) -> str:
        hb = self.heartbeats[-1] if self.heartbeats else None
        return f"sysid {self.sysid}: last heartbeat {hb}, landed_state {self.landed_state}, lpn {self.lpn}"


class RawGcs:
    """A minimal pymavlink ground station over raw sockets (the codec only, no mavutil)."""

    def __init__(self, mock: MockProcess) -> None:
        self.mock = mock
        self.links: list[VehicleLink] = []
        for k in range(mock.count):
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            sock.bind(("127.0.0.1", mock.onboard_port + k))
            sock.setblocking(False)
            codec = M.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
            codec.robust_parsing = True
            self.links.append(VehicleLink(mock.sysid(k), sock, ("127.0.0.1", mock.bind_port + k), codec))

    def close(self) -> None:
        for link in self.links:
            link.sock.close()

    def pump(self) -> None:
        """Drain every socket, then send what is due (1 Hz GCS heartbeat, 20 Hz setpoints)."""
        now = time.monotonic()
        for link in self.links:
            while True:
                try:
                    data = link.sock.recv(65535)
                except BlockingIOError:
                    break
                for msg in link.codec.parse_buffer(data) or ():
                    self.handle(link, msg, now)
            if now >= link.next_hb_s:
                link.next_hb_s = now + 1.0
                link.send(
                    M.MAVLink_heartbeat_message(
                        M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE, 3
                    )
                )
            if link.setpoint is not None and now >= link.next_sp_s:
                link.next_sp_s = now + 0.05
                link.send(link.setpoint)
                if link.junk_rng is not None:
                    link.send(junk_setpoint(link.junk_rng, (link.sysid, 1)))

    @staticmethod
    def handle(link: VehicleLink, msg: object, now: float) -> None:
        mtype = msg.get_type()  # type: ignore[attr-defined]
        if mtype == "BAD_DATA":
            link.bad_frames += 1
            return
        if (msg.get_srcSystem(), msg.get_srcComponent()) != (link.sysid, 1):  # type: ignore[attr-defined]
            link.foreign += 1
            return
        if mtype == "HEARTBEAT":
            hb = (now, msg.base_mode, msg.custom_mode, msg.system_status)  # type: ignore[attr-defined]
            link.heartbeats.append(hb)
            if msg.base_mode & ARMED_FLAG:  # type: ignore[attr-defined]
                link.ever_armed = True
        elif mtype == "LOCAL_POSITION_NED":
            link.lpn = msg
            link.lpn_times.append(now)
        elif mtype == "EXTENDED_SYS_STATE":
            link.landed_state = msg.landed_state  # type: ignore[attr-defined]
            if not link.landed_states_seen or link.landed_states_seen[-1] != link.landed_state:
                link.landed_states_seen.append(link.landed_state)
        elif mtype == "COMMAND_ACK":
            link.acks.append(msg)

    def wait(self, predicate: Callable[[], object], timeout_s: float, what: str) -> object:
        def check() -> object:
            assert self.mock.alive(), f"mock exited while waiting for {what}\n{self.mock.describe()}"
            return predicate()

        try:
            return wait_until(check, timeout_s, what, poll_s=0.005, pump=self.pump)
        except AssertionError as exc:
            raise AssertionError(f"{exc}; {'; '.join(str(l) for l in self.links)}") from None

    def acks_for(self, link: VehicleLink, msg: object, command: int, wait_s: float) -> list[int]:
        """Send ``msg`` once; the results of the COMMAND_ACKs(command) that came within ``wait_s``.

        Returns as soon as one ACK is in (PX4 answers within 1-15 ms, docs/px4-facts.md §14);
        waits the full ``wait_s`` only to establish that there is no answer.
        """
        first = len(link.acks)
        link.send(msg)
        end = time.monotonic() + wait_s

        def answered_or_over() -> bool:
            return time.monotonic() >= end or any(a.command == command for a in link.acks[first:])

        self.wait(answered_or_over, wait_s + 1.0, f"answers to command {command}")
        return [int(a.result) for a in link.acks[first:] if a.command == command]

    def command(self, link: VehicleLink, command: int, *params: float) -> int:
        """COMMAND_LONG with MAVSDK's retry pattern (0.5 s x 4 sends); returns the ACK result."""
        p = list(params) + [NAN] * (7 - len(params))
        for attempt in range(4):
            first = len(link.acks)
            link.send(M.MAVLink_command_long_message(link.sysid, 1, command, 0, *p))
            try:
                ack = self.wait(
                    lambda: next((a for a in link.acks[first:] if a.command == command), None),
                    0.5,
                    f"ACK of {command}",
                )
            except AssertionError:
                continue
            assert (ack.target_system, ack.target_component) in (
                (GCS_SYSID, GCS_COMPID),
                (0, 0),
            ), f"COMMAND_ACK of {command} addressed to {ack.target_system}/{ack.target_component}, not to the sender"
            return int(ack.result)
        raise AssertionError(
            f"no COMMAND_ACK for command {command} {p} from sysid {link.sysid} after 4 sends"
        )


def udp_socket_stats(port: int) -> tuple[int, int] | None:
    """(rx_queue bytes, drops) of the loopback UDP socket bound to ``port``, from /proc/net/udp."""
    wanted = f"0100007F:{port:04X}"
    with open("/proc/net/udp") as f:
        next(f)
        for line in f:
            cols = line.split()
            if cols[1] == wanted:
                return int(cols[4].split(":")[1], 16), int(cols[-1])
    return None


# --------------------------------------------------------------------------- the test


@pytest.fixture
def mock(tmp_path: Path) -> Iterator[MockProcess]:
    proc = start_mock(
        tmp_path,
        count=2,
        first_sysid=FIRST_SYSID,
        params={"MIS_TAKEOFF_ALT": TAKEOFF_ALT_M},
        truth=False,
        # Per-frame INFO lines (one per refused command) would only slow the mock down.
        log_level="WARNING",
        # The flight after the fuzz checks the leg to +-0.1 m/s x leg: exact tracking only.
        extra_args=("--kinematics", "ideal"),
    )
    try:
        yield proc
    finally:
        proc.stop()


@pytest.fixture
def gcs(mock: MockProcess) -> Iterator[RawGcs]:
    client = RawGcs(mock)
    try:
        yield client
    finally:
        client.close()


def fuzz(mock: MockProcess, gcs: RawGcs) -> dict[str, object]:
    """Throw FUZZ_FRAMES datagrams at vehicle 0, flow-controlled on its socket's rx queue."""
    corpus = FuzzCorpus(own=mock.sysid(0), seed=SEED)
    target = ("127.0.0.1", mock.bind_port)
    stats0 = udp_socket_stats(mock.bind_port)
    assert stats0 is not None, f"no UDP socket bound to 127.0.0.1:{mock.bind_port}\n{mock.describe()}"
    sent = 0
    send_errors = 0
    last_progress = time.monotonic()
    start = time.monotonic()
    max_hb_gap = {link.sysid: 0.0 for link in gcs.links}
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        # The mock answers whoever sends to it; its replies to the fuzzer are not read.
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        while sent < FUZZ_FRAMES:
            for _ in range(50):
                try:
                    sock.sendto(corpus.next(), target)
                except OSError:
                    send_errors += 1
                sent += 1
            gcs.pump()
            now = time.monotonic()
            for link in gcs.links:
                if link.heartbeats:
                    max_hb_gap[link.sysid] = max(max_hb_gap[link.sysid], now - link.heartbeats[-1][0])
            assert mock.alive(), f"mock died after {sent} fuzz frames\n{mock.describe()}"
            assert (
                now - start < FUZZ_DEADLINE_S
            ), f"fuzzing took over {FUZZ_DEADLINE_S} s ({sent} frames sent)"
            # Flow control: let the mock drain its socket so the kernel does not drop frames.
            while True:
                queued, _ = udp_socket_stats(mock.bind_port) or (0, 0)
                if queued < 48 * 1024:
                    last_progress = time.monotonic()
                    break
                assert (
                    time.monotonic() - last_progress < 5.0
                ), f"mock stopped reading its socket ({queued} bytes queued) after {sent} frames\n{mock.describe()}"
                gcs.pump()
                time.sleep(0.0005)
    gcs.wait(
        lambda: (udp_socket_stats(mock.bind_port) or (0, 0))[0] == 0, 10.0, "the mock to drain its socket"
    )
    stats1 = udp_socket_stats(mock.bind_port) or (0, 0)
    return {
        "frames": sent,
        "send_errors": send_errors,
        "seconds": round(time.monotonic() - start, 2),
        "kernel_drops": stats1[1] - stats0[1],
        "max_heartbeat_gap_s": {k: round(v, 2) for k, v in max_hb_gap.items()},
        "by_kind": corpus.counts,
    }


def check_streams(gcs: RawGcs, window_s: float = 3.0) -> dict[int, tuple[float, float]]:
    """HEARTBEAT ~1 Hz and LOCAL_POSITION_NED ~30 Hz on every link over ``window_s``."""
    start = time.monotonic()
    hb0 = {l.sysid: len(l.heartbeats) for l in gcs.links}
    # Measure from heartbeat to heartbeat, so the 1 Hz figure is not quantised by the window.
    gcs.wait(
        lambda: all(len(l.heartbeats) > hb0[l.sysid] for l in gcs.links),
        2.5,
        "a heartbeat from every vehicle",
    )
    gcs.wait(lambda: time.monotonic() - start >= window_s, window_s + 1.0, "the measuring window")
    rates: dict[int, tuple[float, float]] = {}
    for l in gcs.links:
        hb_times = [h[0] for h in l.heartbeats[hb0[l.sysid] :]]
        assert len(hb_times) >= 2, f"sysid {l.sysid}: {len(hb_times)} heartbeats in {window_s} s"
        hb_hz = (len(hb_times) - 1) / (hb_times[-1] - hb_times[0])
        lpn = [t for t in l.lpn_times if t >= start]
        lpn_hz = len(lpn) / (time.monotonic() - start)
        rates[l.sysid] = (hb_hz, lpn_hz)
        assert 0.9 <= hb_hz <= 1.1, f"sysid {l.sysid}: HEARTBEAT at {hb_hz:.2f} Hz, PX4 sends 1 Hz"
        assert (
            27.0 <= lpn_hz <= 33.0
        ), f"sysid {l.sysid}: LOCAL_POSITION_NED at {lpn_hz:.1f} Hz, PX4 onboard 30 Hz"
    return rates


def fly(gcs: RawGcs, link: VehicleLink) -> dict[str, float]:
    """Hold, arm, takeoff, offboard 1 m/s north for 3 s (junk setpoints interleaved), land."""
    accepted = M.MAV_RESULT_ACCEPTED
    # Whatever mode the fuzz left it in: a mode change while disarmed is always accepted.
    assert gcs.command(link, M.MAV_CMD_DO_SET_MODE, 1.0, 4.0, 3.0) == accepted
    gcs.wait(lambda: link.custom_mode() == HOLD_CUSTOM_MODE, 2.0, "Hold")
    assert not link.armed()
    # HEARTBEAT fields as real PX4 sends them (docs/px4-facts.md §14): Hold disarmed =
    # base_mode 29, STANDBY.
    assert link.heartbeat_modes() == (29, HOLD_CUSTOM_MODE, M.MAV_STATE_STANDBY), link.heartbeat_modes()
    ground = link.ned_m()

    assert gcs.command(link, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == accepted
    gcs.wait(link.armed, 2.0, "armed")
    assert link.heartbeat_modes() == (157, HOLD_CUSTOM_MODE, M.MAV_STATE_ACTIVE), link.heartbeat_modes()
    takeoff_from = len(link.landed_states_seen) - 1
    assert gcs.command(link, M.MAV_CMD_NAV_TAKEOFF) == accepted
    gcs.wait(
        lambda: link.custom_mode() == HOLD_CUSTOM_MODE
        and link.landed_state == M.MAV_LANDED_STATE_IN_AIR
        and abs(link.ned_m()[2] - (ground[2] - TAKEOFF_ALT_M)) < 0.15
        and link.speed_m_s() < 0.1,
        8.0,
        f"takeoff to {TAKEOFF_ALT_M} m done (Hold, in air, at rest)",
    )

    def velocity(vn: float, ve: float, vd: float) -> object:
        return M.MAVLink_set_position_target_local_ned_message(
            0, link.sysid, 1, M.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY_MASK, 0, 0, 0, vn, ve, vd, 0, 0, 0, 0, 0
        )

    link.setpoint = velocity(0.0, 0.0, 0.0)
    gcs.pump()
    assert gcs.command(link, M.MAV_CMD_DO_SET_MODE, 1.0 + ARMED_FLAG, 6.0, 0.0) == accepted
    gcs.wait(lambda: link.custom_mode() == OFFBOARD_CUSTOM_MODE, 2.0, "OFFBOARD")
    # OFFBOARD with a setpoint stream, armed: CUSTOM | STABILIZE | ARMED = 145
    # (docs/px4-facts.md §14).
    assert link.heartbeat_modes() == (145, OFFBOARD_CUSTOM_MODE, M.MAV_STATE_ACTIVE), link.heartbeat_modes()
    hover = link.ned_m()

    link.setpoint, link.next_sp_s = velocity(1.0, 0.0, 0.0), 0.0
    link.junk_rng = random.Random(SEED + 1)
    leg_start = time.monotonic()

    def leg_over() -> bool:
        assert link.custom_mode() == OFFBOARD_CUSTOM_MODE, f"left OFFBOARD mid-leg: {link}"
        return time.monotonic() - leg_start >= 3.0

    gcs.wait(leg_over, 4.0, "the velocity leg to end")
    link.setpoint, link.next_sp_s = velocity(0.0, 0.0, 0.0), 0.0
    gcs.pump()
    leg_s = time.monotonic() - leg_start
    link.junk_rng = None
    gcs.wait(lambda: link.speed_m_s() < 0.02, 3.0, "at rest after the leg")
    moved = tuple(b - a for a, b in zip(hover, link.ned_m()))
    tol = 0.1 * leg_s + 0.15
    assert abs(moved[0] - leg_s) <= tol and abs(moved[1]) <= 0.15 and abs(moved[2]) <= 0.15, (
        f"moved {moved} m in a {leg_s:.2f} s leg at 1 m/s north with junk setpoints (east 3 m/s in "
        f"unsupported frames / FORCE / nothing-usable masks, which PX4 drops) interleaved; expected "
        f"({leg_s:.2f}, 0, 0) +- ({tol:.2f}, 0.15, 0.15)"
    )

    assert gcs.command(link, M.MAV_CMD_DO_SET_MODE, 1.0 + ARMED_FLAG, 4.0, 3.0) == accepted
    link.setpoint = None
    gcs.wait(lambda: link.custom_mode() == HOLD_CUSTOM_MODE, 2.0, "Hold after offboard")
    assert gcs.command(link, M.MAV_CMD_NAV_LAND) == accepted
    landing_from = len(link.landed_states_seen) - 1
    gcs.wait(lambda: link.landed_state == M.MAV_LANDED_STATE_ON_GROUND, 8.0, "landed")
    # EXTENDED_SYS_STATE: TAKEOFF(3) while the takeoff runs, LANDING(4) while landing
    # (docs/px4-facts.md §3.1).
    seen = link.landed_states_seen
    assert seen[takeoff_from:][:3] == [
        M.MAV_LANDED_STATE_ON_GROUND,
        M.MAV_LANDED_STATE_TAKEOFF,
        M.MAV_LANDED_STATE_IN_AIR,
    ], seen
    assert seen[landing_from:] == [
        M.MAV_LANDED_STATE_IN_AIR,
        M.MAV_LANDED_STATE_LANDING,
        M.MAV_LANDED_STATE_ON_GROUND,
    ], seen
    landed_at = time.monotonic()
    gcs.wait(lambda: not link.armed(), 3.5, "auto-disarm after landing (COM_DISARM_LAND 2 s)")
    return {"leg_s": leg_s, "moved_north_m": moved[0], "disarm_after_landing_s": time.monotonic() - landed_at}


@pytest.mark.e2e
def test_vehicle_survives_100k_hostile_frames_then_flies_normally(mock: MockProcess, gcs: RawGcs) -> None:
    gcs.wait(
        lambda: all(l.heartbeats and l.lpn is not None for l in gcs.links),
        10.0,
        "heartbeats and LOCAL_POSITION_NED from both vehicles",
    )
    report = fuzz(mock, gcs)
    print(f"fuzz report: {report}")
    assert mock.alive(), mock.describe()
    for link in gcs.links:
        gap = report["max_heartbeat_gap_s"][link.sysid]  # type: ignore[index]
        # MAVSDK drops a system after 3 s without HEARTBEAT (docs/px4-facts.md §2).
        assert gap < 3.0, f"sysid {link.sysid}: {gap} s without HEARTBEAT during the fuzz"
        assert (
            not link.ever_armed
        ), f"sysid {link.sysid} armed during the fuzz, though nothing valid asked it to"

    rates = check_streams(gcs)
    print(f"stream rates after fuzz (Hz, HEARTBEAT / LOCAL_POSITION_NED): {rates}")
    flight = fly(gcs, gcs.links[0])
    print(f"flight after fuzz: {flight}")
    for link in gcs.links:
        assert (
            link.bad_frames == 0
        ), f"sysid {link.sysid}: {link.bad_frames} frames from the mock failed to parse"
    assert not gcs.links[1].ever_armed, "the sibling vehicle armed though only vehicle 0 was flown"

    # SIGTERM (a supervisor's stop) must end it cleanly too.
    mock.stopped = True
    mock.proc.send_signal(signal.SIGTERM)
    try:
        rc = mock.proc.wait(timeout=5.0)
    except subprocess.TimeoutExpired:
        mock.stopped = False  # let the fixture kill it
        raise AssertionError(f"mock did not exit within 5 s of SIGTERM\n{mock.describe()}") from None
    assert rc in (0, 128 + signal.SIGTERM), f"mock exited with {rc} after SIGTERM\n{mock.describe()}"
    assert "Traceback" not in mock.stderr_text(), mock.describe()


def command_long(sysid: int, command: int, *params: float) -> object:
    p = list(params) + [NAN] * (7 - len(params))
    return M.MAVLink_command_long_message(sysid, 1, command, 0, *p)


def command_int(sysid: int, command: int, x: int, y: int, z: float, *params: float) -> object:
    p = list(params) + [NAN] * (4 - len(params))
    return M.MAVLink_command_int_message(sysid, 1, M.MAV_FRAME_GLOBAL, command, 0, 0, *p, x, y, z)


@pytest.mark.e2e
def test_hostile_commands_get_px4s_answers_and_never_crash(mock: MockProcess, gcs: RawGcs) -> None:
    """Hand-picked hostile commands, each answered as PX4 v1.16 answers it.

    The answers are docs/px4-facts.md §5, §14.

    ``None`` means "no COMMAND_ACK at all". Every row is tried, mismatches are collected, and
    after each row the process must still be alive and heartbeating.
    """
    gcs.wait(lambda: all(l.heartbeats for l in gcs.links), 10.0, "heartbeats from both vehicles")
    link = gcs.links[0]
    own, other = link.sysid, gcs.links[1].sysid
    accepted, denied, unsupported, failed = (
        M.MAV_RESULT_ACCEPTED,
        M.MAV_RESULT_DENIED,
        M.MAV_RESULT_UNSUPPORTED,
        M.MAV_RESULT_FAILED,
    )
    home_cmd = M.MAV_CMD_DO_SET_HOME
    rows: list[tuple[str, object, int, int | None | tuple[int, ...]]] = [
        (
            "DO_SET_HOME with NaN lat/lon/alt",
            command_long(own, home_cmd, 0.0, NAN, NAN, NAN, NAN, NAN, NAN),
            home_cmd,
            denied,
        ),
        (
            "DO_SET_HOME with inf lat",
            command_long(own, home_cmd, 0.0, NAN, NAN, NAN, INF, 8.5, 500.0),
            home_cmd,
            denied,
        ),
        (
            "COMMAND_INT DO_SET_HOME, x=y=INT32_MAX (NaN)",
            command_int(own, home_cmd, INT32_MAX, INT32_MAX, 500.0, 0.0),
            home_cmd,
            denied,
        ),
        (
            "COMMAND_INT with x=y=0x7ff80000 (NaN bits sent as int)",
            command_int(own, home_cmd, 0x7FF80000, 0x7FF80000, 500.0, 0.0),
            home_cmd,
            denied,
        ),
        # Finite but absurd altitudes: any answer will do, as long as the process survives.
        (
            "DO_SET_HOME at 1e38 m AMSL",
            command_long(own, home_cmd, 0.0, NAN, NAN, NAN, 47.39, 8.54, 1e38),
            home_cmd,
            (accepted, denied),
        ),
        (
            "COMMAND_INT DO_SET_HOME at 1e7 m AMSL",
            command_int(own, home_cmd, 473977420, 85455940, 1e7, 0.0),
            home_cmd,
            (accepted, denied),
        ),
        (
            "ARM with p1 = NaN",
            command_long(own, M.MAV_CMD_COMPONENT_ARM_DISARM, NAN),
            M.MAV_CMD_COMPONENT_ARM_DISARM,
            None,
        ),
        (
            "ARM with p1 = inf",
            command_long(own, M.MAV_CMD_COMPONENT_ARM_DISARM, INF),
            M.MAV_CMD_COMPONENT_ARM_DISARM,
            None,
        ),
        (
            "ARM addressed to the sibling's sysid",
            command_long(other, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0),
            M.MAV_CMD_COMPONENT_ARM_DISARM,
            None,
        ),
        (
            "ARM addressed to component 2",
            M.MAVLink_command_long_message(own, 2, 400, 0, 1.0, NAN, NAN, NAN, NAN, NAN, NAN),
            400,
            None,
        ),
        ("unknown command 31999", command_long(own, 31999), 31999, unsupported),
        (
            "REQUEST_MESSAGE of unknown id 9999",
            command_long(own, M.MAV_CMD_REQUEST_MESSAGE, 9999.0),
            M.MAV_CMD_REQUEST_MESSAGE,
            denied,
        ),
        (
            "REQUEST_MESSAGE of id NaN",
            command_long(own, M.MAV_CMD_REQUEST_MESSAGE, NAN),
            M.MAV_CMD_REQUEST_MESSAGE,
            (denied, failed),
        ),
        (
            "SET_MESSAGE_INTERVAL of HEARTBEAT",
            command_long(own, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0.0, 100000.0),
            M.MAV_CMD_SET_MESSAGE_INTERVAL,
            failed,
        ),
        (
            "SET_MESSAGE_INTERVAL of id inf",
            command_long(own, M.MAV_CMD_SET_MESSAGE_INTERVAL, INF, 100000.0),
            M.MAV_CMD_SET_MESSAGE_INTERVAL,
            failed,
        ),
        (
            "SET_MESSAGE_INTERVAL of id NaN",
            command_long(own, M.MAV_CMD_SET_MESSAGE_INTERVAL, NAN, 100000.0),
            M.MAV_CMD_SET_MESSAGE_INTERVAL,
            failed,
        ),
        (
            "DO_FLIGHTTERMINATION while disarmed",
            command_long(own, M.MAV_CMD_DO_FLIGHTTERMINATION, 1.0),
            M.MAV_CMD_DO_FLIGHTTERMINATION,
            denied,
        ),
    ]
    mismatches = []
    for name, msg, command, expected in rows:
        results = gcs.acks_for(link, msg, command, wait_s=0.6)
        assert mock.alive(), f"mock died on: {name}\n{mock.describe()}"
        got = results[0] if results else None
        ok = got in expected if isinstance(expected, tuple) else got == expected
        if not ok:
            mismatches.append(f"{name}: expected {expected}, got {results or 'no ACK'}")
    hb_before = len(link.heartbeats)
    gcs.wait(
        lambda: len(link.heartbeats) >= hb_before + 2, 3.0, "two more heartbeats after the hostile commands"
    )
    assert not link.ever_armed and not gcs.links[1].ever_armed, "a hostile command armed a vehicle"
    assert not mismatches, "answers that differ from PX4's:\n  " + "\n  ".join(mismatches)
