"""One UDP endpoint of one vehicle (``Link``): its socket, its MAVLink 2 codec, peers and streams.

Owns the link's socket (bound and polled by ``server.MockServer``, which also closes it), its
own pymavlink codec state (sequence numbers, parser, signing: link id, timestamp, whether
unsigned input is accepted), a MAVLink 2 framer slotted in for pymavlink's generic one on
unsigned frames (``_HEADER``, ``_CRC``, the X.25 checksum over the message's CRC extra), the
peers it has heard from (at most ``MAX_PEERS_PER_LINK``, dropped after ``PEER_TIMEOUT_S`` of
silence) with the destinations they make, and the interval of each of its streams.

Must not: read its socket or run the timers (the server's loop does; ``set_interval`` only puts
a stream timer on the server's heap), decide what a message means (``handlers.py``,
``commands.py``), or build telemetry (``streams.py``). Like all of the front end it uses
pymavlink only as a codec over its own socket (no ``mavutil``) and imports nothing from
``swarmlink``. A failed send is counted in the vehicle's ``drops``, never raised.
"""

from __future__ import annotations

import logging
import math
import socket
import struct
import time
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import development as mavlink

from mock_vehicle.crc import crc16_mcrf4xx as _crc16
from mock_vehicle.timers import _STREAM

if TYPE_CHECKING:
    from mock_vehicle.server import ServerConfig
    from mock_vehicle.vehicle import MockVehicle

__all__ = ["Link", "MAX_PEERS_PER_LINK", "PEER_TIMEOUT_S"]

#: The front end's one logger: these lines are logged as ``mock_vehicle.server``, like the loop's.
log = logging.getLogger("mock_vehicle.server")
M = mavlink

#: A peer that has not sent anything for this long no longer gets our traffic (MAVSDK uses 10 s).
PEER_TIMEOUT_S = 10.0
#: At most this many peers per link get its streams (the least recently heard is dropped).
MAX_PEERS_PER_LINK = 16
#: 10 µs units between the Unix epoch and 2015-01-01, for signing timestamps.
_SIGNING_EPOCH_S = 1420070400

_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_CRC_EXTRA_BYTES = [bytes([i]) for i in range(256)]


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
