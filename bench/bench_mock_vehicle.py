"""How many vehicles one mock-vehicle process can host at PX4's stream rates.

Run by hand; prints figures and asserts nothing::

    python bench/bench_mock_vehicle.py --counts 10 50 100 150 200 --window 10

For each N it starts ``python -m mock_vehicle --count N --no-gcs`` on free loopback ports,
listens on all N onboard ports (as N PX4 SITL API clients would), sends each vehicle a 1 Hz
GCS HEARTBEAT so it is a real client, waits for every vehicle to speak, warms up, and then
over ``--window`` seconds measures:

* each vehicle's HEARTBEAT and LOCAL_POSITION_NED rates (min / median over vehicles) against
  PX4's nominal 1 Hz and 30 Hz (onboard link), and whether every vehicle is within
  ``--tolerance`` (10 %) of both;
* the mock's CPU time (utime + stime of every process in its session, from /proc/PID/stat)
  as a percentage of one core, in total and per vehicle;
* with ``--fly``, the same while every vehicle flies: the receiver streams a 20 Hz offboard
  velocity setpoint to each (as a swarm agent would), switches it to OFFBOARD and arms it, so
  the vehicles climb and move north during the window (the number still armed is reported);
* with ``--kinematics K``, the same for the mock's kinematics K (default: the mock's own, px4);
* the receiver's own CPU (it shares the machine's cores with the mock) and any datagrams the
  kernel dropped on the receiver's sockets (a receiver that falls behind would make the mock
  look slow).

The receiver is kept cheap on purpose: raw sockets, epoll, ``recv_into`` a fixed buffer, and
only the MAVLink 2 header bytes are looked at (magic, length, flags, sysid, msg id); nothing
is decoded.
"""

from __future__ import annotations

import argparse
import os
import select
import shlex
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink2

__all__ = ["main"]

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

from ports import free_udp_port_block  # noqa: E402  (shared with the tests)

from swarmlink.transport.mavlink_frames import frame_at  # noqa: E402

MSG_HEARTBEAT = 0
MSG_LOCAL_POSITION_NED = 32
NOMINAL_HEARTBEAT_HZ = 1.0
NOMINAL_LPN_HZ = 30.0
CLK_TCK = os.sysconf("SC_CLK_TCK")


def session_cpu_s(sid: int) -> float:
    """utime + stime (s) of every live process whose session id is ``sid``."""
    total = 0
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                stat = f.read()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2 :].split()
        # After "pid (comm) ": state ppid pgrp session ... utime(14th overall) stime(15th)
        if int(fields[3]) == sid:
            total += int(fields[11]) + int(fields[12])
    return total / CLK_TCK


def machine_busy_fraction(before: list[int], after: list[int]) -> float:
    """Busy share of all cores between two /proc/stat 'cpu' samples."""
    delta = [b - a for a, b in zip(before, after)]
    idle = delta[3] + delta[4]
    total = sum(delta[:8])
    return 1.0 - idle / total if total else 0.0


def read_proc_stat_cpu() -> list[int]:
    with open("/proc/stat") as f:
        return [int(x) for x in f.readline().split()[1:]]


def udp_drops(ports: range) -> int:
    wanted = {f"0100007F:{p:04X}" for p in ports}
    drops = 0
    with open("/proc/net/udp") as f:
        next(f)
        for line in f:
            cols = line.split()
            if cols[1] in wanted:
                drops += int(cols[-1])
    return drops


@dataclass
class VehicleCounts:
    hb_first: float = 0.0
    hb_last: float = 0.0
    hb_n: int = 0
    armed: bool = False
    lpn_n: int = 0
    datagrams: int = 0
    frames: int = 0
    wrong_sysid: int = 0


@dataclass
class Result:
    count: int
    hb_hz: list[float]
    lpn_hz: list[float]
    mock_cpu_pct: float
    receiver_cpu_pct: float
    machine_busy_pct: float
    frames_per_vehicle_s: float
    receiver_drops: int
    wrong_sysid: int
    startup_s: float
    silent: int
    armed: int
    notes: list[str] = field(default_factory=list)

    def holds(self, tol: float) -> bool:
        return (
            self.silent == 0
            and all(abs(r - NOMINAL_HEARTBEAT_HZ) <= tol * NOMINAL_HEARTBEAT_HZ for r in self.hb_hz)
            and all(abs(r - NOMINAL_LPN_HZ) <= tol * NOMINAL_LPN_HZ for r in self.lpn_hz)
        )


class Receiver:
    """N sockets on the onboard ports; counts frames per vehicle from header bytes only."""

    def __init__(self, onboard_port: int, bind_port: int, count: int, first_sysid: int) -> None:
        self.count = count
        self.first_sysid = first_sysid
        self.socks: list[socket.socket] = []
        self.by_fd: dict[int, int] = {}
        self.epoll = select.epoll()
        for k in range(count):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            s.bind(("127.0.0.1", onboard_port + k))
            s.setblocking(False)
            self.socks.append(s)
            self.by_fd[s.fileno()] = k
            self.epoll.register(s.fileno(), select.EPOLLIN)
        self.targets = [("127.0.0.1", bind_port + k) for k in range(count)]
        codec = mavlink2.MAVLink(None, srcSystem=245, srcComponent=190)
        self.gcs_heartbeat = mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, mavlink2.MAV_STATE_ACTIVE, 3
        ).pack(codec)
        self.next_heartbeat_s = 0.0
        self.setpoints: list[bytes] | None = None
        self.next_setpoint_s = 0.0
        self.codec = codec
        self.counting = False
        self.counts = [VehicleCounts() for _ in range(count)]
        self.seen = [False] * count
        self.buf = bytearray(65536)

    def close(self) -> None:
        self.epoll.close()
        for s in self.socks:
            s.close()

    def command_all(self, command: int, *params: float) -> None:
        """One COMMAND_LONG to every vehicle (target sysid, compid 1); replies are not awaited."""
        p = list(params) + [float("nan")] * (7 - len(params))
        for k, (s, target) in enumerate(zip(self.socks, self.targets)):
            msg = mavlink2.MAVLink_command_long_message(self.first_sysid + k, 1, command, 0, *p)
            s.sendto(msg.pack(self.codec), target)

    def stream_velocity(self, vn: float, ve: float, vd: float) -> None:
        """From now on, send every vehicle this LOCAL_NED velocity setpoint at 20 Hz."""
        ignore = (
            mavlink2.POSITION_TARGET_TYPEMASK_X_IGNORE
            | mavlink2.POSITION_TARGET_TYPEMASK_Y_IGNORE
            | mavlink2.POSITION_TARGET_TYPEMASK_Z_IGNORE
            | mavlink2.POSITION_TARGET_TYPEMASK_AX_IGNORE
            | mavlink2.POSITION_TARGET_TYPEMASK_AY_IGNORE
            | mavlink2.POSITION_TARGET_TYPEMASK_AZ_IGNORE
            | mavlink2.POSITION_TARGET_TYPEMASK_YAW_IGNORE
            | mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
        )
        self.setpoints = [
            mavlink2.MAVLink_set_position_target_local_ned_message(
                0,
                self.first_sysid + k,
                1,
                mavlink2.MAV_FRAME_LOCAL_NED,
                ignore,
                0,
                0,
                0,
                vn,
                ve,
                vd,
                0,
                0,
                0,
                0,
                0,
            ).pack(self.codec)
            for k in range(self.count)
        ]

    def run_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        buf = self.buf
        view = memoryview(buf)
        while True:
            now = time.monotonic()
            if now >= end:
                return
            if now >= self.next_heartbeat_s:
                self.next_heartbeat_s = now + 1.0
                for s, target in zip(self.socks, self.targets):
                    try:
                        s.sendto(self.gcs_heartbeat, target)
                    except OSError:
                        pass
            if self.setpoints is not None and now >= self.next_setpoint_s:
                self.next_setpoint_s = now + 0.05
                for s, target, sp in zip(self.socks, self.targets, self.setpoints):
                    try:
                        s.sendto(sp, target)
                    except OSError:
                        pass
            for fd, _ in self.epoll.poll(min(0.01, end - now)):
                k = self.by_fd[fd]
                s = self.socks[k]
                c = self.counts[k]
                self.seen[k] = True
                while True:
                    try:
                        n = s.recv_into(buf)
                    except BlockingIOError:
                        break
                    t = time.monotonic()
                    counting = self.counting
                    c.datagrams += counting
                    i = 0
                    # Walk the frames in the datagram (the link's own frame reader); anything
                    # that is not a whole frame ends the walk.
                    datagram = view[:n]
                    while (frame := frame_at(datagram, i)) is not None:
                        frame_end, sysid, msgid = frame
                        c.frames += counting
                        if sysid != self.first_sysid + k:
                            c.wrong_sysid += counting
                        elif msgid == MSG_LOCAL_POSITION_NED:
                            c.lpn_n += counting
                        elif msgid == MSG_HEARTBEAT:
                            # base_mode is payload byte 6 (frame byte 16); bit 7 = SAFETY_ARMED.
                            c.armed = buf[i + 1] > 6 and bool(buf[i + 16] & 0x80)
                            if counting:
                                if c.hb_n == 0:
                                    c.hb_first = t
                                c.hb_last = t
                                c.hb_n += 1
                        i = frame_end


def run_one(count: int, args: argparse.Namespace) -> tuple[Result, list[str]]:
    onboard = free_udp_port_block(count)
    bind = free_udp_port_block(count, avoid=range(onboard, onboard + count))
    argv = [
        sys.executable,
        "-m",
        "mock_vehicle",
        "--count",
        str(count),
        "--sysid",
        str(args.sysid),
        "--onboard-port",
        str(onboard),
        "--bind-port",
        str(bind),
        "--no-gcs",
        "--log-level",
        "WARNING",
    ]
    if args.kinematics is not None:
        argv += ["--kinematics", args.kinematics]
    receiver = Receiver(onboard, bind, count, args.sysid)
    log = tempfile.NamedTemporaryFile(prefix=f"mock_bench_{count}_", suffix=".log", delete=False)
    t0 = time.monotonic()
    proc = subprocess.Popen(
        argv, cwd=REPO, stdin=subprocess.DEVNULL, stdout=log, stderr=log, start_new_session=True
    )
    notes: list[str] = []
    try:
        deadline = t0 + args.startup_timeout
        while not all(receiver.seen) and time.monotonic() < deadline and proc.poll() is None:
            receiver.run_for(0.2)
        startup_s = time.monotonic() - t0
        silent = receiver.seen.count(False)
        if proc.poll() is not None:
            notes.append(f"mock exited with {proc.returncode}; log {log.name}")
        if args.fly:
            # Setpoints first, then OFFBOARD (always accepted while disarmed), then arm (needs
            # a fresh setpoint in OFFBOARD); each sent twice in case a datagram is lost.
            receiver.stream_velocity(0.5, 0.0, -0.3)
            receiver.run_for(0.3)
            for _ in range(2):
                receiver.command_all(176, 1.0, 6.0, 0.0)
                receiver.run_for(0.3)
            for _ in range(2):
                receiver.command_all(400, 1.0)
                receiver.run_for(0.3)
        receiver.run_for(args.warmup)

        receiver.counting = True
        drops0 = udp_drops(range(onboard, onboard + count))
        cpu0 = session_cpu_s(proc.pid)
        rcpu0 = time.process_time()
        stat0 = read_proc_stat_cpu()
        w0 = time.monotonic()
        receiver.run_for(args.window)
        window = time.monotonic() - w0
        cpu1 = session_cpu_s(proc.pid)
        rcpu1 = time.process_time()
        stat1 = read_proc_stat_cpu()
        drops1 = udp_drops(range(onboard, onboard + count))
    finally:
        receiver.close()
        try:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGINT)
            proc.wait(timeout=15)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            proc.wait()
            notes.append("mock needed SIGKILL")
        log.close()

    hb_hz = [
        (c.hb_n - 1) / (c.hb_last - c.hb_first) if c.hb_n >= 2 and c.hb_last > c.hb_first else 0.0
        for c in receiver.counts
    ]
    lpn_hz = [c.lpn_n / window for c in receiver.counts]
    result = Result(
        count=count,
        hb_hz=hb_hz,
        lpn_hz=lpn_hz,
        mock_cpu_pct=100.0 * (cpu1 - cpu0) / window,
        receiver_cpu_pct=100.0 * (rcpu1 - rcpu0) / window,
        machine_busy_pct=100.0 * machine_busy_fraction(stat0, stat1),
        frames_per_vehicle_s=sum(c.frames for c in receiver.counts) / window / count,
        receiver_drops=drops1 - drops0,
        wrong_sysid=sum(c.wrong_sysid for c in receiver.counts),
        startup_s=startup_s,
        silent=silent,
        armed=sum(c.armed for c in receiver.counts),
        notes=notes,
    )
    return result, argv


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    # One process hosts at most 254 vehicles (sysids 1..254).
    parser.add_argument("--counts", type=int, nargs="+", default=[10, 50, 100, 150, 200, 250])
    parser.add_argument("--window", type=float, default=10.0, help="measuring window per N, s")
    parser.add_argument("--warmup", type=float, default=3.0, help="seconds after every vehicle spoke")
    parser.add_argument("--startup-timeout", type=float, default=60.0)
    parser.add_argument("--tolerance", type=float, default=0.10, help="allowed relative rate error")
    parser.add_argument("--sysid", type=int, default=1, help="first sysid")
    parser.add_argument(
        "--fly", action="store_true", help="arm every vehicle and fly it in offboard (20 Hz setpoints)"
    )
    parser.add_argument(
        "--kinematics", default=None, help="the mock's --kinematics (px4, ideal, unicycle); default: the mock's own"
    )
    args = parser.parse_args(argv)

    print(f"command: {shlex.join([sys.executable, *sys.argv])}")
    print(
        f"machine: {os.cpu_count()} cores; nominal HEARTBEAT {NOMINAL_HEARTBEAT_HZ} Hz, "
        f"LOCAL_POSITION_NED {NOMINAL_LPN_HZ} Hz, tolerance {args.tolerance:.0%}, window {args.window} s, "
        f"{'flying in offboard (20 Hz setpoints)' if args.fly else 'idle on the ground'}"
    )
    results: list[Result] = []
    for count in args.counts:
        if args.sysid + count - 1 > 254:
            print(f"  N={count}: skipped, sysids {args.sysid}..{args.sysid + count - 1} exceed 254")
            continue
        result, mock_argv = run_one(count, args)
        results.append(result)
        print(f"  N={count}: {shlex.join(mock_argv)}", flush=True)
        print_row(result, args.tolerance)

    print()
    print(
        "| N | armed | HB Hz min / median | LPN Hz min / median | holds ±10 % | mock CPU % of a core "
        "| per vehicle % | receiver CPU % | machine busy % | frames/s per vehicle | receiver drops |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in results:
        print(
            f"| {r.count} | {r.armed} | {min(r.hb_hz):.2f} / {statistics.median(r.hb_hz):.2f} | "
            f"{min(r.lpn_hz):.1f} / {statistics.median(r.lpn_hz):.1f} | {'yes' if r.holds(args.tolerance) else 'no'} | "
            f"{r.mock_cpu_pct:.0f} | {r.mock_cpu_pct / r.count:.2f} | {r.receiver_cpu_pct:.0f} | "
            f"{r.machine_busy_pct:.0f} | {r.frames_per_vehicle_s:.0f} | {r.receiver_drops} |"
        )
    holding = [r.count for r in results if r.holds(args.tolerance)]
    print()
    print(f"largest N that holds the rates: {max(holding) if holding else 'none'}")
    return 0


def print_row(r: Result, tol: float) -> None:
    extra = []
    if r.armed:
        extra.append(f"{r.armed} armed at the end")
    if r.silent:
        extra.append(f"{r.silent} vehicles never spoke")
    if r.wrong_sysid:
        extra.append(f"{r.wrong_sysid} frames with a foreign sysid")
    extra += r.notes
    print(
        f"    startup {r.startup_s:.1f} s; HEARTBEAT min/median {min(r.hb_hz):.2f}/{statistics.median(r.hb_hz):.2f} Hz; "
        f"LOCAL_POSITION_NED min/median {min(r.lpn_hz):.1f}/{statistics.median(r.lpn_hz):.1f} Hz; "
        f"holds: {r.holds(tol)}; mock CPU {r.mock_cpu_pct:.0f} % ({r.mock_cpu_pct / r.count:.2f} %/vehicle); "
        f"receiver CPU {r.receiver_cpu_pct:.0f} %; machine busy {r.machine_busy_pct:.0f} %; "
        f"{r.frames_per_vehicle_s:.0f} frames/s per vehicle; receiver drops {r.receiver_drops}"
        + (f"; {'; '.join(extra)}" if extra else ""),
        flush=True,
    )


if __name__ == "__main__":
    sys.exit(main())
