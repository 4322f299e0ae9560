"""The vehicle link over the native MAVSDK 4.x binding (``mavsdk``): one PX4 vehicle, one Mavsdk.

Owns: the MAVSDK instance, connection and system of one vehicle, its plugins, the operations
(arm, takeoff, offboard, parameters, ...) and their results as ``poll`` finishes them, and the
setpoints sent through MAVSDK's ``MavlinkDirect`` plugin. This module and those below are the
ONLY ones in swarmlink that import ``mavsdk``; none of them loads pymavlink. Selected with
``--backend mavsdk``; ``mavlink_link.MavlinkVehicleLink`` is the reference.

Where the rest lives (this module re-exports every name it had, so no import changes):

- ``mavsdk_results.py``: MAVSDK's results, flight modes and status-text types in our terms,
  and the ``MavlinkMessage`` we hand ``MavlinkDirect``;
- ``mavsdk_jobs.py``: the link's own thread, its job queue and the operations in flight;
- ``mavsdk_telemetry.py``: MAVSDK's callbacks and the lock-guarded state they write;
- ``mavlink_codec.py``: the MAVLink encodings shared with the pymavlink backend (setpoint
  fields, PX4 modes, bytewise INT32 parameters, MAVLink numbers, timings);
- ``vehicle_link.py``: the interface and types both backends implement.

Rules:

1. Nothing blocks the caller. Operations return a ``CommandHandle`` at once and ``poll(now_s)``
   finishes it, on the caller's thread, once MAVSDK has answered. MAVSDK does its own I/O on
   its own threads and calls back on its callback thread; the link adds one thread of its own
   (started in the constructor, stopped in ``close``) for the few calls the binding only offers
   as blocking ones (the Param plugin, system discovery). No asyncio: ``mavsdk.asyncio`` in
   4.x is ``loop.run_in_executor(None, <blocking ctypes call>)`` over this same API, so an
   event loop would bring an executor's threads along and still block one per call, while
   the binding's ``*_async(callback)`` calls never block (and asyncio is not mixed with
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

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from types import TracebackType
from typing import Any

import numpy as np
from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.exceptions import ConnectionError as MavsdkConnectionError  # not the builtin one
from mavsdk.plugins.action import Action
from mavsdk.plugins.mavlink_direct import MavlinkDirect
from mavsdk.plugins.param import Param, ParamError, ParamResult
from mavsdk.plugins.telemetry import Telemetry

from swarmlink.errors import VehicleLinkError, VehicleTimeoutError
from swarmlink.geo import GeodeticPoint, LocalFrameMap, Vec3
from swarmlink.transport.mavlink_codec import (
    HEARTBEAT_LOST_S,
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_NAV_LAND,
    MAV_CMD_NAV_TAKEOFF,
    MAV_COMP_ID_AUTOPILOT1,
    MAV_COMP_ID_ONBOARD_COMPUTER,
    MAV_FRAME_BODY_NED,
    MAV_FRAME_LOCAL_NED,
    PX4_MAIN_OFFBOARD,
    SET_MODE_FOLLOWUP_S,
    SETPOINT_FRESH_S,
    check_param_name,
    command_long_params,
    command_result,
    finite3,
    set_mode_params,
    setpoint_fields,
    time_boot_ms,
)
from swarmlink.transport.mavsdk_jobs import CLOSE_JOIN_S, LinkJobs, Outcome, Pending
from swarmlink.transport.mavsdk_results import (
    action_result,
    direct_command_result,
    direct_message,
    mavsdk_url,
    param_result,
    telemetry_result,
)
from swarmlink.transport.mavsdk_telemetry import MavsdkTelemetry
from swarmlink.transport.vehicle_link import (
    BODY_VELOCITY_TYPE_MASK,
    FORCE_DISARM_MAGIC,
    NED_VELOCITY_TYPE_MASK,
    OFFBOARD_LOSS_ACTIONS,
    CommandHandle,
    CommandResult,
    MavlinkEndpoint,
    poll_until_done,
    VehicleTelemetry,
)

__all__ = [
    "CLOSE_JOIN_S",
    "DENIED_DETAIL_WAIT_S",
    "HEARTBEAT_LOST_S",
    "ORIGIN_RETRY_S",
    "PARAM_ECHO_TIMEOUT_S",
    "SETPOINT_FRESH_S",
    "SET_MODE_FOLLOWUP_S",
    "MavsdkVehicleLink",
    "mavsdk_url",
]

log = logging.getLogger(__name__)

#: How long a COMMAND_DENIED waits for the raw COMMAND_ACK that says which kind it was.
DENIED_DETAIL_WAIT_S = 0.25
#: Ask again for GPS_GLOBAL_ORIGIN this often while it is unknown.
ORIGIN_RETRY_S = 1.0
PARAM_ECHO_TIMEOUT_S = 3.0
"""How long a parameter write waits for PX4's PARAM_VALUE echo after MAVSDK returns."""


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
        self.params: dict[str, float] = {}
        """Every parameter value the link set or read: name -> value."""
        self.setpoints_sent = 0
        self.last_setpoint_s = -math.inf
        self._streaming = False
        self._closed = False
        self._link_up = False
        self._followups: list[tuple[Pending, float]] = []
        self._failsafe: CommandHandle | None = None
        self._failsafe_future: Future[Outcome] | None = None
        self._origin_asked_s = -math.inf
        self._origin_inflight = False

        self._configuration = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        # The vehicle's companion, as the pymavlink backend: (target sysid, 191) instead of
        # MAVSDK's 245/190, which every MAVSDK agent on one network would share.
        self._configuration.system_id = target_sysid
        self._configuration.component_id = MAV_COMP_ID_ONBOARD_COMPUTER
        self.source_sysid = int(self._configuration.system_id)
        self.source_compid = int(self._configuration.component_id)
        self._closing = threading.Event()
        self._tm = MavsdkTelemetry(target_sysid, self.source_sysid, self.source_compid,
                                   mission_origin=self.mission_origin, clock=clock, closing=self._closing)
        self.drops = self._tm.drops
        """Input that could not be used, or setpoints not sent, by reason."""
        self.status_texts = self._tm.status_texts
        """Recent STATUSTEXTs: (clock time [s], MAV_SEVERITY, text)."""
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
        self._sdk.subscribe_on_new_system(lambda _ud: self._new_system.set())
        self._jobs = LinkJobs(target_sysid, clock, self._attached, self._closing)
        self._jobs.start()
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
        self._jobs.stop(CLOSE_JOIN_S)
        # Unsubscribes every callback (waiting for one that runs), then stops MAVSDK's threads.
        self._sdk.destroy()
        self._configuration.destroy()

    def link_up(self, now_s: float) -> bool:
        """A HEARTBEAT from the autopilot arrived within the last ``HEARTBEAT_LOST_S``."""
        return self._tm.link_up(now_s)

    @property
    def attached(self) -> bool:
        """MAVSDK has discovered the vehicle and the link's plugins exist."""
        return self._attached.is_set()

    @property
    def telemetry(self) -> VehicleTelemetry:
        return self._tm.snapshot()

    @property
    def frame_map(self) -> LocalFrameMap | None:
        """The vehicle-local -> mission frame mapping, once the origin is known."""
        return self._tm.frame_map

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
        acks = self._tm.acks()
        still: list[Pending] = []
        for p in self._jobs.pending:
            if not p.future.done():
                still.append(p)
                continue
            if p.done_s is None:
                p.done_s = now_s
            result, value = p.future.result()
            if result is CommandResult.DENIED and p.command_id is not None:
                raw = [r for t, c, r in acks if c == p.command_id and t >= p.sent_s]
                if raw:
                    result = command_result(raw[0], CommandResult.DENIED)
                elif now_s - p.done_s < DENIED_DETAIL_WAIT_S:
                    still.append(p)  # the COMMAND_ACK itself may still be on MAVSDK's callback queue
                    continue
            p.handle.value = value
            p.handle._finish(result)
            if result is not CommandResult.ACCEPTED:
                log.warning("sysid %d: %s -> %s", self.target_sysid, p.handle.description, result.value)
            if p.command_id == MAV_CMD_DO_SET_MODE and result is CommandResult.ACCEPTED:
                self._followups.append((p, now_s + SET_MODE_FOLLOWUP_S))
        self._jobs.pending = still
        waiting: list[tuple[Pending, float]] = []
        for p, until_s in self._followups:
            raw = [r for t, c, r in acks if c == MAV_CMD_DO_SET_MODE and t >= p.sent_s]
            if len(raw) >= 2:
                # PX4 ACKs DO_SET_MODE twice: the receiver at once, then the commander's verdict.
                p.handle.followup_result = command_result(raw[1])
                if p.handle.followup_result is not CommandResult.ACCEPTED:
                    log.warning("sysid %d: %s: first ACK ACCEPTED, commander then said %s", self.target_sysid,
                                p.handle.description, p.handle.followup_result.value)
            elif now_s < until_s:
                waiting.append((p, until_s))
        self._followups = waiting

    # ---- the link's thread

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
        t, tm = self._telemetry, self._tm
        t.subscribe_position_velocity_ned(tm.on_position_velocity)
        t.subscribe_attitude_euler(tm.on_attitude)
        t.subscribe_flight_mode(tm.on_flight_mode)
        t.subscribe_armed(tm.on_armed)
        t.subscribe_landed_state(tm.on_landed_state)
        t.subscribe_status_text(tm.on_status_text)
        self._direct.subscribe_message("HEARTBEAT", tm.on_heartbeat)
        self._direct.subscribe_message("COMMAND_ACK", tm.on_command_ack)
        self._direct.subscribe_message("PARAM_VALUE", tm.on_param_value)
        self._attached.set()
        log.info("sysid %d: MAVSDK discovered the autopilot on %s", self.target_sysid, self.endpoint)

    # ---- what MAVSDK's callbacks heard (``MavsdkTelemetry``)

    def _drop(self, reason: str) -> None:
        self._tm.drop(reason)

    def wait_param_echo(self, name: str, value: float, since_s: float, timeout_s: float) -> bool:
        """True once PX4 has sent PARAM_VALUE ``name`` = ``value`` after ``since_s`` (clock s)."""
        return self._tm.wait_param_echo(name, value, since_s, timeout_s)

    def _on_origin(self, result: Any, origin: Any, _ud: Any = None) -> CommandResult:
        self._origin_inflight = False
        return self._tm.on_origin(result, origin)

    # ---- operations (each returns at once)

    def _submit(self, description: str, start: Callable[[Callable[[Outcome], None]], None], *,
                command_id: int | None = None, after: Future[Outcome] | None = None) -> CommandHandle:
        return self._submit_pending(description, start, command_id=command_id, after=after).handle

    def _submit_pending(self, description: str, start: Callable[[Callable[[Outcome], None]], None], *,
                        command_id: int | None = None, after: Future[Outcome] | None = None) -> Pending:
        """Queue ``start(done)`` to the link's thread (``LinkJobs.submit``); ``done(outcome)``
        (any thread) ends it. ``after``: start only once that operation was ACCEPTED."""
        return self._jobs.submit(description, start, command_id=command_id, after=after)

    def _action_op(self, description: str, method: str, command_id: int | None = None,
                   after: Future[Outcome] | None = None) -> CommandHandle:
        def start(done: Callable[[Outcome], None]) -> None:
            getattr(self._action, method)(lambda result, _ud=None: done((action_result(result), None)))
        return self._submit(description, start, command_id=command_id, after=after)

    def _direct_command(self, description: str, command_id: int, params: Sequence[float],
                        after: Future[Outcome] | None = None) -> CommandHandle:
        """COMMAND_LONG through MavlinkDirect (MAVSDK's retries); unused params go as NaN."""
        # JSON null: MavlinkDirect writes NaN into a float field
        p: list[float | None] = [None if math.isnan(x) else x for x in command_long_params(params)]
        fields = {"target_system": self.target_sysid, "target_component": MAV_COMP_ID_AUTOPILOT1,
                  "command": command_id, "confirmation": 0, **{f"param{i + 1}": v for i, v in enumerate(p)}}
        message = direct_message("COMMAND_LONG", self.target_sysid, fields)

        def on_ack(result: Any, ack: Any, _ud: Any = None) -> Outcome:
            outcome = direct_command_result(result, ack)
            if outcome is None:
                self._drop("bad_values")
                return (CommandResult.FAILED, None)
            return (outcome, None)

        def start(done: Callable[[Outcome], None]) -> None:
            self._direct.send_command_async(message, lambda r, ack, _ud=None: done(on_ack(r, ack)))
        return self._submit(description, start, command_id=command_id, after=after)

    def set_param(self, name: str, value: int | float) -> CommandHandle:
        """PARAM_SET through MAVSDK (``set_param_int`` for an ``int``, ``set_param_float`` else).

        MAVSDK confirms the echo; ``value`` holds what was set. TIMEOUT when PX4 stays silent
        (unknown name), FAILED for the other Param errors (e.g. a wrong type).
        """
        return self._set_param(name, value).handle

    def _set_param(self, name: str, value: int | float) -> Pending:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise TypeError(f"parameter {name} value must be int or float; got {value!r}")
        check_param_name(name)
        if isinstance(value, float) and not math.isfinite(value):
            raise ValueError(f"parameter {name} value must be finite; got {value}")

        def start(done: Callable[[Outcome], None]) -> None:
            asked_s = self._clock()
            try:  # blocking in the 4.1 binding (no *_async), hence on the link's thread
                if isinstance(value, int):
                    self._param.set_param_int(name, value)
                else:
                    self._param.set_param_float(name, value)
            except ParamError as exc:
                done((param_result(exc.result), None))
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
        check_param_name(name)

        def start(done: Callable[[Outcome], None]) -> None:
            try:
                got = float(self._param.get_param_int(name))
            except ParamError as exc:
                if exc.result != ParamResult.WRONG_TYPE:
                    done((param_result(exc.result), None))
                    return
                try:
                    got = float(self._param.get_param_float(name))
                except ParamError as exc2:
                    done((param_result(exc2.result), None))
                    return
            self.params[name] = got
            done((CommandResult.ACCEPTED, got))
        return self._submit(f"PARAM_REQUEST_READ {name}", start)

    def request_origin(self) -> CommandHandle:
        """Telemetry ``get_gps_global_origin`` (REQUEST_MESSAGE 49); sets the frame map."""
        self._origin_inflight = True
        self._origin_asked_s = self._clock()

        def start(done: Callable[[Outcome], None]) -> None:
            self._telemetry.get_gps_global_origin_async(
                lambda result, origin, _ud=None: done((self._on_origin(result, origin), None)))

        return self._submit("GPS_GLOBAL_ORIGIN", start)

    def request_message_intervals(self) -> CommandHandle:
        """Stream rates and the origin (composite handle), as the pymavlink backend asks them.

        position_velocity_ned 30 Hz (LOCAL_POSITION_NED), attitude_euler 20 Hz (ATTITUDE),
        landed_state 2 Hz (EXTENDED_SYS_STATE), and ``get_gps_global_origin``.
        """
        def rate(method: str, rate_hz: float) -> CommandHandle:
            def start(done: Callable[[Outcome], None]) -> None:
                getattr(self._telemetry, method)(rate_hz, lambda r, _ud=None: done((telemetry_result(r), None)))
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
        return self._action_op("arm (COMPONENT_ARM_DISARM 1)", "arm_async", MAV_CMD_COMPONENT_ARM_DISARM,
                               after=self._failsafe_future)

    def disarm(self, force: bool = False) -> CommandHandle:
        """Action ``disarm`` (400, p1 = 0); PX4 refuses in the air (TEMPORARILY_REJECTED).
        ``force``: our own COMMAND_LONG with p2 = 21196 (Action has no forced disarm)."""
        if force:
            return self._direct_command("disarm (forced, COMPONENT_ARM_DISARM 0 21196)",
                                        MAV_CMD_COMPONENT_ARM_DISARM, (0.0, float(FORCE_DISARM_MAGIC)))
        return self._action_op("disarm (COMPONENT_ARM_DISARM 0)", "disarm_async", MAV_CMD_COMPONENT_ARM_DISARM)

    def takeoff(self, alt_amsl_m: float | None = None) -> CommandHandle:
        """Take off: None -> Action ``takeoff`` (NAV_TAKEOFF, all NaN: MIS_TAKEOFF_ALT above the
        vehicle); an altitude [m AMSL] -> NAV_TAKEOFF with param7 = it (MavlinkDirect), since
        Action only knows the relative MIS_TAKEOFF_ALT.
        """
        if alt_amsl_m is None:
            return self._action_op("takeoff (NAV_TAKEOFF)", "takeoff_async", MAV_CMD_NAV_TAKEOFF)
        alt = float(alt_amsl_m)
        if not math.isfinite(alt):
            raise ValueError(f"takeoff alt_amsl_m must be finite or None; got {alt_amsl_m}")
        nan = math.nan
        return self._direct_command(f"NAV_TAKEOFF to {alt:.2f} m AMSL", MAV_CMD_NAV_TAKEOFF,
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
        return self._direct_command("DO_SET_MODE OFFBOARD", MAV_CMD_DO_SET_MODE,
                                    set_mode_params(PX4_MAIN_OFFBOARD, 0), after=self._failsafe_future)

    def hold(self) -> CommandHandle:
        """Action ``hold`` (DO_SET_MODE AUTO.LOITER); also how to leave offboard."""
        return self._action_op("hold (DO_SET_MODE HOLD)", "hold_async", MAV_CMD_DO_SET_MODE)

    def land(self) -> CommandHandle:
        """Action ``land`` (NAV_LAND at the current position)."""
        return self._action_op("land (NAV_LAND)", "land_async", MAV_CMD_NAV_LAND)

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
        v = finite3(vel_mission_ned_m_s, "vel_mission_ned_m_s")
        return self._send_setpoint(MAV_FRAME_LOCAL_NED, NED_VELOCITY_TYPE_MASK, v, 0.0)

    def send_body_velocity(self, forward_m_s: float, vertical_m_s: float, yaw_rate_rad_s: float,
                           right_m_s: float = 0.0) -> bool:
        """Send one unicycle setpoint: forward speed [m/s], down speed [m/s], yaw rate [rad/s].

        MAV_FRAME_BODY_NED (PX4 rotates it by the current yaw), vx forward, vy ``right_m_s``
        (0 for a unicycle; the agent's velocity-bias correction may need some), vz, yaw_rate.
        """
        v = finite3(np.array([forward_m_s, right_m_s, vertical_m_s]), "body velocity")
        if not math.isfinite(yaw_rate_rad_s):
            raise ValueError(f"yaw_rate_rad_s must be finite; got {yaw_rate_rad_s}")
        return self._send_setpoint(MAV_FRAME_BODY_NED, BODY_VELOCITY_TYPE_MASK, v, float(yaw_rate_rad_s))

    def _send_setpoint(self, frame: int, type_mask: int, v: Vec3, yaw_rate: float) -> bool:
        if self._closed or not self._attached.is_set():
            self._drop("setpoint_unsent")
            return False
        now = self._clock()
        fields = setpoint_fields(time_boot_ms(now, self._boot_s), self.target_sysid, frame, type_mask, v,
                                 yaw_rate)
        message = direct_message("SET_POSITION_TARGET_LOCAL_NED", self.target_sysid, fields)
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

