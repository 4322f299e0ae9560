"""The MAVLink front end: UDP sockets, stream scheduling and message handling for N vehicles.

One ``MockServer`` hosts every vehicle of the process in a single ``selectors`` loop. Each
``MockVehicle`` owns one or two ``Link``s (the onboard/API link and, unless disabled, the GCS
link), each with its own socket, MAVLink codec (sequence numbers, parser, signing) and stream
table. A heap of due times drives every per-link, per-message stream, the model's physics tick
and the ``--truth`` writer, so the process costs little per vehicle.

Rules: this module uses pymavlink only as a codec over its own sockets (no ``mavutil``) and
imports nothing from ``swarmlink``. Bad input never raises out of the loop: it is counted per
vehicle and logged at most once per ``DROP_LOG_INTERVAL_S``.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import math
import random
import selectors
import socket
import struct
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, TextIO

from pymavlink.dialects.v20 import development as mavlink

from mock_vehicle.crc import crc16_mcrf4xx as _crc16

from mock_vehicle import estimator, handlers, model
from mock_vehicle.geo import GeoOrigin
from mock_vehicle.model import Kinematics, Result, Severity, VehicleState
from mock_vehicle.params import ParamStore
from mock_vehicle.streams import (
    GCS_STREAMS_HZ,
    ONBOARD_STREAMS_HZ,
    REQUESTABLE_ONLY,
    Snapshot,
    TelemetryBuilder,
)

__all__ = ["DEFAULT_HOME", "Link", "MockServer", "MockVehicle", "ServerConfig"]

log = logging.getLogger(__name__)
M = mavlink

#: PX4 SITL's default home (PX4_HOME_LAT/LON/ALT): Zurich, 488 m AMSL.
DEFAULT_HOME = GeoOrigin(47.397742, 8.545594, 488.0)
#: A peer that has not sent anything for this long no longer gets our traffic (MAVSDK uses 10 s).
PEER_TIMEOUT_S = 10.0
#: At most this many peers per link get its streams (the least recently heard is dropped).
MAX_PEERS_PER_LINK = 16
#: Timers due within this window are run together, to save wake-ups.
COALESCE_S = 0.002
DROP_LOG_INTERVAL_S = 5.0
#: 10 µs units between the Unix epoch and 2015-01-01, for signing timestamps.
_SIGNING_EPOCH_S = 1420070400
_MAX_DATAGRAMS_PER_WAKE = 64
_PROTOCOL_VERSION_CRC_EXTRA = 217  # message 300 is missing from pymavlink 2.4.50's dialects

_STREAM, _PHYSICS, _TRUTH, _HOUSEKEEPING = range(4)
#: Physics tick of a vehicle that is disarmed on the ground (nothing can change but the clock).
IDLE_PHYSICS_INTERVAL_S = 0.1
_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_CRC_EXTRA_BYTES = [bytes([i]) for i in range(256)]


@dataclass(frozen=True)
class ServerConfig:
    """What the command line decides. Ports follow PX4 SITL: vehicle k adds k to each."""

    count: int = 1
    first_sysid: int = 1
    home: GeoOrigin = DEFAULT_HOME
    spawns_ne_m: Sequence[tuple[float, float]] = ()
    """(north, east) of each vehicle's spawn about home [m]; empty: a row 5 m apart (east)."""
    host: str = "127.0.0.1"
    onboard_port: int = 14540
    """Where vehicle k sends its onboard/API link (onboard_port + k); 0: only to peers."""
    bind_port: int = 14580
    """Where vehicle k's onboard link listens (bind_port + k); 0: any free port."""
    gcs_port: int | None = 14550
    """Where every GCS link sends; None disables the GCS links."""
    gcs_bind_port: int = 18570
    kinematics: Kinematics = Kinematics.PX4
    """Motion model; ``PX4`` also reports an estimate (truth + estimator error)."""
    seed: int = 0
    """Seed of the estimator errors: vehicle k's come from (seed, its sysid) alone."""
    params: Mapping[str, float] = field(default_factory=dict)
    truth_path: str | None = None
    truth_epoch_s: float | None = None
    """The ``time.monotonic()`` the truth file's ``t`` counts from; None: the server's start."""
    signing_key: bytes | None = None
    require_signing: bool = False
    physics_rate_hz: float = 60.0
    """Model tick while armed or airborne; 60 Hz puts every default stream period on its grid."""
    truth_rate_hz: float = 10.0

    def spawn_of(self, k: int) -> tuple[float, float]:
        if self.spawns_ne_m:
            return self.spawns_ne_m[k]
        return (0.0, 5.0 * k)


class Link:
    """One UDP endpoint of one vehicle: socket, codec, peers, and its stream table."""

    def __init__(self, vehicle: MockVehicle, name: str, link_id: int, sock: socket.socket,
                 remote: tuple[str, int] | None, defaults_hz: Mapping[int, float],
                 config: ServerConfig) -> None:
        self.vehicle = vehicle
        self.name = name
        self.sock = sock
        self.remote = remote
        self.mav = M.MAVLink(None, srcSystem=vehicle.sysid, srcComponent=1)
        self.mav.robust_parsing = True
        if config.signing_key is not None:
            self.mav.signing.secret_key = config.signing_key
            self.mav.signing.link_id = link_id
            self.mav.signing.timestamp = int((time.time() - _SIGNING_EPOCH_S) * 1e5)
            self.mav.signing.sign_outgoing = True
            if not config.require_signing:
                self.mav.signing.allow_unsigned_callback = lambda _mav, _msg_id: True
        self.peers: dict[tuple[str, int], float] = {}
        self.dests: list[tuple[str, int]] = [remote] if remote else []
        self.gcs_seen_s = -math.inf
        self.gcs_connected = False
        self.gcs_ever = False
        self._defaults = {mid: 1.0 / hz for mid, hz in defaults_hz.items()}
        self.intervals: dict[int, float | None] = dict(self._defaults)
        self.generation: dict[int, int] = {}
        self._frame_msg_id = 0

    @property
    def local_port(self) -> int:
        return int(self.sock.getsockname()[1])

    def default_interval(self, msg_id: int) -> float | None:
        return self._defaults.get(msg_id)

    def interval_of(self, msg_id: int) -> float | None:
        return self.intervals.get(msg_id)

    def set_interval(self, msg_id: int, interval_s: float | None, now: float) -> None:
        """Change a stream's interval (None stops it) and reschedule it from now."""
        self.intervals[msg_id] = interval_s
        gen = self.generation.get(msg_id, 0) + 1
        self.generation[msg_id] = gen
        if interval_s is not None:
            self.vehicle.server.schedule(now, _STREAM, self, msg_id, gen)

    def note_peer(self, addr: tuple[str, int], now: float) -> None:
        if addr not in self.peers:
            log.info("sysid %d %s link: new peer %s:%d", self.vehicle.sysid, self.name, *addr)
            if len(self.peers) >= MAX_PEERS_PER_LINK:
                # many senders (a fuzzer opening a socket per frame) must not multiply our output
                del self.peers[min(self.peers, key=self.peers.__getitem__)]
            self.peers[addr] = now
            self.refresh_dests(now)
        else:
            self.peers[addr] = now

    def refresh_dests(self, now: float) -> None:
        for addr, seen in list(self.peers.items()):
            if now - seen > PEER_TIMEOUT_S:
                del self.peers[addr]
                log.info("sysid %d %s link: peer %s:%d silent, dropped", self.vehicle.sysid, self.name, *addr)
        dests = [self.remote] if self.remote else []
        dests += [a for a in self.peers if a != self.remote]
        self.dests = dests

    def pack(self, msg: Any) -> bytes:
        """Frame ``msg`` with this link's sequence number (and signature, if signing)."""
        if self.mav.signing.sign_outgoing:
            buf: bytes = msg.pack(self.mav)
        else:
            # pymavlink's generated pack() builds the payload and hands it to _pack(); the
            # generic _pack() costs more than everything else per message, so an equivalent
            # MAVLink 2 framer is slotted in for this one call.
            msg._pack = self._frame
            self._frame_msg_id = msg._header.msgId  # not msg.id: STATUSTEXT has a field "id"
            buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) & 0xFF
        return buf

    def _frame(self, mav: Any, crc_extra: int, payload: bytes, force_mavlink1: bool = False) -> bytes:
        """MAVLink 2 framing of ``payload`` (trailing zeros trimmed, as the spec allows)."""
        payload = payload.rstrip(b"\0") or payload[:1]
        msg_id = self._frame_msg_id
        header = _HEADER.pack(0xFD, len(payload), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                              msg_id & 0xFFFF, msg_id >> 16)
        body = header[1:] + payload
        crc = _crc16(body + _CRC_EXTRA_BYTES[crc_extra], 0xFFFF)
        return header + payload + _CRC.pack(crc)

    def send_bytes(self, buf: bytes, addr: tuple[str, int] | None = None) -> None:
        """Send to one address, or to every destination of the link."""
        for dest in (addr,) if addr is not None else self.dests:
            try:
                self.sock.sendto(buf, dest)
            except OSError:
                self.vehicle.drops["send_error"] += 1  # e.g. ICMP port unreachable, buffer full

    def send(self, msg: Any, addr: tuple[str, int] | None = None) -> None:
        if addr is None and not self.dests:
            return
        self.send_bytes(self.pack(msg), addr)


class MockVehicle:
    """One simulated vehicle: model state, parameters, links and per-vehicle bookkeeping."""

    def __init__(self, server: MockServer, index: int, config: ServerConfig, now: float) -> None:
        self.server = server
        self.index = index
        self.sysid = config.first_sysid + index
        self.spawn_ne_m = config.spawn_of(index)
        self.origin = config.home.offset(*self.spawn_ne_m)
        self.params = ParamStore(self.sysid, config.params)
        self.boot_s = now
        self.state: VehicleState = model.initial_state(config.kinematics, 0.0, self.origin.alt_m,
                                                       config.seed, self.sysid)
        self._noise = estimator.noise_rng(config.seed, self.sysid)
        self.telemetry = TelemetryBuilder(self.sysid, self.origin)
        self.streamable_ids = self.telemetry.message_ids - REQUESTABLE_ONLY
        self.links: list[Link] = []
        self.drops: Counter[str] = Counter()
        self._drops_logged: Counter[str] = Counter()
        self._last_drop_log_s = -math.inf
        self.command_cache: dict[tuple[int, int, int], tuple[bytes, float, list[Result]]] = {}
        self._snapshot: Snapshot | None = None
        self._snapshot_at = -1.0
        self._mode_pair = (self.state.mode, self.state.user_mode)
        self._statustext_id = 0
        self._text_limit: dict[str, float] = {}
        self.physics_gen = 0
        #: Offset of this vehicle's timer grid: spreads the vehicles of a process over 0.2 s.
        self.phase_s = random.Random(self.sysid).random() * 0.2

    # ---- model

    def next_aligned(self, now: float, interval_s: float) -> float:
        """The first time after ``now`` on this vehicle's phase grid of period ``interval_s``."""
        base = self.boot_s + self.phase_s
        k = math.floor((now - base) / interval_s) + 1
        return base + k * interval_s

    def model_time(self, now: float) -> float:
        return now - self.boot_s

    def advance(self, now: float) -> None:
        """Step the model up to ``now``."""
        dt = self.model_time(now) - self.state.time_s
        if dt > 0:
            self._commit(model.step(self.state, None, dt, self.params.live), now)

    @property
    def idle(self) -> bool:
        """Disarmed on the ground: the physics can tick slowly."""
        return not self.state.armed and self.state.landed

    def apply(self, command: model.Command, now: float) -> Result:
        """Apply a command at ``now``; return its MAV_RESULT (ACCEPTED for setpoints)."""
        if not isinstance(command, model.OffboardSetpoint) or self.idle:
            # A setpoint stream (20 Hz per vehicle) is applied at the last physics tick, at
            # most one tick (17 ms) before it arrived, which halves its cost; commands are exact.
            self.advance(now)
        was_idle = self.idle
        new = model.step(self.state, command, 0.0, self.params.live)
        self._commit(new, now)
        if was_idle and not self.idle:
            self.server.restart_physics(self, now)  # back to the full tick rate at once
        return new.result if new.result is not None else Result.ACCEPTED

    def _commit(self, new: VehicleState, now: float) -> None:
        self.state = new
        self._snapshot = None
        for event in new.events:
            self.say(event.severity, event.text, now)
        pair = (new.mode, new.user_mode)
        if pair != self._mode_pair:
            log.info("sysid %d: mode %s (intended %s), armed %s", self.sysid, new.mode.px4_name,
                     new.user_mode.px4_name, new.armed)
            self._mode_pair = pair
            snap = self.snapshot(now)
            for link in self.links:  # PX4 sends CURRENT_MODE at once on every change
                link.send(self.telemetry.current_mode(snap))

    def snapshot(self, now: float) -> Snapshot:
        """What telemetry reports at ``now`` (cached for the timers of one wake-up): the state
        extrapolated to ``now``, plus the estimator error (slow part and white noise) with
        ``Kinematics.PX4``."""
        if self._snapshot is not None and self._snapshot_at == now:
            return self._snapshot
        s = self.state
        dt = max(0.0, self.model_time(now) - s.time_s)
        n, e, d = s.pos_ned_m
        vn, ve, vd = s.vel_ned_m_s
        pos = (n + vn * dt, e + ve * dt, min(0.0, d + vd * dt))
        vel = s.vel_ned_m_s
        if s.ekf is not None:
            (en, ee, ed), (evn, eve, evd) = s.ekf_pos_err_m, s.ekf_vel_err_m_s
            (pn, pe, pd), (qn, qe, qd) = estimator.telemetry_noise(self._noise, self.params.live)
            pos = (pos[0] + en + pn, pos[1] + ee + pe, pos[2] + ed + pd)
            vel = (vn + evn + qn, ve + eve + qe, vd + evd + qd)
        snap = Snapshot(
            s, self.params.live, self.origin, int(self.model_time(now) * 1000.0), pos, vel,
            math.remainder(s.yaw_rad + s.yaw_rate_rad_s * dt, 2.0 * math.pi),
        )
        self._snapshot, self._snapshot_at = snap, now
        return snap

    # ---- output

    def send_to(self, link: Link, addr: tuple[str, int], msg: Any) -> None:
        link.send(msg, addr)

    def send_requested(self, link: Link, addr: tuple[str, int], msg_id: int, now: float) -> bool:
        """REQUEST_MESSAGE: send ``msg_id`` to the requester; False if the mock cannot."""
        if msg_id == 300:
            payload = bytes([200, 0, 100, 0, 200, 0]) + bytes(16)  # MAVLink 2.0, min 1.0, max 2.0
            frame = M.MAVLink_message(300, "PROTOCOL_VERSION")
            buf = frame._pack(link.mav, _PROTOCOL_VERSION_CRC_EXTRA, payload)
            link.mav.seq = (link.mav.seq + 1) & 0xFF
            link.send_bytes(buf, addr)
            return True
        msg = self.telemetry.build(msg_id, self.snapshot(now))
        if msg is None:
            return False
        link.send(msg, addr)
        return True

    def say(self, severity: Severity, text: str, now: float) -> None:
        """STATUSTEXT, PX4 style (trailing tab, 50-byte chunks), to links that have a GCS."""
        log.info("sysid %d: %s", self.sysid, text)
        data = (text + "\t").encode("ascii", "replace")
        chunks = [data[i:i + 50] for i in range(0, len(data), 50)]
        if len(chunks) > 1:
            self._statustext_id = self._statustext_id % 0xFFFF + 1
        ident = self._statustext_id if len(chunks) > 1 else 0
        links = [link for link in self.links if link.gcs_connected]
        for seq, chunk in enumerate(chunks):
            msg = M.MAVLink_statustext_message(int(severity), chunk, ident, seq)
            for link in links:
                link.send(msg)

    def say_limited(self, key: str, severity: Severity, text: str, now: float, every_s: float = 1.0) -> None:
        """``say`` at most once per ``every_s`` for ``key`` (floods of bad setpoints)."""
        if now - self._text_limit.get(key, -math.inf) >= every_s:
            self._text_limit[key] = now
            self.say(severity, text, now)

    def drop(self, reason: str, now: float) -> None:
        """Count a dropped input and log the counts, rate-limited."""
        self.drops[reason] += 1
        if now - self._last_drop_log_s >= DROP_LOG_INTERVAL_S:
            self.flush_drop_log(now)

    def flush_drop_log(self, now: float) -> None:
        new = self.drops - self._drops_logged
        if new:
            log.warning("sysid %d: dropped input since last report: %s (totals %s)", self.sysid,
                        dict(new), dict(self.drops))
            self._drops_logged = Counter(self.drops)
        self._last_drop_log_s = now


class MockServer:
    """All vehicles of one process, in one thread.

    Use as a context manager, or call ``start()`` / ``run()`` / ``close()``; ``stop()`` may be
    called from any thread (or a signal handler) and makes ``run()`` return.

    Args:
        config: what to host.
        clock: monotonic seconds; injectable for tests.
    """

    def __init__(self, config: ServerConfig, clock: Callable[[], float] = time.monotonic) -> None:
        self.config = config
        self.clock = clock
        self.vehicles: list[MockVehicle] = []
        self._selector = selectors.DefaultSelector()
        self._heap: list[tuple[float, int, int, Any, int, int]] = []
        self._counter = itertools.count()
        self._stop = threading.Event()
        self._wake_r, self._wake_w = socket.socketpair()
        self._truth: TextIO | None = None
        self._started = False
        self.start_s = 0.0
        self.running = threading.Event()

    # ---- lifecycle

    def __enter__(self) -> MockServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> None:
        """Create the vehicles and bind every socket.

        Raises:
            OSError: a port cannot be bound (the message names it).
        """
        cfg = self.config
        now = self.clock()
        self.start_s = now
        self._wake_r.setblocking(False)
        self._selector.register(self._wake_r, selectors.EVENT_READ, None)
        try:
            for k in range(cfg.count):
                vehicle = MockVehicle(self, k, cfg, now)
                self.vehicles.append(vehicle)
                onboard_remote = (cfg.host, cfg.onboard_port + k) if cfg.onboard_port else None
                self._add_link(vehicle, "onboard", 0, cfg.bind_port + k if cfg.bind_port else 0,
                               onboard_remote, ONBOARD_STREAMS_HZ, now)
                if cfg.gcs_port is not None:
                    self._add_link(vehicle, "gcs", 1, cfg.gcs_bind_port + k if cfg.gcs_bind_port else 0,
                                   (cfg.host, cfg.gcs_port), GCS_STREAMS_HZ, now)
                self.schedule(vehicle.next_aligned(now, 1.0 / cfg.physics_rate_hz), _PHYSICS, vehicle, 0, 0)
            if cfg.truth_path:
                try:
                    self._truth = open(cfg.truth_path, "w", encoding="utf-8")  # noqa: SIM115 - closed in close()
                except OSError as exc:
                    raise OSError(exc.errno, f"cannot write --truth {cfg.truth_path}: {exc.strerror}") from exc
                self.schedule(now, _TRUTH, None, 0, 0)
        except BaseException:
            self.close()
            raise
        self.schedule(now + 1.0, _HOUSEKEEPING, None, 0, 0)
        self._started = True

    def _add_link(self, vehicle: MockVehicle, name: str, link_id: int, port: int,
                  remote: tuple[str, int] | None, defaults_hz: Mapping[int, float], now: float) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            sock.bind((self.config.host, port))
        except OSError as exc:
            sock.close()
            raise OSError(exc.errno, f"cannot bind {self.config.host}:{port} for sysid "
                                     f"{vehicle.sysid} {name} link: {exc.strerror}") from exc
        sock.setblocking(False)
        link = Link(vehicle, name, link_id, sock, remote, defaults_hz, self.config)
        vehicle.links.append(link)
        self._selector.register(sock, selectors.EVENT_READ, link)
        for msg_id, interval in link.intervals.items():
            if interval is not None:
                # Every stream of a vehicle runs on one phase grid (its periods all divide
                # 1/60 s multiples), so its messages and physics ticks share wake-ups, while the
                # vehicles' phases differ, so that 100 vehicles do not all burst at once.
                link.generation[msg_id] = 0
                self.schedule(vehicle.next_aligned(now, interval), _STREAM, link, msg_id, 0)

    def stop(self) -> None:
        """Ask ``run()`` to return (thread- and signal-safe)."""
        self._stop.set()
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass

    def close(self) -> None:
        """Close every socket and the truth file."""
        for vehicle in self.vehicles:
            vehicle.flush_drop_log(self.clock())
            for link in vehicle.links:
                try:
                    self._selector.unregister(link.sock)
                except (KeyError, ValueError):
                    pass
                link.sock.close()
        self.vehicles = []
        try:
            self._selector.close()
        except (OSError, ValueError):
            pass
        for s in (self._wake_r, self._wake_w):
            s.close()
        if self._truth is not None:
            self._truth.close()
            self._truth = None

    # ---- loop

    def schedule(self, due: float, kind: int, obj: Any, msg_id: int, gen: int) -> None:
        heapq.heappush(self._heap, (due, next(self._counter), kind, obj, msg_id, gen))

    def restart_physics(self, vehicle: MockVehicle, now: float) -> None:
        vehicle.physics_gen += 1
        due = vehicle.next_aligned(now, 1.0 / self.config.physics_rate_hz)
        self.schedule(due, _PHYSICS, vehicle, 0, vehicle.physics_gen)

    def run(self) -> None:
        """Serve until ``stop()``."""
        if not self._started:
            self.start()
        self.running.set()
        heap = self._heap
        try:
            while not self._stop.is_set():
                now = self.clock()
                timeout = min(0.5, max(0.0, heap[0][0] - now)) if heap else 0.5
                for key, _ in self._selector.select(timeout):
                    if key.data is None:
                        try:
                            self._wake_r.recv(64)
                        except OSError:
                            pass
                        continue
                    self._receive(key.data, self.clock())
                self._run_timers(self.clock())
        finally:
            self.running.clear()

    def _run_timers(self, now: float) -> None:
        heap = self._heap
        limit = now + COALESCE_S
        while heap and heap[0][0] <= limit:
            due, _, kind, obj, msg_id, gen = heapq.heappop(heap)
            if kind == _STREAM:
                link: Link = obj
                if link.generation.get(msg_id) != gen:
                    continue  # rescheduled by SET_MESSAGE_INTERVAL
                interval = link.intervals.get(msg_id)
                if interval is None:
                    continue
                if link.dests:
                    vehicle = link.vehicle
                    try:
                        msg = vehicle.telemetry.build(msg_id, vehicle.snapshot(now))
                        if msg is not None:
                            link.send(msg)
                    except (struct.error, ValueError, OverflowError):
                        # a field out of its wire range must cost one message, not the process
                        vehicle.drop("encode_error", now)
                        if vehicle.drops["encode_error"] <= 3:
                            log.exception("sysid %d: cannot encode message %d", vehicle.sysid, msg_id)
                nxt = due + interval
                if nxt < now - interval:
                    nxt = now + interval  # fell behind: skip rather than burst
                self.schedule(nxt, _STREAM, link, msg_id, gen)
            elif kind == _PHYSICS:
                vehicle = obj
                if gen != vehicle.physics_gen:
                    continue
                vehicle.advance(now)
                nxt = due + (IDLE_PHYSICS_INTERVAL_S if vehicle.idle else 1.0 / self.config.physics_rate_hz)
                self.schedule(max(nxt, now), _PHYSICS, vehicle, 0, gen)
            elif kind == _TRUTH:
                self._write_truth(now)
                nxt = due + 1.0 / self.config.truth_rate_hz
                self.schedule(max(nxt, now), _TRUTH, None, 0, 0)
            else:
                self._housekeeping(now)
                self.schedule(due + 1.0, _HOUSEKEEPING, None, 0, 0)

    def _housekeeping(self, now: float) -> None:
        for vehicle in self.vehicles:
            loss_s = float(vehicle.params["COM_DL_LOSS_T"])
            wall_10us = int((time.time() - _SIGNING_EPOCH_S) * 1e5)
            for link in vehicle.links:
                link.refresh_dests(now)
                if link.mav.signing.sign_outgoing:
                    # the signing clock ticks once per packet; keep it up with real time, or a
                    # receiver that joins later rejects our "new stream" as a minute too old
                    link.mav.signing.timestamp = max(link.mav.signing.timestamp, wall_10us)
                if link.gcs_connected and now - link.gcs_seen_s > loss_s:
                    link.gcs_connected = False
                    vehicle.say(Severity.WARNING, "Connection to ground station lost", now)
            for key in [k for k, v in vehicle.command_cache.items() if now - v[1] > 5.0]:
                del vehicle.command_cache[key]
            if vehicle.drops != vehicle._drops_logged and now - vehicle._last_drop_log_s >= DROP_LOG_INTERVAL_S:
                vehicle.flush_drop_log(now)

    def _write_truth(self, now: float) -> None:
        if self._truth is None:
            return
        epoch = self.start_s if self.config.truth_epoch_s is None else self.config.truth_epoch_s
        lines = []
        for v in self.vehicles:
            v.advance(now)  # the exact model state at this instant, not an extrapolation
            s = v.state
            n, e, d = s.pos_ned_m
            vn, ve, vd = s.vel_ned_m_s
            t = v.boot_s + s.time_s - epoch
            lines.append(
                f'{{"t": {t:.3f}, "sysid": {v.sysid}, "north": {v.spawn_ne_m[0] + n:.4f}, '
                f'"east": {v.spawn_ne_m[1] + e:.4f}, "down": {d:.4f}, "v_north": {vn:.4f}, '
                f'"v_east": {ve:.4f}, "v_down": {vd:.4f}, "yaw": {s.yaw_rad:.4f}, '
                f'"mode": "{s.mode.px4_name}", "armed": {"true" if s.armed else "false"}, '
                f'"landed": {"true" if s.landed else "false"}}}\n'
            )
        self._truth.write("".join(lines))
        self._truth.flush()

    def _receive(self, link: Link, now: float) -> None:
        vehicle = link.vehicle
        mav = link.mav
        for _ in range(_MAX_DATAGRAMS_PER_WAKE):
            try:
                data, addr = link.sock.recvfrom(4096)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                vehicle.drop("recv_error", now)  # ICMP errors surface here on Linux
                continue
            try:
                msgs = mav.parse_buffer(data) or []
            except Exception:  # noqa: BLE001 - robust parsing should not raise; never crash
                msgs = []
                vehicle.drop("parse_error", now)
            if mav.buf_len() > 0:
                vehicle.drop("truncated", now)
            # A datagram holds whole frames; never let a partial one swallow the next datagram.
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = M.HEADER_LEN_V1 + 2
            good = False
            for msg in msgs:
                if isinstance(msg, M.MAVLink_bad_data):
                    reason = str(msg.reason)
                    key = ("bad_crc" if "CRC" in reason else "bad_signature" if "signature" in reason
                           else "bad_frame")
                    vehicle.drop(key, now)
                    continue
                if isinstance(msg, M.MAVLink_unknown):
                    vehicle.drop("unknown_message", now)
                    continue
                header = msg.get_header()
                if header.incompat_flags & M.MAVLINK_IFLAG_SIGNED and not getattr(msg, "_signed", False) \
                        and mav.signing.secret_key is not None:
                    vehicle.drop("bad_signature", now)  # a wrong signature is not "unsigned"
                    continue
                if header.srcSystem == vehicle.sysid and header.srcComponent == 1:
                    continue  # our own traffic looped back
                good = True
                try:
                    handlers.dispatch(vehicle, link, addr, msg, now)
                except Exception:  # noqa: BLE001 - a handler bug must not stop the other vehicles
                    vehicle.drop("handler_error", now)
                    if vehicle.drops["handler_error"] <= 3:
                        log.exception("sysid %d: error handling %s", vehicle.sysid, msg.get_type())
            if good:
                link.note_peer(addr, now)
