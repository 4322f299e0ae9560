"""One simulated vehicle (``MockVehicle``): model state, parameters, links and bookkeeping.

Owns the vehicle's ``VehicleState`` and how it advances (``model.step`` up to the server's
clock; a command at its arrival, a setpoint at the last physics tick), its ``ParamStore``, the
telemetry snapshot (the state extrapolated to now, plus the estimator error with
``Kinematics.PX4``), what it says (STATUSTEXT, PX4 style, to the links that have a GCS), its
answers to REQUEST_MESSAGE, the command-retransmission cache, and the counts of dropped input,
logged at most once per ``DROP_LOG_INTERVAL_S``.

Must not: own sockets or timers (its ``Link``s and the ``MockServer`` do: it asks the server to
restart its physics timer), or decode messages (``handlers.py``, ``commands.py``). It uses
pymavlink only as a codec (no ``mavutil``) and imports nothing from ``swarmlink``; bad input is
counted with ``drop``, never raised.
"""

from __future__ import annotations

import logging
import math
import random
from collections import Counter
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import development as mavlink

from mock_vehicle import estimator, model
from mock_vehicle.model import Result, Severity, VehicleState
from mock_vehicle.params import ParamStore
from mock_vehicle.streams import REQUESTABLE_ONLY, Snapshot, TelemetryBuilder

if TYPE_CHECKING:
    from mock_vehicle.link import Link
    from mock_vehicle.server import MockServer, ServerConfig

__all__ = ["DROP_LOG_INTERVAL_S", "MockVehicle"]

#: The front end's one logger: these lines are logged as ``mock_vehicle.server``, like the loop's.
log = logging.getLogger("mock_vehicle.server")
M = mavlink

DROP_LOG_INTERVAL_S = 5.0
_PROTOCOL_VERSION_CRC_EXTRA = 217  # message 300 is missing from pymavlink 2.4.50's dialects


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
