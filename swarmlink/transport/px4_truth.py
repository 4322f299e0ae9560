"""Ground truth from PX4 SITL's simulator SIH, written in the mock's truth-file format.

Each PX4 SITL instance k running SIH sends HIL_STATE_QUATERNION (25 Hz: the simulated vehicle's
true position, velocity and attitude, no estimator in between) from its SIH display link
(127.0.0.1:19450+k) to 127.0.0.1:19410+k, with a 1 Hz HEARTBEAT. ``TruthRecorder`` listens on
those ports, asks each link for EXTENDED_SYS_STATE too (the land detector's verdict), and writes
one JSON line per true state, in the mission frame, exactly as the mock's ``--truth`` does::

    {"t": s since the recorder started, "sysid": k+1, "north": m, "east": m, "down": m,
     "v_north": m/s, "v_east": m/s, "v_down": m/s, "yaw": rad, "mode": "AUTO.LOITER",
     "armed": false, "landed": true}

so the summary's true clearance and closest pair, and every test judging a flight on the truth
file, mean the same on both. It also tells the launcher when an instance is ready (its HEARTBEAT
says STANDBY: PX4's preflight checks pass, "Ready for takeoff!").

Uses pymavlink purely as a codec over sockets it owns; one thread for every instance; nothing
a link sends can raise out of it (bad frames are counted and dropped).
"""

from __future__ import annotations

import logging
import math
import select
import socket
import threading
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final, TextIO

from pymavlink.dialects.v20 import development as mavlink

from swarmlink.geo import GeodeticPoint, ned_from_geodetic
from swarmlink.transport.mavlink_dialect import frames_to_decode

__all__ = ["TruthRecorder", "px4_mode_name"]

log = logging.getLogger(__name__)
M = mavlink

_WANTED: Final = frozenset({M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, M.MAVLINK_MSG_ID_HEARTBEAT,
                            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE})
"""Everything else on the link (HIL_ACTUATOR_CONTROLS at 200 Hz, ...) is skipped undecoded."""
_OWN_SYSID: Final = 245
_OWN_COMPID: Final = 191  # MAV_COMP_ID_ONBOARD_COMPUTER + 1: never the agents' own pair
_LANDED_STATE_INTERVAL_US: Final = 200_000
_REQUEST_EVERY_S: Final = 1.0

_AUTO_SUB: Final = {1: "AUTO.READY", 2: "AUTO.TAKEOFF", 3: "AUTO.LOITER", 4: "AUTO.MISSION",
                    5: "AUTO.RTL", 6: "AUTO.LAND", 8: "AUTO.FOLLOW_TARGET", 9: "AUTO.PRECLAND",
                    10: "AUTO.VTOL_TAKEOFF"}
_MAIN: Final = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED",
                8: "RATTITUDE", 10: "TERMINATION"}


def px4_mode_name(custom_mode: int) -> str:
    """PX4's name of a HEARTBEAT ``custom_mode`` as the mock's truth file spells it."""
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    if main == 4:
        return _AUTO_SUB.get(sub, f"AUTO.{sub}")
    if main == 3 and sub == 1:
        return "POSCTL.ORBIT"
    return _MAIN.get(main, f"MODE{main}")


@dataclass
class _Instance:
    sysid: int
    sock: socket.socket
    sih_link: tuple[str, int]
    mode: str = "-"
    armed: bool = False
    landed: bool = True  # every instance boots standing on the ground
    landed_known: bool = False
    ready: bool = False
    heartbeats: int = 0
    states: int = 0
    last_request_s: float = -math.inf


class TruthRecorder:
    """Records the true state of PX4 SITL instances into a truth file, on a thread of its own.

    Args:
        instances: the instance numbers k (instance k is sysid k + 1; truth on 19410 + k).
        origin: the mission origin: positions are written in NED metres about it.
        path: the truth file (JSON lines; truncated at start).
        t0_s: ``time.monotonic()`` that ``"t"`` counts from.
        truth_port_base, sih_link_port_base: 19410 and 19450 for PX4 SITL.

    Raises:
        OSError: a truth port is taken or the file cannot be written (nothing is left open).
    """

    def __init__(self, instances: Sequence[int], origin: GeodeticPoint, path: Path,
                 t0_s: float, truth_port_base: int = 19410, sih_link_port_base: int = 19450) -> None:
        self.origin = origin
        self.t0_s = t0_s
        self.drops: Counter[str] = Counter()
        self._codec = M.MAVLink(None, srcSystem=_OWN_SYSID, srcComponent=_OWN_COMPID)
        self._codec.robust_parsing = True
        self._instances: list[_Instance] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._file: TextIO | None = None
        try:
            for k in instances:
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self._instances.append(_Instance(k + 1, sock, ("127.0.0.1", sih_link_port_base + k)))
                sock.bind(("127.0.0.1", truth_port_base + k))
                sock.setblocking(False)
            self._file = open(path, "w", encoding="utf-8")  # noqa: SIM115 - closed in close()
        except OSError:
            self.close()
            raise

    def __enter__(self) -> TruthRecorder:
        self.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def start(self) -> None:
        """Start recording on a daemon thread."""
        self._thread = threading.Thread(target=self._run, name="px4-truth", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop the thread, close the sockets and the file (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        for inst in self._instances:
            inst.sock.close()
        if self._file is not None:
            self._file.close()
            self._file = None

    def ready(self, sysid: int) -> bool:
        """Instance ``sysid`` has said STANDBY (preflight checks pass) and sent a true state."""
        with self._lock:
            return any(i.ready and i.states > 0 for i in self._instances if i.sysid == sysid)

    def heard(self, sysid: int) -> bool:
        """Anything at all came from instance ``sysid``."""
        with self._lock:
            return any(i.heartbeats + i.states > 0 for i in self._instances if i.sysid == sysid)

    # ---- the thread

    def _run(self) -> None:
        by_fd = {inst.sock.fileno(): inst for inst in self._instances}
        poller = select.poll()
        for fd in by_fd:
            poller.register(fd, select.POLLIN)
        while not self._stop.is_set():
            now = time.monotonic()
            for inst in self._instances:
                if not inst.landed_known and now - inst.last_request_s >= _REQUEST_EVERY_S:
                    self._request_landed_state(inst, now)
            for fd, _ in poller.poll(200):
                inst = by_fd[fd]
                try:
                    while True:
                        data = inst.sock.recv(4096)
                        self._receive(inst, data)
                except (BlockingIOError, InterruptedError):
                    pass
                except OSError:
                    self.drops["recv_error"] += 1  # ICMP errors surface here on Linux

    def _request_landed_state(self, inst: _Instance, now: float) -> None:
        inst.last_request_s = now
        msg = M.MAVLink_command_long_message(
            inst.sysid, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, _LANDED_STATE_INTERVAL_US, 0, 0, 0, 0, 0)
        try:
            inst.sock.sendto(msg.pack(self._codec), inst.sih_link)
        except OSError:
            self.drops["send_error"] += 1

    def _receive(self, inst: _Instance, data: bytes) -> None:
        wanted = frames_to_decode(data, _WANTED)
        if wanted is None:
            return
        try:
            messages = self._codec.parse_buffer(wanted) or []
        except Exception:  # pymavlink raises assorted errors on garbage; none may escape
            self.drops["decode_error"] += 1
            return
        for msg in messages:
            if msg.get_srcSystem() != inst.sysid or msg.get_srcComponent() != 1:
                self.drops["foreign_sender"] += 1
                continue
            try:
                self._handle(inst, msg)
            except (ValueError, OverflowError):  # non-finite or out-of-range fields
                self.drops["bad_values"] += 1

    def _handle(self, inst: _Instance, msg: Any) -> None:
        kind = msg.get_msgId()
        if kind == M.MAVLINK_MSG_ID_HEARTBEAT:
            with self._lock:
                inst.heartbeats += 1
                inst.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
                inst.mode = px4_mode_name(msg.custom_mode)
                inst.ready = inst.ready or msg.system_status == M.MAV_STATE_STANDBY
        elif kind == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            inst.landed_known = True
            inst.landed = msg.landed_state == M.MAV_LANDED_STATE_ON_GROUND
        elif kind == M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
            self._write_state(inst, msg)

    def _write_state(self, inst: _Instance, msg: Any) -> None:
        point = GeodeticPoint(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
        n, e, d = (float(x) for x in ned_from_geodetic(point, self.origin))
        qw, qx, qy, qz = msg.attitude_quaternion
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        t = time.monotonic() - self.t0_s
        line = (f'{{"t": {t:.3f}, "sysid": {inst.sysid}, "north": {n:.4f}, "east": {e:.4f}, '
                f'"down": {d:.4f}, "v_north": {msg.vx * 0.01:.4f}, "v_east": {msg.vy * 0.01:.4f}, '
                f'"v_down": {msg.vz * 0.01:.4f}, "yaw": {yaw:.4f}, "mode": "{inst.mode}", '
                f'"armed": {"true" if inst.armed else "false"}, '
                f'"landed": {"true" if inst.landed else "false"}}}\n')
        with self._lock:
            inst.states += 1
            if self._file is not None:
                self._file.write(line)
                self._file.flush()
