"""The MAVLink front end: UDP sockets, stream scheduling and message handling for N vehicles.

One ``MockServer`` hosts every vehicle of the process in a single ``selectors`` loop. Each
``MockVehicle`` (``vehicle.py``) owns one or two ``Link``s (``link.py``: the onboard/API link
and, unless disabled, the GCS link), each with its own socket, MAVLink codec (sequence numbers,
parser, signing) and stream table. A heap of due times (``timers.py``) drives every per-link,
per-message stream, the model's physics tick and the ``--truth`` writer, so the process costs
little per vehicle.

Owns ``ServerConfig`` (what the command line decides), ``DEFAULT_HOME``, and ``MockServer``:
binding the sockets, the loop, reading and dispatching datagrams (to ``handlers.py``), the
timers, housekeeping (silent peers, GCS loss, the signing clock, the command cache) and the
truth file. It re-exports ``Link``, ``MockVehicle`` and their constants: callers import the
front end from here.

Rules: this module uses pymavlink only as a codec over its own sockets (no ``mavutil``) and
imports nothing from ``swarmlink``. Bad input never raises out of the loop: it is counted per
vehicle and logged at most once per ``DROP_LOG_INTERVAL_S``.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import selectors
import socket
import struct
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, TextIO

from pymavlink.dialects.v20 import development as mavlink

from mock_vehicle import handlers
from mock_vehicle.geo import GeoOrigin
from mock_vehicle.link import _SIGNING_EPOCH_S, MAX_PEERS_PER_LINK, PEER_TIMEOUT_S, Link
from mock_vehicle.model import Kinematics, Severity
from mock_vehicle.streams import GCS_STREAMS_HZ, ONBOARD_STREAMS_HZ
from mock_vehicle.timers import _HOUSEKEEPING, _PHYSICS, _STREAM, _TRUTH
from mock_vehicle.vehicle import DROP_LOG_INTERVAL_S, MockVehicle

__all__ = [
    "DEFAULT_HOME",
    "DROP_LOG_INTERVAL_S",
    "Link",
    "MAX_PEERS_PER_LINK",
    "MockServer",
    "MockVehicle",
    "PEER_TIMEOUT_S",
    "ServerConfig",
]

log = logging.getLogger(__name__)
M = mavlink

#: PX4 SITL's default home (PX4_HOME_LAT/LON/ALT): Zurich, 488 m AMSL.
DEFAULT_HOME = GeoOrigin(47.397742, 8.545594, 488.0)
#: Timers due within this window are run together, to save wake-ups.
COALESCE_S = 0.002
_MAX_DATAGRAMS_PER_WAKE = 64
#: Physics tick of a vehicle that is disarmed on the ground (nothing can change but the clock).
IDLE_PHYSICS_INTERVAL_S = 0.1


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
            if mav.signing.secret_key is None and self._receive_setpoint(link, data, addr, now):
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

    def _receive_setpoint(self, link: Link, data: bytes, addr: tuple[str, int], now: float) -> bool:
        """An agent's setpoint (``handlers.setpoint_frame``: most of what a vehicle receives)
        handled as ``_receive`` would handle it after pymavlink's parser, which costs ~10x more
        per frame in Python. False for any other datagram, which ``_receive`` then parses."""
        msg = handlers.setpoint_frame(data)
        if msg is None:
            return False
        vehicle = link.vehicle
        if data[5] == vehicle.sysid and data[6] == 1:
            return True  # our own traffic looped back
        try:
            handlers.dispatch(vehicle, link, addr, msg, now)
        except Exception:  # noqa: BLE001 - as in _receive: a handler bug must not stop the others
            vehicle.drop("handler_error", now)
            if vehicle.drops["handler_error"] <= 3:
                log.exception("sysid %d: error handling %s", vehicle.sysid, msg.get_type())
        link.note_peer(addr, now)
        return True
