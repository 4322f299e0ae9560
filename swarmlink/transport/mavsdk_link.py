"""The vehicle link over the native MAVSDK 4.x binding (``mavsdk``): one PX4 vehicle, one Mavsdk.

Owns: the MAVSDK instance, connection and system of one vehicle; the mapping of MAVSDK results
onto ``CommandResult``; MAVSDK telemetry in the mission frame; the setpoint encoding for
MAVSDK's ``MavlinkDirect`` plugin. This is the ONLY module in swarmlink that imports ``mavsdk``.
Selected with ``--backend mavsdk``; ``mavlink_link.MavlinkVehicleLink`` is the reference.

Rules:

1. Nothing blocks the caller. Operations return a ``CommandHandle`` at once and ``poll(now_s)``
   finishes it, on the caller's thread, once MAVSDK has answered. MAVSDK does its own I/O on
   its own threads and calls back on its callback thread; the link adds one thread of its own
   (started in the constructor, stopped in ``close``) for the few calls the binding only offers
   as blocking ones (the Param plugin, system discovery). No asyncio: ``mavsdk.asyncio`` in
   4.x is ``loop.run_in_executor(None, <blocking ctypes call>)`` over this same API, so an
   event loop would bring an executor's threads along and still block one per call, while
   the binding's ``*_async(callback)`` calls never block (STYLE §1: asyncio not mixed with
   threads).
2. We own the setpoint stream. MAVSDK's Offboard plugin is not used, because it re-sends the
   last setpoint every 50 ms from a timer of its own (``offboard_impl.cpp``: every ``set_*``
   does ``add_call_every(..., SEND_INTERVAL_S)``; only ``stop()`` or 3 s of non-OFFBOARD
   heartbeats end it; there is no switch). A setpoint goes out only when the caller's control
   step calls ``send_velocity_ned`` / ``send_body_velocity``: one SET_POSITION_TARGET_LOCAL_NED
   through ``MavlinkDirect.send_message``, encoded exactly as the pymavlink backend does. If
   the agent stops stepping, PX4's offboard-loss failsafe (COM_OBL_RC_ACT, set before arming)
   acts. OFFBOARD is requested with our own DO_SET_MODE through ``MavlinkDirect.send_command``
   (the Offboard plugin's ``start()`` refuses unless *it* holds a setpoint).
3. Frames: positions from Telemetry ``position_velocity_ned`` (LOCAL_POSITION_NED, about the
   vehicle's GPS_GLOBAL_ORIGIN from ``get_gps_global_origin``) are mapped into the mission
   frame with ``swarmlink.geo.LocalFrameMap``; velocities pass unchanged (both frames are NED).
4. Remote input never raises into the caller: a callback that cannot decode what it got counts
   it in ``drops``. Our own misuse (bad arguments, a closed link) raises.

Where it differs from the pymavlink backend (also see ``MavsdkVehicleLink``):

* Identity: as the pymavlink backend, the vehicle's sysid with compid 191
  (MAV_COMP_ID_ONBOARD_COMPUTER), so agents on one network are told apart; MAVSDK's heartbeats
  still say type GCS.
* Retries and ACK matching are MAVSDK's (0.5 s x 4 for commands, 6 sends for parameters);
  ``CommandHandle.sends`` is 1 once the request was handed to MAVSDK.
* MAVSDK folds DENIED and TEMPORARILY_REJECTED into COMMAND_DENIED; the link tells them apart
  by the COMMAND_ACK it also sees (``MavlinkDirect`` subscription), falling back to DENIED.
* MAVSDK's ``arm()`` first switches MISSION/RTL to Hold; its ``hold()`` and our DO_SET_MODE get
  PX4's first ACK as the answer (as the pymavlink backend); the second lands in
  ``followup_result`` when the link sees it.
"""

from __future__ import annotations

import json
import logging
import math
import queue
import struct
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Sequence
from concurrent.futures import Future, InvalidStateError
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any

import numpy as np
from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.exceptions import ConnectionError as MavsdkConnectionError  # not the builtin one
from mavsdk.plugins.action import Action, ActionResult
from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkDirectResult, MavlinkMessage
from mavsdk.plugins.param import Param, ParamError, ParamResult
from mavsdk.plugins.telemetry import FlightMode as MavsdkFlightMode
from mavsdk.plugins.telemetry import Telemetry, TelemetryResult

from swarmlink.errors import VehicleLinkError, VehicleTimeoutError
from swarmlink.geo import GeodeticPoint, LocalFrameMap, Vec3
from swarmlink.transport.vehicle_link import (
    BODY_VELOCITY_TYPE_MASK,
    FORCE_DISARM_MAGIC,
    NED_VELOCITY_TYPE_MASK,
    OFFBOARD_LOSS_ACTIONS,
    CommandHandle,
    CommandResult,
    FlightMode,
    LandedState,
    MAV_RESULTS,
    MavlinkEndpoint,
    TelemetryState,
    poll_until_done,
    VehicleTelemetry,
)

__all__ = ["MavsdkVehicleLink", "mavsdk_url"]

log = logging.getLogger(__name__)

#: MAVSDK declares a system lost after 3 s without HEARTBEAT; so do we.
HEARTBEAT_LOST_S = 3.0
#: A setpoint younger than this lets ``start_offboard`` ask for OFFBOARD (as mavlink_link).
SETPOINT_FRESH_S = 0.5
#: PX4's second DO_SET_MODE ACK (the commander's verdict) comes within a few ms
#: (docs/px4-facts.md §14).
SET_MODE_FOLLOWUP_S = 0.5
#: How long a COMMAND_DENIED waits for the raw COMMAND_ACK that says which kind it was.
DENIED_DETAIL_WAIT_S = 0.25
#: Ask again for GPS_GLOBAL_ORIGIN this often while it is unknown.
ORIGIN_RETRY_S = 1.0
#: How long ``close`` waits for a blocking MAVSDK call on the link's thread (a parameter
#: timeout is 6 sends of 0.5 s in MAVSDK).
CLOSE_JOIN_S = 5.0

# MAVLink numbers we send (common.xml), named once here; this module has no dialect.
_MAV_FRAME_LOCAL_NED = 1
_MAV_FRAME_BODY_NED = 8
_MAV_CMD_NAV_TAKEOFF = 22
_MAV_CMD_COMPONENT_ARM_DISARM = 400
_MAV_CMD_NAV_LAND = 21
_MAV_CMD_DO_SET_MODE = 176
_MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
_PX4_MAIN_OFFBOARD = 6
_AUTOPILOT_COMPID = 1
_ONBOARD_COMPUTER_COMPID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
PARAM_ECHO_TIMEOUT_S = 3.0
"""How long a parameter write waits for PX4's PARAM_VALUE echo after MAVSDK returns."""

_MODES = {MavsdkFlightMode.RETURN_TO_LAUNCH: FlightMode.RTL, MavsdkFlightMode.FOLLOW_ME: FlightMode.FOLLOW_TARGET}


def mavsdk_url(endpoint: MavlinkEndpoint) -> str:
    """MAVSDK's spelling of an endpoint: ``udpin://HOST:PORT`` (bind) / ``udpout://HOST:PORT``."""
    return endpoint.url


def _action_result(result: Any) -> CommandResult:
    """ActionResult -> CommandResult; COMMAND_DENIED* become DENIED (refined later from the ACK)."""
    if result == ActionResult.SUCCESS:
        return CommandResult.ACCEPTED
    if result in (ActionResult.COMMAND_DENIED, ActionResult.COMMAND_DENIED_LANDED_STATE_UNKNOWN,
                  ActionResult.COMMAND_DENIED_NOT_LANDED):
        return CommandResult.DENIED
    if result == ActionResult.TIMEOUT:
        return CommandResult.TIMEOUT
    if result == ActionResult.UNSUPPORTED:
        return CommandResult.UNSUPPORTED
    return CommandResult.FAILED


def _telemetry_result(result: Any) -> CommandResult:
    if result == TelemetryResult.SUCCESS:
        return CommandResult.ACCEPTED
    if result == TelemetryResult.COMMAND_DENIED:
        return CommandResult.DENIED
    if result == TelemetryResult.TIMEOUT:
        return CommandResult.TIMEOUT
    if result == TelemetryResult.UNSUPPORTED:
        return CommandResult.UNSUPPORTED
    return CommandResult.FAILED


def _param_result(result: Any) -> CommandResult:
    if result == ParamResult.SUCCESS:
        return CommandResult.ACCEPTED
    if result == ParamResult.TIMEOUT:
        return CommandResult.TIMEOUT
    return CommandResult.FAILED


#: What a finished operation carries from MAVSDK's threads to ``poll``: result and a value.
_Outcome = tuple[CommandResult, float | None]


@dataclass
class _Pending:
    handle: CommandHandle
    future: Future[_Outcome]
    command_id: int | None = None
    """The MAV_CMD MAVSDK sends, to find its COMMAND_ACK (DENIED detail, DO_SET_MODE follow-up)."""
    sent_s: float = math.inf
    """Clock time the request was handed to MAVSDK (ACKs before it belong to something else)."""
    done_s: float | None = None
    """Clock time ``poll`` first saw the future done."""


@dataclass
class _State(TelemetryState):
    """What MAVSDK's callbacks wrote; read and written only under ``MavsdkVehicleLink._lock``."""

    acks: deque[tuple[float, int, int]] = field(default_factory=lambda: deque(maxlen=64))
    """Recent COMMAND_ACKs for us: (clock time, command, MAV_RESULT)."""


class MavsdkVehicleLink:
    """One PX4 vehicle over the native MAVSDK 4.x binding; the ``VehicleLink`` interface.

    MAVSDK plugins used: Action (arm, disarm, takeoff to MIS_TAKEOFF_ALT, land, hold), Param
    (COM_OBL_RC_ACT and other parameters), Telemetry (position_velocity_ned, attitude_euler,
    flight_mode, armed, landed_state, status_text, get_gps_global_origin, stream rates) and
    MavlinkDirect (our setpoints, DO_SET_MODE OFFBOARD, NAV_TAKEOFF to an AMSL altitude, and
    the HEARTBEAT / COMMAND_ACK messages MAVSDK's plugins do not expose). Not Offboard: see
    rule 2 of the module docstring.

    Threads: MAVSDK's own (I/O, timers, one callback thread) plus one of the link's, which
    discovers the vehicle and runs the blocking calls in order. Operations are queued to it,
    so they also wait for the vehicle to be discovered, and ``arm`` waits for COM_OBL_RC_ACT.
    Callbacks only write the lock-guarded state; ``telemetry`` snapshots it.

    Args:
        endpoint: ``udpin`` binds HOST:PORT (PX4 sends there); ``udpout`` sends to HOST:PORT.
        target_sysid: the vehicle's MAVLink system id; MAVSDK may see others on the same
            connection, the link uses only this one.
        mission_origin: (lat_deg, lon_deg, alt_m AMSL) of the mission frame.
        clock: monotonic seconds. Also called from MAVSDK's callback thread to time-stamp
            telemetry, so it must be thread-safe (``time.monotonic`` is).
        offboard_loss: ``failsafe.offboard_loss``, set as COM_OBL_RC_ACT before arming.

    Raises:
        ValueError: a bad sysid, origin or offboard_loss.
        VehicleLinkError: MAVSDK cannot open the connection (e.g. the port is taken).
    """

    def __init__(
        self,
        endpoint: MavlinkEndpoint,
        target_sysid: int,
        *,
        mission_origin: tuple[float, float, float],
        clock: Callable[[], float] = time.monotonic,
        offboard_loss: str = "hold",
    ) -> None:
        if not 1 <= target_sysid <= 254:
            raise ValueError(f"target_sysid must be 1..254; got {target_sysid}")
        if offboard_loss not in OFFBOARD_LOSS_ACTIONS:
            raise ValueError(f"offboard_loss must be one of {sorted(OFFBOARD_LOSS_ACTIONS)}; got {offboard_loss!r}")
        self.endpoint = endpoint
        self.target_sysid = target_sysid
        self.offboard_loss = offboard_loss
        self.mission_origin = GeodeticPoint(*mission_origin)
        self._clock = clock
        self._boot_s = clock()
        self._lock = threading.Lock()
        self._state = _State()
        self.drops: Counter[str] = Counter()
        """Input that could not be used, or setpoints not sent, by reason."""
        self._drops_lock = threading.Lock()
        self.status_texts: deque[tuple[float, int, str]] = deque(maxlen=50)
        """Recent STATUSTEXTs: (clock time [s], MAV_SEVERITY, text)."""
        self.params: dict[str, float] = {}
        """Every parameter value the link set or read: name -> value."""
        self.setpoints_sent = 0
        self.last_setpoint_s = -math.inf
        self._streaming = False
        self._closed = False
        self._link_up = False
        self._pending: list[_Pending] = []
        self._followups: list[tuple[_Pending, float]] = []
        self._failsafe: CommandHandle | None = None
        self._param_echoes: dict[str, tuple[float, float]] = {}
        """PX4's last PARAM_VALUE per name: (value, clock time [s])."""
        self._param_echo = threading.Condition(self._lock)
        self._failsafe_future: Future[_Outcome] | None = None
        self._origin_asked_s = -math.inf
        self._origin_inflight = False

        self._configuration = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        # The vehicle's companion, as the pymavlink backend: (target sysid, 191) instead of
        # MAVSDK's 245/190, which every MAVSDK agent on one network would share.
        self._configuration.system_id = target_sysid
        self._configuration.component_id = _ONBOARD_COMPUTER_COMPID
        self.source_sysid = int(self._configuration.system_id)
        self.source_compid = int(self._configuration.component_id)
        self._sdk = Mavsdk(self._configuration)
        try:
            self._sdk.add_any_connection_with_handle(mavsdk_url(endpoint))
        except MavsdkConnectionError as exc:
            self._sdk.destroy()
            self._configuration.destroy()
            raise VehicleLinkError(f"cannot open {endpoint} for sysid {target_sysid}: {exc}") from exc
        # Written once by the link's thread before ``_attached`` is set; read after it.
        self._system: Any = None
        self._action: Any = None
        self._param: Any = None
        self._telemetry: Any = None
        self._direct: Any = None
        self._attached = threading.Event()
        self._new_system = threading.Event()
        self._closing = threading.Event()
        self._sdk.subscribe_on_new_system(lambda _ud: self._new_system.set())
        self._jobs: queue.SimpleQueue[Callable[[], None] | None] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run_jobs, name=f"swarmlink-mavsdk-{target_sysid}",
                                        daemon=True)
        self._thread.start()
        self._jobs.put(self._attach)

    # ---- lifecycle

    def __enter__(self) -> MavsdkVehicleLink:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        """Send one zero-velocity setpoint if we were streaming, then shut MAVSDK down.

        The vehicle is left in OFFBOARD, as the pymavlink backend leaves it: no ``hold()``,
        since a hold commanded at exit would hide a dead agent from PX4. With no further
        setpoints PX4's offboard-loss failsafe (COM_OBL_RC_ACT, default here Hold) takes over
        after COM_OF_LOSS_T. Operations still pending finish CANCELLED.
        """
        if self._closed:
            return
        if self._streaming:
            self.send_velocity_ned(np.zeros(3))
        self._closed = True
        self._closing.set()
        self._jobs.put(None)
        self._thread.join(CLOSE_JOIN_S)
        if self._thread.is_alive():
            log.warning("sysid %d: a blocking MAVSDK call outlived close() by %.1f s", self.target_sysid,
                        CLOSE_JOIN_S)
        for p in self._pending:
            p.future.cancel()
            p.handle._finish(CommandResult.CANCELLED)
        self._pending.clear()
        # Unsubscribes every callback (waiting for one that runs), then stops MAVSDK's threads.
        self._sdk.destroy()
        self._configuration.destroy()

    def link_up(self, now_s: float) -> bool:
        """A HEARTBEAT from the autopilot arrived within the last ``HEARTBEAT_LOST_S``."""
        with self._lock:
            return now_s - self._state.heartbeat_s < HEARTBEAT_LOST_S

    @property
    def attached(self) -> bool:
        """MAVSDK has discovered the vehicle and the link's plugins exist."""
        return self._attached.is_set()

    @property
    def telemetry(self) -> VehicleTelemetry:
        with self._lock:
            s = _State(**vars(self._state))  # a shallow copy; the arrays are replaced, never mutated
        return s.snapshot()

    @property
    def frame_map(self) -> LocalFrameMap | None:
        """The vehicle-local -> mission frame mapping, once the origin is known."""
        with self._lock:
            return self._state.frame_map

    # ---- the loop

    def poll(self, now_s: float) -> None:
        """Finish the handles MAVSDK has answered; ask again for a missing origin. Never blocks."""
        if self._closed:
            raise VehicleLinkError(f"link to sysid {self.target_sysid} on {self.endpoint} is closed")
        up = self.link_up(now_s)
        if up != self._link_up:
            self._link_up = up
            if up:
                log.info("sysid %d: link up on %s (MAVSDK)", self.target_sysid, self.endpoint)
            else:
                log.warning("sysid %d: no HEARTBEAT for %.1f s, link down", self.target_sysid, HEARTBEAT_LOST_S)
        if (self._attached.is_set() and self.frame_map is None and not self._origin_inflight
                and now_s - self._origin_asked_s >= ORIGIN_RETRY_S):
            self.request_origin()
        with self._lock:
            acks = list(self._state.acks)
        still: list[_Pending] = []
        for p in self._pending:
            if not p.future.done():
                still.append(p)
                continue
            if p.done_s is None:
                p.done_s = now_s
            result, value = p.future.result()
            if result is CommandResult.DENIED and p.command_id is not None:
                raw = [r for t, c, r in acks if c == p.command_id and t >= p.sent_s]
                if raw:
                    result = MAV_RESULTS.get(raw[0], CommandResult.DENIED)
                elif now_s - p.done_s < DENIED_DETAIL_WAIT_S:
                    still.append(p)  # the COMMAND_ACK itself may still be on MAVSDK's callback queue
                    continue
            p.handle.value = value
            p.handle._finish(result)
            if result is not CommandResult.ACCEPTED:
                log.warning("sysid %d: %s -> %s", self.target_sysid, p.handle.description, result.value)
            if p.command_id == _MAV_CMD_DO_SET_MODE and result is CommandResult.ACCEPTED:
                self._followups.append((p, now_s + SET_MODE_FOLLOWUP_S))
        self._pending = still
        waiting: list[tuple[_Pending, float]] = []
        for p, until_s in self._followups:
            raw = [r for t, c, r in acks if c == _MAV_CMD_DO_SET_MODE and t >= p.sent_s]
            if len(raw) >= 2:
                # PX4 ACKs DO_SET_MODE twice: the receiver at once, then the commander's verdict.
                p.handle.followup_result = MAV_RESULTS.get(raw[1], CommandResult.FAILED)
                if p.handle.followup_result is not CommandResult.ACCEPTED:
                    log.warning("sysid %d: %s: first ACK ACCEPTED, commander then said %s", self.target_sysid,
                                p.handle.description, p.handle.followup_result.value)
            elif now_s < until_s:
                waiting.append((p, until_s))
        self._followups = waiting

    # ---- the link's thread

    def _run_jobs(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None or self._closing.is_set():
                return
            try:
                job()
            except Exception:  # noqa: BLE001 - a MAVSDK surprise must not kill the link's thread
                log.exception("sysid %d: MAVSDK call failed", self.target_sysid)

    def _attach(self) -> None:
        """Wait (on the link's thread) for the autopilot ``target_sysid``; make the plugins."""
        system = None
        while system is None:
            for candidate in self._sdk.get_systems():
                if candidate.get_system_id() == self.target_sysid and candidate.has_autopilot():
                    system = candidate
                    break
            else:
                self._new_system.wait(0.1)
                self._new_system.clear()
                if self._closing.is_set():
                    return
        self._system = system  # keeps the System wrapper (and so its plugins) alive
        self._action = Action(system)
        self._param = Param(system)
        self._telemetry = Telemetry(system)
        self._direct = MavlinkDirect(system)
        t = self._telemetry
        t.subscribe_position_velocity_ned(self._on_position_velocity)
        t.subscribe_attitude_euler(self._on_attitude)
        t.subscribe_flight_mode(self._on_flight_mode)
        t.subscribe_armed(self._on_armed)
        t.subscribe_landed_state(self._on_landed_state)
        t.subscribe_status_text(self._on_status_text)
        self._direct.subscribe_message("HEARTBEAT", self._on_heartbeat)
        self._direct.subscribe_message("COMMAND_ACK", self._on_command_ack)
        self._direct.subscribe_message("PARAM_VALUE", self._on_param_value)
        self._attached.set()
        log.info("sysid %d: MAVSDK discovered the autopilot on %s", self.target_sysid, self.endpoint)

    # ---- MAVSDK callbacks (MAVSDK's callback thread: no MAVSDK calls, no raising)

    def _drop(self, reason: str) -> None:
        with self._drops_lock:  # counted from the callback thread and the caller's
            self.drops[reason] += 1

    def _touch(self) -> float:
        now = self._clock()
        self._state.updated_s = now
        return now

    def _on_position_velocity(self, pv: Any, _ud: Any = None) -> None:
        try:
            pos = np.array([pv.position.north_m, pv.position.east_m, pv.position.down_m], dtype=np.float64)
            vel = np.array([pv.velocity.north_m_s, pv.velocity.east_m_s, pv.velocity.down_m_s], dtype=np.float64)
        except (AttributeError, TypeError, ValueError):
            self._drop("bad_values")
            return
        with self._lock:
            self._state.position_s = self._touch()
            self._state.local_pos, self._state.vel = pos, vel

    def _on_attitude(self, att: Any, _ud: Any = None) -> None:
        try:
            yaw = math.remainder(math.radians(float(att.yaw_deg)), 2.0 * math.pi)
        except (AttributeError, TypeError, ValueError):
            self._drop("bad_values")
            return
        with self._lock:
            self._touch()
            self._state.yaw_rad = yaw

    def _on_flight_mode(self, mode: Any, _ud: Any = None) -> None:
        try:
            mine = _MODES.get(mode) or FlightMode[MavsdkFlightMode(mode).name]
        except (KeyError, ValueError):
            mine = FlightMode.UNKNOWN
        with self._lock:
            self._touch()
            self._state.mode = mine

    def _on_armed(self, armed: Any, _ud: Any = None) -> None:
        with self._lock:
            self._touch()
            self._state.armed = bool(armed)

    def _on_landed_state(self, landed: Any, _ud: Any = None) -> None:
        try:
            state = LandedState(int(landed))  # MAVSDK's values are MAV_LANDED_STATE's
        except (TypeError, ValueError):
            self._drop("bad_values")
            return
        with self._lock:
            self._touch()
            self._state.landed = state

    def _on_status_text(self, status: Any, _ud: Any = None) -> None:
        try:
            severity = 7 - int(status.type)  # MAVSDK counts DEBUG 0 .. EMERGENCY 7, MAV_SEVERITY the reverse
            text = str(status.text).rstrip()
        except (AttributeError, TypeError, ValueError):
            self._drop("bad_values")
            return
        self.status_texts.append((self._clock(), severity, text))
        log.log(logging.WARNING if severity <= 4 else logging.INFO, "sysid %d says: %s", self.target_sysid, text)

    def _on_heartbeat(self, message: Any, _ud: Any = None) -> None:
        if message.system_id != self.target_sysid or message.component_id != _AUTOPILOT_COMPID:
            return
        try:
            status = int(json.loads(message.fields_json)["system_status"])
        except (KeyError, TypeError, ValueError):
            self._drop("bad_values")
            return
        with self._lock:
            self._state.heartbeat_s = self._touch()
            self._state.system_status = status

    def _on_param_value(self, message: Any, _ud: Any = None) -> None:
        if message.system_id != self.target_sysid or message.component_id != _AUTOPILOT_COMPID:
            return
        try:
            fields = json.loads(message.fields_json)
            name = str(fields["param_id"]).rstrip("\x00")
            raw = float(fields["param_value"])
            # PX4 sends INT32 bytewise in the float field (MAV_PARAM_TYPE_INT32 = 6).
            value = (float(struct.unpack("<i", struct.pack("<f", raw))[0])
                     if int(fields["param_type"]) == 6 else raw)
        except (KeyError, TypeError, ValueError, struct.error, OverflowError):
            self._drop("bad_values")
            return
        with self._lock:
            self._param_echoes[name] = (value, self._clock())
            self._param_echo.notify_all()

    def wait_param_echo(self, name: str, value: float, since_s: float, timeout_s: float) -> bool:
        """True once PX4 has sent PARAM_VALUE ``name`` = ``value`` after ``since_s`` (clock s)."""
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while True:
                echo = self._param_echoes.get(name)
                if echo is not None and echo[1] >= since_s and echo[0] == value:
                    return True
                left = deadline - time.monotonic()
                if left <= 0 or self._closed:
                    return False
                self._param_echo.wait(min(left, 0.1))

    def _on_command_ack(self, message: Any, _ud: Any = None) -> None:
        if message.system_id != self.target_sysid or message.component_id != _AUTOPILOT_COMPID:
            return
        try:
            ack = json.loads(message.fields_json)
            target = (int(ack.get("target_system", 0)), int(ack.get("target_component", 0)))
            entry = (int(ack["command"]), int(ack["result"]))
        except (KeyError, TypeError, ValueError):
            self._drop("bad_values")
            return
        if target[0] not in (0, self.source_sysid) or target[1] not in (0, self.source_compid):
            self._drop("ack_not_for_us")
            return
        with self._lock:
            self._state.acks.append((self._clock(), *entry))

    def _on_origin(self, result: Any, origin: Any, _ud: Any = None) -> CommandResult:
        self._origin_inflight = False
        outcome = _telemetry_result(result)
        if outcome is not CommandResult.ACCEPTED:
            return outcome
        try:
            point = GeodeticPoint(float(origin.latitude_deg), float(origin.longitude_deg), float(origin.altitude_m))
        except (AttributeError, TypeError, ValueError):
            self._drop("bad_values")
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

    # ---- operations (each returns at once)

    def _submit(self, description: str, start: Callable[[Callable[[_Outcome], None]], None], *,
                command_id: int | None = None, after: Future[_Outcome] | None = None) -> CommandHandle:
        return self._submit_pending(description, start, command_id=command_id, after=after).handle

    def _submit_pending(self, description: str, start: Callable[[Callable[[_Outcome], None]], None], *,
                        command_id: int | None = None, after: Future[_Outcome] | None = None) -> _Pending:
        """Queue ``start(done)`` to the link's thread; ``done(outcome)`` (any thread) ends it.

        ``after``: start only once that operation was ACCEPTED, otherwise end with its result.
        """
        handle = CommandHandle(description)
        pending = _Pending(handle, Future(), command_id)
        self._pending.append(pending)

        def done(outcome: _Outcome) -> None:
            try:
                pending.future.set_result(outcome)
            except InvalidStateError:
                pass  # cancelled by close()

        def job() -> None:
            if after is not None:
                first = after.result(timeout=0) if after.done() else (CommandResult.CANCELLED, None)
                if first[0] is not CommandResult.ACCEPTED:
                    done((first[0], None))
                    return
            if not self._attached.is_set():
                done((CommandResult.CANCELLED, None))  # closed before the vehicle was found
                return
            pending.sent_s = self._clock()
            handle.sends = 1
            try:
                start(done)
            except Exception:  # noqa: BLE001 - the binding raises plain errors for null handles etc.
                log.exception("sysid %d: %s failed in MAVSDK", self.target_sysid, description)
                done((CommandResult.FAILED, None))

        self._jobs.put(job)
        return pending

    def _action_op(self, description: str, method: str, command_id: int | None = None,
                   after: Future[_Outcome] | None = None) -> CommandHandle:
        def start(done: Callable[[_Outcome], None]) -> None:
            getattr(self._action, method)(lambda result, _ud=None: done((_action_result(result), None)))
        return self._submit(description, start, command_id=command_id, after=after)

    def _direct_command(self, description: str, command_id: int, params: Sequence[float],
                        after: Future[_Outcome] | None = None) -> CommandHandle:
        """COMMAND_LONG through MavlinkDirect (MAVSDK's retries); unused params go as NaN."""
        p: list[float | None] = [None if math.isnan(x) else float(x) for x in params]
        p += [None] * (7 - len(p))  # JSON null: MavlinkDirect writes NaN into a float field
        fields = {"target_system": self.target_sysid, "target_component": _AUTOPILOT_COMPID,
                  "command": command_id, "confirmation": 0, **{f"param{i + 1}": v for i, v in enumerate(p)}}
        message = MavlinkMessage("COMMAND_LONG", 0, 0, self.target_sysid, _AUTOPILOT_COMPID, json.dumps(fields))

        def on_ack(result: Any, ack: Any, _ud: Any = None) -> _Outcome:
            if result == MavlinkDirectResult.TIMEOUT:
                return (CommandResult.TIMEOUT, None)
            if result != MavlinkDirectResult.SUCCESS:
                return (CommandResult.FAILED, None)
            try:
                return (MAV_RESULTS.get(int(json.loads(ack.fields_json)["result"]), CommandResult.FAILED), None)
            except (KeyError, TypeError, ValueError):
                self._drop("bad_values")
                return (CommandResult.FAILED, None)

        def start(done: Callable[[_Outcome], None]) -> None:
            self._direct.send_command_async(message, lambda r, ack, _ud=None: done(on_ack(r, ack)))
        return self._submit(description, start, command_id=command_id, after=after)

    def set_param(self, name: str, value: int | float) -> CommandHandle:
        """PARAM_SET through MAVSDK (``set_param_int`` for an ``int``, ``set_param_float`` else).

        MAVSDK confirms the echo; ``value`` holds what was set. TIMEOUT when PX4 stays silent
        (unknown name), FAILED for the other Param errors (e.g. a wrong type).
        """
        return self._set_param(name, value).handle

    def _set_param(self, name: str, value: int | float) -> _Pending:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise TypeError(f"parameter {name} value must be int or float; got {value!r}")
        if not name or len(name) > 16 or not name.isascii():
            raise ValueError(f"parameter name must be 1..16 ASCII characters; got {name!r}")
        if isinstance(value, float) and not math.isfinite(value):
            raise ValueError(f"parameter {name} value must be finite; got {value}")

        def start(done: Callable[[_Outcome], None]) -> None:
            asked_s = self._clock()
            try:  # blocking in the 4.1 binding (no *_async), hence on the link's thread
                if isinstance(value, int):
                    self._param.set_param_int(name, value)
                else:
                    self._param.set_param_float(name, value)
            except ParamError as exc:
                done((_param_result(exc.result), None))
                return
            # MAVSDK may report success before PX4 has answered (from its cache): only PX4's
            # own PARAM_VALUE with the new value says it took it.
            want = float(value) if isinstance(value, int) else float(np.float32(value))
            if not self.wait_param_echo(name, want, asked_s, PARAM_ECHO_TIMEOUT_S):
                done((CommandResult.TIMEOUT, None))
                return
            self.params[name] = float(value)
            done((CommandResult.ACCEPTED, float(value)))
        return self._submit_pending(f"PARAM_SET {name}={value}", start)

    def read_param(self, name: str) -> CommandHandle:
        """Read a parameter (INT32 first, then REAL32); the handle's ``value`` holds it."""
        if not name or len(name) > 16 or not name.isascii():
            raise ValueError(f"parameter name must be 1..16 ASCII characters; got {name!r}")

        def start(done: Callable[[_Outcome], None]) -> None:
            try:
                got = float(self._param.get_param_int(name))
            except ParamError as exc:
                if exc.result != ParamResult.WRONG_TYPE:
                    done((_param_result(exc.result), None))
                    return
                try:
                    got = float(self._param.get_param_float(name))
                except ParamError as exc2:
                    done((_param_result(exc2.result), None))
                    return
            self.params[name] = got
            done((CommandResult.ACCEPTED, got))
        return self._submit(f"PARAM_REQUEST_READ {name}", start)

    def request_origin(self) -> CommandHandle:
        """Telemetry ``get_gps_global_origin`` (REQUEST_MESSAGE 49); sets the frame map."""
        self._origin_inflight = True
        self._origin_asked_s = self._clock()

        def start(done: Callable[[_Outcome], None]) -> None:
            self._telemetry.get_gps_global_origin_async(
                lambda result, origin, _ud=None: done((self._on_origin(result, origin), None)))

        return self._submit("GPS_GLOBAL_ORIGIN", start)

    def request_message_intervals(self) -> CommandHandle:
        """Stream rates and the origin (composite handle), as the pymavlink backend asks them.

        position_velocity_ned 30 Hz (LOCAL_POSITION_NED), attitude_euler 20 Hz (ATTITUDE),
        landed_state 2 Hz (EXTENDED_SYS_STATE), and ``get_gps_global_origin``.
        """
        def rate(method: str, rate_hz: float) -> CommandHandle:
            def start(done: Callable[[_Outcome], None]) -> None:
                getattr(self._telemetry, method)(rate_hz, lambda r, _ud=None: done((_telemetry_result(r), None)))
            return self._submit(f"{method}({rate_hz:g})", start)

        parts = [rate("set_rate_position_velocity_ned_async", 30.0), rate("set_rate_attitude_euler_async", 20.0),
                 rate("set_rate_landed_state_async", 2.0), self.request_origin()]
        return CommandHandle("stream rates and origin", parts)

    def configure_failsafe(self) -> CommandHandle:
        """Set COM_OBL_RC_ACT from ``offboard_loss`` (once; later calls return the same handle).

        PX4's default (0, Position) cannot run without RC and ends in RTL, which would fly a
        vehicle whose agent died straight home through the formation.
        """
        if self._failsafe is None or (self._failsafe.done and not self._failsafe.ok):
            pending = self._set_param("COM_OBL_RC_ACT", OFFBOARD_LOSS_ACTIONS[self.offboard_loss])
            self._failsafe, self._failsafe_future = pending.handle, pending.future
        return self._failsafe

    def arm(self) -> CommandHandle:
        """Action ``arm`` (400, p1 = 1), after COM_OBL_RC_ACT is confirmed (set first if needed)."""
        self.configure_failsafe()
        return self._action_op("arm (COMPONENT_ARM_DISARM 1)", "arm_async", _MAV_CMD_COMPONENT_ARM_DISARM,
                               after=self._failsafe_future)

    def disarm(self, force: bool = False) -> CommandHandle:
        """Action ``disarm`` (400, p1 = 0); PX4 refuses in the air (TEMPORARILY_REJECTED).
        ``force``: our own COMMAND_LONG with p2 = 21196 (Action has no forced disarm)."""
        if force:
            return self._direct_command("disarm (forced, COMPONENT_ARM_DISARM 0 21196)",
                                        _MAV_CMD_COMPONENT_ARM_DISARM, (0.0, float(FORCE_DISARM_MAGIC)))
        return self._action_op("disarm (COMPONENT_ARM_DISARM 0)", "disarm_async", _MAV_CMD_COMPONENT_ARM_DISARM)

    def takeoff(self, alt_amsl_m: float | None = None) -> CommandHandle:
        """Take off: None -> Action ``takeoff`` (NAV_TAKEOFF, all NaN: MIS_TAKEOFF_ALT above the
        vehicle); an altitude [m AMSL] -> NAV_TAKEOFF with param7 = it (MavlinkDirect), since
        Action only knows the relative MIS_TAKEOFF_ALT.
        """
        if alt_amsl_m is None:
            return self._action_op("takeoff (NAV_TAKEOFF)", "takeoff_async", _MAV_CMD_NAV_TAKEOFF)
        alt = float(alt_amsl_m)
        if not math.isfinite(alt):
            raise ValueError(f"takeoff alt_amsl_m must be finite or None; got {alt_amsl_m}")
        nan = math.nan
        return self._direct_command(f"NAV_TAKEOFF to {alt:.2f} m AMSL", _MAV_CMD_NAV_TAKEOFF,
                                    (nan, nan, nan, nan, nan, nan, alt))

    def start_offboard(self, now_s: float | None = None) -> CommandHandle:
        """DO_SET_MODE OFFBOARD (main 6), only right after a setpoint (else NO_SETPOINT, unsent).

        Our own COMMAND_LONG through MavlinkDirect (MAVSDK's command retries), not Offboard
        ``start()``: that refuses with NO_SETPOINT_SET unless the Offboard plugin streams.
        """
        now = self._clock() if now_s is None else now_s
        if now - self.last_setpoint_s > SETPOINT_FRESH_S:
            handle = CommandHandle("DO_SET_MODE OFFBOARD")
            handle._finish(CommandResult.NO_SETPOINT)
            return handle
        # After COM_OBL_RC_ACT, also when taking over an airborne vehicle that was never armed
        # by us: PX4's default offboard-loss action would otherwise be RTL.
        self.configure_failsafe()
        return self._direct_command("DO_SET_MODE OFFBOARD", _MAV_CMD_DO_SET_MODE,
                                    (float(_MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(_PX4_MAIN_OFFBOARD), 0.0),
                                    after=self._failsafe_future)

    def hold(self) -> CommandHandle:
        """Action ``hold`` (DO_SET_MODE AUTO.LOITER); also how to leave offboard."""
        return self._action_op("hold (DO_SET_MODE HOLD)", "hold_async", _MAV_CMD_DO_SET_MODE)

    def land(self) -> CommandHandle:
        """Action ``land`` (NAV_LAND at the current position)."""
        return self._action_op("land (NAV_LAND)", "land_async", _MAV_CMD_NAV_LAND)

    # ---- setpoints (the caller's thread; MavlinkDirect.send_message only queues the frame)

    def send_velocity_ned(self, vel_mission_ned_m_s: Vec3) -> bool:
        """Send one velocity setpoint: (3,) [m/s; mission NED = vehicle local NED].

        SET_POSITION_TARGET_LOCAL_NED, MAV_FRAME_LOCAL_NED, ``NED_VELOCITY_TYPE_MASK`` (velocity,
        yaw_rate 0: hold heading), once; MAVSDK never repeats it. Call once per control step,
        at >= 2 Hz while in offboard.

        Returns:
            False if it could not be sent (vehicle not discovered yet, link closed, MAVSDK error).

        Raises:
            ValueError: not 3 finite numbers.
        """
        v = _finite3(vel_mission_ned_m_s, "vel_mission_ned_m_s")
        return self._send_setpoint(_MAV_FRAME_LOCAL_NED, NED_VELOCITY_TYPE_MASK, v, 0.0)

    def send_body_velocity(self, forward_m_s: float, vertical_m_s: float, yaw_rate_rad_s: float,
                           right_m_s: float = 0.0) -> bool:
        """Send one unicycle setpoint: forward speed [m/s], down speed [m/s], yaw rate [rad/s].

        MAV_FRAME_BODY_NED (PX4 rotates it by the current yaw), vx forward, vy ``right_m_s``
        (0 for a unicycle; the agent's velocity-bias correction may need some), vz, yaw_rate.
        """
        v = _finite3(np.array([forward_m_s, right_m_s, vertical_m_s]), "body velocity")
        if not math.isfinite(yaw_rate_rad_s):
            raise ValueError(f"yaw_rate_rad_s must be finite; got {yaw_rate_rad_s}")
        return self._send_setpoint(_MAV_FRAME_BODY_NED, BODY_VELOCITY_TYPE_MASK, v, float(yaw_rate_rad_s))

    def _send_setpoint(self, frame: int, type_mask: int, v: Vec3, yaw_rate: float) -> bool:
        if self._closed or not self._attached.is_set():
            self._drop("setpoint_unsent")
            return False
        now = self._clock()
        fields = {"time_boot_ms": int((now - self._boot_s) * 1000.0) & 0xFFFFFFFF,
                  "target_system": self.target_sysid, "target_component": _AUTOPILOT_COMPID,
                  "coordinate_frame": frame, "type_mask": type_mask,
                  "x": 0.0, "y": 0.0, "z": 0.0, "vx": float(v[0]), "vy": float(v[1]), "vz": float(v[2]),
                  "afx": 0.0, "afy": 0.0, "afz": 0.0, "yaw": 0.0, "yaw_rate": yaw_rate}
        message = MavlinkMessage("SET_POSITION_TARGET_LOCAL_NED", 0, 0, self.target_sysid, _AUTOPILOT_COMPID,
                                 json.dumps(fields))
        try:
            self._direct.send_message(message)
        except Exception:  # noqa: BLE001 - MavlinkDirectError or a destroyed plugin: count, don't raise
            self._drop("setpoint_unsent")
            return False
        self.setpoints_sent += 1
        self.last_setpoint_s = now
        self._streaming = True
        return True

    # ---- blocking helpers (tests, start-up)

    def wait_connected(self, timeout_s: float) -> VehicleTelemetry:
        """Poll until a HEARTBEAT from the autopilot and the vehicle's origin are known.

        Requests the stream rates and the origin once the vehicle is found (``poll`` asks again
        for the origin each second while it is missing).

        Raises:
            VehicleTimeoutError: "no HEARTBEAT from sysid 3 on udpin:127.0.0.1:14561 within 5.0 s"
                (or "no GPS_GLOBAL_ORIGIN ...").
        """
        deadline = self._clock() + timeout_s
        requested = False
        while True:
            now = self._clock()
            self.poll(now)
            t = self.telemetry
            if t.heartbeat_s > -math.inf:
                if t.origin_known:
                    return t
                if not requested and self._attached.is_set():
                    self.request_message_intervals()
                    requested = True
            if now >= deadline:
                what = "HEARTBEAT" if t.heartbeat_s == -math.inf else "GPS_GLOBAL_ORIGIN"
                raise VehicleTimeoutError(
                    f"no {what} from sysid {self.target_sysid} on {self.endpoint} within {timeout_s:.1f} s")
            time.sleep(0.005)

    def wait(self, handle: CommandHandle, timeout_s: float = 10.0) -> CommandResult:
        """Poll until ``handle`` is done; returns its result (TIMEOUT/FAILED are results).

        Raises:
            VehicleTimeoutError: the handle is still PENDING after ``timeout_s``.
        """
        return poll_until_done(self.poll, self._clock, handle, timeout_s, f"sysid {self.target_sysid}")


def _finite3(v: Vec3 | Sequence[float], what: str) -> Vec3:
    arr = np.asarray(v, dtype=np.float64)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be 3 finite numbers (north, east, down) [m/s]; got {v!r}")
    return arr
