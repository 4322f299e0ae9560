"""A small pymavlink client for the mock-vehicle tests, and the in-thread server fixture helpers.

The client is an independent peer: a UDP socket on an OS-assigned loopback port and the
``development`` dialect as a codec. Every wait polls against a deadline and fails with a
message that says what it was waiting for; nothing sleeps to "let things settle".
"""

from __future__ import annotations

import math
import socket
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import development as mavlink

from mock_vehicle.server import MockServer, ServerConfig
from waiting import wait_until  # tests/ is on sys.path (tests/conftest.py)

__all__ = ["MavClient", "ServerThread", "wait_until", "NAN"]

M = mavlink
NAN = float("nan")
NO_PARAMS = (NAN,) * 7


@dataclass
class Received:
    t: float
    msg: Any


class MavClient:
    """A GCS-like MAVLink peer on 127.0.0.1:<free port>."""

    def __init__(self, sysid: int = 245, compid: int = 190, signing_key: bytes | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.mav = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        if signing_key is not None:
            self.mav.signing.secret_key = signing_key
            self.mav.signing.link_id = 7
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
            self.mav.signing.allow_unsigned_callback = lambda _m, _i: True
        self.received: list[Received] = []
        self.target: tuple[str, int] | None = None
        self.lock = threading.Lock()

    @property
    def port(self) -> int:
        return int(self.sock.getsockname()[1])

    def close(self) -> None:
        self.sock.close()

    # ---- sending

    def send(self, msg: Any, target: tuple[str, int] | None = None, sign: bool = False) -> None:
        self.mav.signing.sign_outgoing = sign
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) & 0xFF
        self.send_raw(buf, target)

    def send_raw(self, data: bytes, target: tuple[str, int] | None = None) -> None:
        dest = target or self.target
        assert dest is not None, "client has no target"
        self.sock.sendto(data, dest)

    def heartbeat(self, target: tuple[str, int] | None = None) -> None:
        self.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3), target)

    def command_long(self, command: int, params: Iterable[float] = NO_PARAMS, sysid: int = 1,
                     compid: int = 1, target: tuple[str, int] | None = None, confirmation: int = 0,
                     sign: bool = False) -> None:
        p = list(params) + [NAN] * 7
        self.send(M.MAVLink_command_long_message(sysid, compid, command, confirmation, *p[:7]), target, sign)

    def command_int(self, command: int, frame: int, params: Iterable[float], x: int, y: int, z: float,
                    sysid: int = 1, target: tuple[str, int] | None = None) -> None:
        p = list(params) + [NAN] * 4
        self.send(M.MAVLink_command_int_message(sysid, 1, frame, command, 0, 0, *p[:4], x, y, z), target)

    def velocity_ned(self, vn: float, ve: float, vd: float, yaw: float = NAN, sysid: int = 1,
                     target: tuple[str, int] | None = None) -> None:
        # MAVSDK's velocity masks (docs/px4-facts.md §6)
        mask = 0x9C7 if math.isfinite(yaw) else 0xDC7
        self.send(M.MAVLink_set_position_target_local_ned_message(
            0, sysid, 1, M.MAV_FRAME_LOCAL_NED, mask, 0, 0, 0, vn, ve, vd, 0, 0, 0,
            yaw if math.isfinite(yaw) else 0.0, 0), target)

    # ---- receiving

    def pump(self) -> None:
        while True:
            try:
                data, _ = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            now = time.monotonic()
            for msg in self.mav.parse_buffer(data) or []:
                self.received.append(Received(now, msg))
            self.mav.buf = bytearray()
            self.mav.buf_index = 0

    def mark(self) -> int:
        self.pump()
        return len(self.received)

    def messages(self, mtype: str | int, since: int = 0, sysid: int | None = None) -> list[Any]:
        self.pump()
        out = []
        for r in self.received[since:]:
            m = r.msg
            if (m.get_type() == mtype if isinstance(mtype, str) else m.get_msgId() == mtype) and (
                sysid is None or m.get_srcSystem() == sysid
            ):
                out.append(m)
        return out

    def timed(self, mtype: str, since: int = 0, sysid: int | None = None) -> list[Received]:
        self.pump()
        return [r for r in self.received[since:] if r.msg.get_type() == mtype
                and (sysid is None or r.msg.get_srcSystem() == sysid)]

    def wait_for(self, mtype: str | int, timeout_s: float = 2.0, since: int = 0,
                 pred: Callable[[Any], bool] | None = None, sysid: int | None = None,
                 what: str | None = None, poll: Callable[[], None] | None = None) -> Any:
        def found() -> Any:
            for m in self.messages(mtype, since, sysid):
                if pred is None or pred(m):
                    return m
            return None
        return wait_until(found, timeout_s, what or f"{mtype} (since #{since})", pump=poll)

    def ack(self, command: int, since: int, timeout_s: float = 2.0, sysid: int | None = None) -> Any:
        return self.wait_for("COMMAND_ACK", timeout_s, since, lambda m: m.command == command, sysid,
                             what=f"COMMAND_ACK for command {command}")

    def acks(self, command: int, since: int) -> list[Any]:
        return [m for m in self.messages("COMMAND_ACK", since) if m.command == command]

    def texts(self, since: int = 0) -> list[str]:
        return [m.text for m in self.messages("STATUSTEXT", since)]

    def full_texts(self, since: int = 0) -> list[str]:
        """STATUSTEXTs with multi-chunk ones (same non-zero id) joined."""
        out: list[str] = []
        open_chunks: dict[int, int] = {}
        for m in self.messages("STATUSTEXT", since):
            if m.id and m.id in open_chunks:
                out[open_chunks[m.id]] += m.text
            else:
                if m.id:
                    open_chunks[m.id] = len(out)
                out.append(m.text)
        return out

    def latest(self, mtype: str, sysid: int | None = None) -> Any:
        msgs = self.messages(mtype, 0, sysid)
        return msgs[-1] if msgs else None


class ServerThread:
    """A ``MockServer`` serving in a background thread; ``close()`` stops and joins it."""

    def __init__(self, config: ServerConfig) -> None:
        self.server = MockServer(config)
        self.server.start()
        self.thread = threading.Thread(target=self.server.run, name="mock-vehicle", daemon=True)
        self.thread.start()
        wait_until(self.server.running.is_set, 2.0, "mock server loop running")

    def vehicle_addr(self, k: int = 0, link: int = 0) -> tuple[str, int]:
        return ("127.0.0.1", self.server.vehicles[k].links[link].local_port)

    def vehicle(self, k: int = 0) -> Any:
        return self.server.vehicles[k]

    def close(self) -> None:
        self.server.stop()
        self.thread.join(timeout=5.0)
        assert not self.thread.is_alive(), "mock server thread did not stop"
        self.server.close()
