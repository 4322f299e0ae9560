"""The part of the MAVLink codec that needs pymavlink's dialect: the pymavlink backend's side only.

Dialect: pymavlink's ``development`` (``common`` plus CURRENT_MODE etc., which PX4 sends), as
``M``.

Owns: the dialect module itself, type masks built from its POSITION_TARGET_TYPEMASK constants
(``setpoint_type_mask``; ``tests/unit/test_mavlink_codec.py`` checks the literals of
``vehicle_link`` against it), and the frame filter that keeps pymavlink from decoding
messages the link never reads (``frames_to_decode``, over ``mavlink_frames.frame_at``).

Must not: be imported by the MAVSDK backend or by anything it loads (``mavsdk_link`` loads no
pymavlink; the shared, dialect-free encodings are ``mavlink_codec.py``), open sockets, start
threads, or keep state. Importers: ``mavlink_link``, ``mavlink_commands`` and ``px4_truth``.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import development as mavlink

from swarmlink.transport.mavlink_frames import frame_at

__all__ = ["HANDLED_IDS", "M", "frames_to_decode", "setpoint_type_mask"]

M = mavlink

HANDLED_IDS: frozenset[int] = frozenset({
    M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,
    M.MAVLINK_MSG_ID_HOME_POSITION, M.MAVLINK_MSG_ID_COMMAND_ACK, M.MAVLINK_MSG_ID_STATUSTEXT,
    M.MAVLINK_MSG_ID_PARAM_VALUE,
})
"""The messages ``MavlinkVehicleLink._handle`` reads; frames of any other id are skipped before
decoding."""


def frames_to_decode(data: bytes, wanted: frozenset[int] = HANDLED_IDS) -> bytes | None:
    """``data`` without the frames of messages not in ``wanted``, or None when nothing in it is.

    PX4's onboard link streams about twice as many messages as we use (SYS_STATUS,
    GLOBAL_POSITION_INT, ATTITUDE_QUATERNION, ALTITUDE, ...), and pymavlink's decode is most of
    an agent's CPU, so whole frames are skipped by their header's message id. Anything that does
    not split cleanly into MAVLink 1/2 frames is returned unchanged for pymavlink to judge (and
    us to count).
    """
    keep: list[bytes] = []
    i, n, skipped = 0, len(data), False
    while i < n:
        frame = frame_at(data, i)
        if frame is None:
            return data
        end, _, msgid = frame
        if msgid in wanted:
            keep.append(data[i:end])
        else:
            skipped = True
        i = end
    if not skipped:
        return data
    return b"".join(keep) if keep else None


def setpoint_type_mask(
    *, position: bool = False, velocity: bool = False, acceleration: bool = False,
    yaw: bool = False, yaw_rate: bool = False,
) -> int:
    """POSITION_TARGET_TYPEMASK that *uses* the named groups (a set bit means "ignore")."""
    groups = (
        (position, (M.POSITION_TARGET_TYPEMASK_X_IGNORE, M.POSITION_TARGET_TYPEMASK_Y_IGNORE,
                    M.POSITION_TARGET_TYPEMASK_Z_IGNORE)),
        (velocity, (M.POSITION_TARGET_TYPEMASK_VX_IGNORE, M.POSITION_TARGET_TYPEMASK_VY_IGNORE,
                    M.POSITION_TARGET_TYPEMASK_VZ_IGNORE)),
        (acceleration, (M.POSITION_TARGET_TYPEMASK_AX_IGNORE, M.POSITION_TARGET_TYPEMASK_AY_IGNORE,
                        M.POSITION_TARGET_TYPEMASK_AZ_IGNORE)),
        (yaw, (M.POSITION_TARGET_TYPEMASK_YAW_IGNORE,)),
        (yaw_rate, (M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,)),
    )
    mask = 0
    for used, bits in groups:
        if not used:
            for bit in bits:
                mask |= bit
    return mask
