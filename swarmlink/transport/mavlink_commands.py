"""The command and parameter protocol of the pymavlink backend: queues, retries, ACK matching.

Owns: what ``MavlinkVehicleLink`` has asked of its autopilot and not yet heard back.
COMMAND_LONG goes out one per MAV_CMD at a time (later ones queue, as in MAVSDK), is resent
identically until its COMMAND_ACK (``COMMAND_TIMEOUT_S`` x ``COMMAND_RETRIES``; an IN_PROGRESS
ACK extends the wait), and DO_SET_MODE's second ACK becomes ``followup_result``; PARAM_SET and
PARAM_REQUEST_READ queue per parameter name and finish on PX4's PARAM_VALUE echo. A request
may wait for another (``after``). Timing is MAVSDK's (``mavlink_command_sender.cpp``).

Must not: touch the socket (it sends through the link's ``send`` and asks ``ready`` whether
there is a peer), decode datagrams or telemetry (the link hands it the COMMAND_ACK and
PARAM_VALUE it received), read a clock (every call gets ``now_s``), sleep or block. It logs
as ``swarmlink.transport.mavlink_link``, the link's logger, so log lines are those of the link.
"""

from __future__ import annotations

import logging
import math
import struct
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from swarmlink.transport.mavlink_codec import (
    MAV_COMP_ID_AUTOPILOT1,
    MAV_RESULT_IN_PROGRESS,
    SET_MODE_FOLLOWUP_S,
    check_param_name,
    command_long_params,
    decode_param_int32,
    encode_param_int32,
)
from swarmlink.transport.mavlink_dialect import M
from swarmlink.transport.vehicle_link import MAV_RESULTS, CommandHandle, CommandResult

__all__ = ["COMMAND_RETRIES", "COMMAND_TIMEOUT_S", "IN_PROGRESS_TIMEOUT_S", "CommandQueues"]

log = logging.getLogger("swarmlink.transport.mavlink_link")

#: MAVSDK's command timing (``mavlink_command_sender.cpp``): 0.5 s per try, 3 retries.
COMMAND_TIMEOUT_S = 0.5
COMMAND_RETRIES = 3
#: An IN_PROGRESS ACK extends the wait for the final one (MAVSDK: 3 s).
IN_PROGRESS_TIMEOUT_S = 3.0


@dataclass
class _Outgoing:
    handle: CommandHandle
    message: Any
    timeout_s: float = COMMAND_TIMEOUT_S
    retries_left: int = COMMAND_RETRIES
    deadline_s: float = -math.inf
    after: CommandHandle | None = None
    """Send only once this handle is ACCEPTED (fail with its result otherwise)."""
    param: tuple[str, int, float] | None = None
    """PARAM_SET: (name, type, wire value) the echo must match; PARAM_REQUEST_READ: value NaN."""
    set_mode: bool = False
    quiet: bool = False
    """A refusal or timeout is logged at DEBUG, not WARNING (a request that may not apply)."""


class CommandQueues:
    """The requests of one link to autopilot (``target_sysid``, 1) until they are answered.

    Args:
        target_sysid: the vehicle's system id (commands go to its compid 1).
        source_sysid, source_compid: the link's identity; an ACK for anyone else is dropped.
        send: puts one message on the wire; False if it could not.
        ready: the link has a peer to send to (udpin: not before the vehicle was heard).
        drop: counts remote input that was not used, by reason, at a clock time [s].
    """

    def __init__(self, target_sysid: int, source_sysid: int, source_compid: int, *,
                 send: Callable[[Any], bool], ready: Callable[[], bool],
                 drop: Callable[[str, float], None]) -> None:
        self.target_sysid = target_sysid
        self.source_sysid = source_sysid
        self.source_compid = source_compid
        self._send = send
        self._ready = ready
        self._drop = drop
        self._queues: dict[tuple[str, int | str], deque[_Outgoing]] = {}
        self._set_mode_followup: tuple[CommandHandle, float] | None = None

    # ---- answers

    def on_ack(self, msg: Any, now_s: float) -> None:
        """A COMMAND_ACK from the autopilot: finish (or extend) the command it answers."""
        if msg.target_system not in (0, self.source_sysid) or msg.target_component not in (0, self.source_compid):
            self._drop("ack_not_for_us", now_s)
            return
        command = int(msg.command)
        result = MAV_RESULTS.get(int(msg.result))
        queue = self._queues.get(("cmd", command))
        head = queue[0] if queue else None
        followup = self._set_mode_followup
        if command == M.MAV_CMD_DO_SET_MODE and followup is not None and now_s <= followup[1]:
            # PX4 ACKs DO_SET_MODE twice: the receiver at once, then the commander's verdict.
            # The first one resolved the handle (as MAVSDK); this is the second of that pair.
            self._set_mode_followup = None
            handle = followup[0]
            handle.followup_result = result or CommandResult.FAILED
            if result is not CommandResult.ACCEPTED:
                log.warning("sysid %d: %s: first ACK ACCEPTED, commander then said %s", self.target_sysid,
                            handle.description, handle.followup_result.value)
            return
        if head is None or head.handle.sends == 0 or queue is None:
            self._drop("unexpected_ack", now_s)
            return
        if int(msg.result) == MAV_RESULT_IN_PROGRESS:
            head.deadline_s = now_s + IN_PROGRESS_TIMEOUT_S
            head.retries_left = 0
            return
        queue.popleft()
        head.handle._finish(result or CommandResult.FAILED)
        if head.set_mode:
            self._set_mode_followup = (head.handle, now_s + SET_MODE_FOLLOWUP_S)
        if head.handle.result is not CommandResult.ACCEPTED:
            log.log(logging.DEBUG if head.quiet else logging.WARNING, "sysid %d: %s -> %s",
                    self.target_sysid, head.handle.description, head.handle.result.value)
        self.service(now_s)  # the next queued command for this id may go at once

    def on_param_value(self, name: str, ptype: int, wire: float, value: float) -> None:
        """A PARAM_VALUE (``value`` decoded from ``wire``): finish the request it answers."""
        queue = self._queues.get(("param", name))
        if not queue:
            return
        head = queue[0]
        if head.handle.sends == 0 or head.param is None:
            return
        _, want_type, want_wire = head.param
        if not math.isnan(want_wire):  # PARAM_SET: the echo must be what we sent (MAVSDK does this)
            same = ptype == want_type and struct.pack("<f", wire) == struct.pack("<f", want_wire)
            if not same:
                return  # another client's value, or not applied yet: the retry will tell
        queue.popleft()
        head.handle.value = value
        head.handle._finish(CommandResult.ACCEPTED)

    # ---- sending what is due

    def service(self, now_s: float) -> None:
        """Send every queue head that is due (first send or retry); time out the exhausted ones."""
        for queue in self._queues.values():
            while queue:
                head = queue[0]
                if head.after is not None and not head.after.done:
                    break
                if head.after is not None and not head.after.ok:
                    queue.popleft()
                    head.handle._finish(head.after.result)
                    continue
                if head.handle.sends == 0 or now_s >= head.deadline_s:
                    if head.handle.sends > 0 and head.retries_left <= 0:
                        queue.popleft()
                        head.handle._finish(CommandResult.TIMEOUT)
                        log.log(logging.DEBUG if head.quiet else logging.WARNING,
                                "sysid %d: %s: no answer after %d sends", self.target_sysid,
                                    head.handle.description, head.handle.sends)
                        continue
                    if not self._ready():
                        break  # udpin: nothing heard yet; the request waits (no send counted)
                    if head.handle.sends > 0:
                        head.retries_left -= 1
                    self._send(head.message)  # identical content each time; only seq differs
                    head.handle.sends += 1
                    head.deadline_s = now_s + head.timeout_s
                break

    # ---- requests (each returns at once; ``service`` sends them)

    def _enqueue(self, key: tuple[str, int | str], out: _Outgoing) -> CommandHandle:
        self._queues.setdefault(key, deque()).append(out)
        return out.handle

    def send_command(self, command_id: int, *params: float, after: CommandHandle | None = None,
                     description: str | None = None, quiet: bool = False) -> CommandHandle:
        """Queue a COMMAND_LONG to the autopilot; unused params (up to 7) go as NaN.

        One command per id is in flight at a time (later ones queue, as in MAVSDK); each waits
        ``COMMAND_TIMEOUT_S`` for its ACK and is resent identically up to ``COMMAND_RETRIES`` times.

        Args:
            command_id: MAV_CMD.
            params: param1.. in order; NaN means "unset" to PX4.
            after: send only once this handle is ACCEPTED; otherwise finish with its result.
            quiet: log a refusal or timeout at DEBUG (a request that may not apply here).
        """
        p = command_long_params(params)
        msg = M.MAVLink_command_long_message(self.target_sysid, MAV_COMP_ID_AUTOPILOT1, command_id, 0, *p)
        name = M.enums["MAV_CMD"][command_id].name if command_id in M.enums["MAV_CMD"] else "?"
        handle = CommandHandle(description or f"COMMAND_LONG {command_id} ({name.removeprefix('MAV_CMD_')})")
        out = _Outgoing(handle, msg, after=after, set_mode=command_id == M.MAV_CMD_DO_SET_MODE,
                        quiet=quiet)
        return self._enqueue(("cmd", command_id), out)

    def set_param(self, name: str, value: int | float, *, after: CommandHandle | None = None) -> CommandHandle:
        """PARAM_SET; an ``int`` goes as INT32 (bytewise), a ``float`` as REAL32.

        ACCEPTED once PX4 echoes the same name, type and value in PARAM_VALUE; TIMEOUT otherwise
        (PX4 does not answer an unknown name or a type mismatch).
        """
        check_param_name(name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise TypeError(f"parameter {name} value must be int or float; got {value!r}")
        if isinstance(value, int):
            if not -(2**31) <= value < 2**31:
                raise ValueError(f"parameter {name} INT32 value out of range; got {value}")
            ptype, wire = M.MAV_PARAM_TYPE_INT32, encode_param_int32(value)
            if decode_param_int32(wire) != value:
                # bit patterns of a signalling NaN do not survive a Python float (no PX4 param has one)
                raise ValueError(f"parameter {name} INT32 value cannot be encoded bytewise; got {value}")
        else:
            if not math.isfinite(value):
                raise ValueError(f"parameter {name} value must be finite; got {value}")
            ptype, wire = M.MAV_PARAM_TYPE_REAL32, float(value)
        msg = M.MAVLink_param_set_message(self.target_sysid, MAV_COMP_ID_AUTOPILOT1, name.encode("ascii"), wire, ptype)
        handle = CommandHandle(f"PARAM_SET {name}={value}")
        return self._enqueue(("param", name), _Outgoing(handle, msg, after=after, param=(name, ptype, wire)))

    def read_param(self, name: str) -> CommandHandle:
        """PARAM_REQUEST_READ by name; the handle's ``value`` holds the answer."""
        check_param_name(name)
        msg = M.MAVLink_param_request_read_message(self.target_sysid, MAV_COMP_ID_AUTOPILOT1,
                                                   name.encode("ascii"), -1)
        handle = CommandHandle(f"PARAM_REQUEST_READ {name}")
        return self._enqueue(("param", name), _Outgoing(handle, msg, param=(name, 0, math.nan)))
