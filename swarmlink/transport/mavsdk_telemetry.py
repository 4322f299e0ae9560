"""What the MAVSDK backend hears of its vehicle: MAVSDK's callbacks into one lock-guarded state.

Owns: the link's ``TelemetryState`` (plus the recent COMMAND_ACKs for us) and the lock that
guards it, the callbacks MAVSDK calls on its callback thread to write it (Telemetry's
position, attitude, flight mode, armed, landed state and status texts; ``MavlinkDirect``'s
HEARTBEAT, COMMAND_ACK and PARAM_VALUE), PX4's parameter echoes and the wait for one, the
vehicle's origin once known, ``drops`` and ``status_texts``. The link reads it through
``snapshot``, ``link_up``, ``frame_map`` and ``acks``.

Must not: call MAVSDK (a callback that did could deadlock MAVSDK's callback thread), raise
from a callback (what cannot be decoded is counted in ``drops``), block a callback beyond the
lock, or import pymavlink (MAVLink encodings come from ``mavlink_codec``). It logs as
``swarmlink.transport.mavsdk_link``, the link's logger, so log lines are those of the link.
"""

from __future__ import annotations

import json
import logging
import math
import struct
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from swarmlink.geo import GeodeticPoint, LocalFrameMap
from swarmlink.transport.mavlink_codec import (
    HEARTBEAT_LOST_S,
    MAV_COMP_ID_AUTOPILOT1,
    MAV_SEVERITY_WARNING,
    decode_param_value,
    mavlink_text,
)
from swarmlink.transport.mavsdk_results import flight_mode, status_severity, telemetry_result
from swarmlink.transport.vehicle_link import CommandResult, LandedState, TelemetryState, VehicleTelemetry

__all__ = ["MavsdkTelemetry"]

log = logging.getLogger("swarmlink.transport.mavsdk_link")


@dataclass
class _State(TelemetryState):
    """What MAVSDK's callbacks wrote; read and written only under ``MavsdkTelemetry._lock``."""

    acks: deque[tuple[float, int, int]] = field(default_factory=lambda: deque(maxlen=64))
    """Recent COMMAND_ACKs for us: (clock time, command, MAV_RESULT)."""


class MavsdkTelemetry:
    """The state MAVSDK's callbacks write for one link, and the callbacks themselves.

    Args:
        target_sysid: the vehicle's system id; messages from anyone else are ignored.
        source_sysid, source_compid: the link's identity; an ACK for anyone else is dropped.
        mission_origin: the mission frame's origin, for the frame map.
        clock: monotonic seconds, thread-safe (called from MAVSDK's callback thread).
        closing: set by the link's ``close``; ends a ``wait_param_echo``.
    """

    def __init__(self, target_sysid: int, source_sysid: int, source_compid: int, *,
                 mission_origin: GeodeticPoint, clock: Callable[[], float],
                 closing: threading.Event) -> None:
        self.target_sysid = target_sysid
        self.source_sysid = source_sysid
        self.source_compid = source_compid
        self.mission_origin = mission_origin
        self._clock = clock
        self._closing = closing
        self._lock = threading.Lock()
        self._state = _State()
        self.drops: Counter[str] = Counter()
        """Input that could not be used, or setpoints not sent, by reason."""
        self._drops_lock = threading.Lock()
        self.status_texts: deque[tuple[float, int, str]] = deque(maxlen=50)
        """Recent STATUSTEXTs: (clock time [s], MAV_SEVERITY, text)."""
        self._param_echoes: dict[str, tuple[float, float]] = {}
        """PX4's last PARAM_VALUE per name: (value, clock time [s])."""
        self._param_echo = threading.Condition(self._lock)

    # ---- what the link reads (the caller's thread)

    def link_up(self, now_s: float) -> bool:
        """A HEARTBEAT from the autopilot arrived within the last ``HEARTBEAT_LOST_S``."""
        with self._lock:
            return now_s - self._state.heartbeat_s < HEARTBEAT_LOST_S

    def snapshot(self) -> VehicleTelemetry:
        """The ``VehicleTelemetry`` of the state now."""
        with self._lock:
            s = _State(**vars(self._state))  # a shallow copy; the arrays are replaced, never mutated
        return s.snapshot()

    @property
    def frame_map(self) -> LocalFrameMap | None:
        """The vehicle-local -> mission frame mapping, once the origin is known."""
        with self._lock:
            return self._state.frame_map

    def acks(self) -> list[tuple[float, int, int]]:
        """The recent COMMAND_ACKs for us, oldest first: (clock time, command, MAV_RESULT)."""
        with self._lock:
            return list(self._state.acks)

    def drop(self, reason: str) -> None:
        """Count input that could not be used (any thread)."""
        with self._drops_lock:  # counted from the callback thread and the caller's
            self.drops[reason] += 1

    # ---- MAVSDK callbacks (MAVSDK's callback thread: no MAVSDK calls, no raising)

    def _touch(self) -> float:
        now = self._clock()
        self._state.updated_s = now
        return now

    def on_position_velocity(self, pv: Any, _ud: Any = None) -> None:
        try:
            pos = np.array([pv.position.north_m, pv.position.east_m, pv.position.down_m], dtype=np.float64)
            vel = np.array([pv.velocity.north_m_s, pv.velocity.east_m_s, pv.velocity.down_m_s], dtype=np.float64)
        except (AttributeError, TypeError, ValueError):
            self.drop("bad_values")
            return
        with self._lock:
            self._state.position_s = self._touch()
            self._state.local_pos, self._state.vel = pos, vel

    def on_attitude(self, att: Any, _ud: Any = None) -> None:
        try:
            yaw = math.remainder(math.radians(float(att.yaw_deg)), 2.0 * math.pi)
        except (AttributeError, TypeError, ValueError):
            self.drop("bad_values")
            return
        with self._lock:
            self._touch()
            self._state.yaw_rad = yaw

    def on_flight_mode(self, mode: Any, _ud: Any = None) -> None:
        mine = flight_mode(mode)
        with self._lock:
            self._touch()
            self._state.mode = mine

    def on_armed(self, armed: Any, _ud: Any = None) -> None:
        with self._lock:
            self._touch()
            self._state.armed = bool(armed)

    def on_landed_state(self, landed: Any, _ud: Any = None) -> None:
        try:
            state = LandedState(int(landed))  # MAVSDK's values are MAV_LANDED_STATE's
        except (TypeError, ValueError):
            self.drop("bad_values")
            return
        with self._lock:
            self._touch()
            self._state.landed = state

    def on_status_text(self, status: Any, _ud: Any = None) -> None:
        try:
            severity = status_severity(status.type)
            text = str(status.text).rstrip()
        except (AttributeError, TypeError, ValueError):
            self.drop("bad_values")
            return
        self.status_texts.append((self._clock(), severity, text))
        log.log(logging.WARNING if severity <= MAV_SEVERITY_WARNING else logging.INFO, "sysid %d says: %s",
                self.target_sysid, text)

    def on_heartbeat(self, message: Any, _ud: Any = None) -> None:
        if message.system_id != self.target_sysid or message.component_id != MAV_COMP_ID_AUTOPILOT1:
            return
        try:
            status = int(json.loads(message.fields_json)["system_status"])
        except (KeyError, TypeError, ValueError):
            self.drop("bad_values")
            return
        with self._lock:
            self._state.heartbeat_s = self._touch()
            self._state.system_status = status

    def on_param_value(self, message: Any, _ud: Any = None) -> None:
        if message.system_id != self.target_sysid or message.component_id != MAV_COMP_ID_AUTOPILOT1:
            return
        try:
            fields = json.loads(message.fields_json)
            name = mavlink_text(str(fields["param_id"]))
            # PX4 sends INT32 bytewise in the float field (MAV_PARAM_TYPE_INT32).
            value = decode_param_value(int(fields["param_type"]), float(fields["param_value"]))
        except (KeyError, TypeError, ValueError, struct.error, OverflowError):
            self.drop("bad_values")
            return
        with self._lock:
            self._param_echoes[name] = (value, self._clock())
            self._param_echo.notify_all()

    def on_command_ack(self, message: Any, _ud: Any = None) -> None:
        if message.system_id != self.target_sysid or message.component_id != MAV_COMP_ID_AUTOPILOT1:
            return
        try:
            ack = json.loads(message.fields_json)
            target = (int(ack.get("target_system", 0)), int(ack.get("target_component", 0)))
            entry = (int(ack["command"]), int(ack["result"]))
        except (KeyError, TypeError, ValueError):
            self.drop("bad_values")
            return
        if target[0] not in (0, self.source_sysid) or target[1] not in (0, self.source_compid):
            self.drop("ack_not_for_us")
            return
        with self._lock:
            self._state.acks.append((self._clock(), *entry))

    def on_origin(self, result: Any, origin: Any) -> CommandResult:
        """Telemetry ``get_gps_global_origin``'s answer: set the frame map from it."""
        outcome = telemetry_result(result)
        if outcome is not CommandResult.ACCEPTED:
            return outcome
        try:
            point = GeodeticPoint(float(origin.latitude_deg), float(origin.longitude_deg), float(origin.altitude_m))
        except (AttributeError, TypeError, ValueError):
            self.drop("bad_values")
            return CommandResult.FAILED
        frame_map = LocalFrameMap(point, self.mission_origin)
        with self._lock:
            old = self._state.frame_map
            self._state.frame_map = frame_map
        if old is None or old.vehicle_origin != point:
            log.info("sysid %d: local origin %.7f, %.7f, %.2f m (GPS_GLOBAL_ORIGIN) is at mission NED %s",
                     self.target_sysid, point.lat_deg, point.lon_deg, point.alt_m,
                     np.round(frame_map.to_mission(np.zeros(3)), 3))
        return CommandResult.ACCEPTED

    # ---- parameter echoes (the link's thread)

    def wait_param_echo(self, name: str, value: float, since_s: float, timeout_s: float) -> bool:
        """True once PX4 has sent PARAM_VALUE ``name`` = ``value`` after ``since_s`` (clock s)."""
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while True:
                echo = self._param_echoes.get(name)
                if echo is not None and echo[1] >= since_s and echo[0] == value:
                    return True
                left = deadline - time.monotonic()
                if left <= 0 or self._closing.is_set():
                    return False
                self._param_echo.wait(min(left, 0.1))
