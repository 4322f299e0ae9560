"""Decoding of SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT into the model's setpoint.

The facts are docs/px4-facts.md §6.

Owns the meaning of ``type_mask`` (a set bit means "ignore this component") and of the two
frames PX4 accepts, MAV_FRAME_LOCAL_NED and MAV_FRAME_BODY_NED. Pure: the caller passes the
fields; the result is an ``OffboardSetpoint`` or a ``SetpointRejected`` naming the rule broken.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import development as mavlink

from mock_vehicle.model import OffboardSetpoint

__all__ = [
    "SetpointRejected",
    "decode_local_ned",
    "type_mask_for",
]

M = mavlink
NAN = float("nan")

_IGNORE_POS = (
    M.POSITION_TARGET_TYPEMASK_X_IGNORE,
    M.POSITION_TARGET_TYPEMASK_Y_IGNORE,
    M.POSITION_TARGET_TYPEMASK_Z_IGNORE,
)
_IGNORE_VEL = (
    M.POSITION_TARGET_TYPEMASK_VX_IGNORE,
    M.POSITION_TARGET_TYPEMASK_VY_IGNORE,
    M.POSITION_TARGET_TYPEMASK_VZ_IGNORE,
)
_IGNORE_ACC = (
    M.POSITION_TARGET_TYPEMASK_AX_IGNORE,
    M.POSITION_TARGET_TYPEMASK_AY_IGNORE,
    M.POSITION_TARGET_TYPEMASK_AZ_IGNORE,
)
_FORCE = M.POSITION_TARGET_TYPEMASK_FORCE_SET
_IGNORE_YAW = M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
_IGNORE_YAW_RATE = M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE


@dataclass(frozen=True)
class SetpointRejected:
    """Why a setpoint was dropped; ``text`` is PX4's STATUSTEXT where PX4 says something."""

    reason: str
    """Short counter key: 'frame', 'force', 'non_finite', 'empty'."""
    text: str | None
    """STATUSTEXT to send, or None."""


def type_mask_for(
    position: bool = False, velocity: bool = False, acceleration: bool = False,
    yaw: bool = False, yaw_rate: bool = False,
) -> int:
    """The type_mask that *uses* the named groups and ignores everything else."""
    mask = 0
    for used, bits in ((position, _IGNORE_POS), (velocity, _IGNORE_VEL), (acceleration, _IGNORE_ACC)):
        if not used:
            for bit in bits:
                mask |= bit
    if not yaw:
        mask |= _IGNORE_YAW
    if not yaw_rate:
        mask |= _IGNORE_YAW_RATE
    return mask


def _pick(mask: int, bits: tuple[int, int, int], values: tuple[float, float, float]) -> list[float]:
    return [NAN if mask & bit else float(v) for bit, v in zip(bits, values)]


def decode_local_ned(
    frame: int,
    type_mask: int,
    pos: tuple[float, float, float],
    vel: tuple[float, float, float],
    acc: tuple[float, float, float],
    yaw: float,
    yaw_rate: float,
    message: str = "SET_POSITION_TARGET_LOCAL_NED",
) -> OffboardSetpoint | SetpointRejected:
    """Turn the fields of a SET_POSITION_TARGET_* message into a setpoint.

    Args:
        frame: MAV_FRAME (LOCAL_NED, or BODY_NED; global frames must be converted to LOCAL_NED
            by the caller first).
        type_mask: POSITION_TARGET_TYPEMASK bits; a set bit ignores that component.
        pos: x, y, z [m; local NED].
        vel: vx, vy, vz [m/s; NED, or forward/right/down in BODY_NED].
        acc: afx, afy, afz [m/s^2; same frame as vel].
        yaw: [rad]; yaw_rate: [rad/s].
        message: the message name used in the STATUSTEXTs.
    """
    if frame not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_NED):
        return SetpointRejected("frame", f"{message} coordinate frame {frame} unsupported")
    if type_mask & _FORCE:
        return SetpointRejected("force", f"{message} force setpoint not supported")
    p = _pick(type_mask, _IGNORE_POS, pos)
    v = _pick(type_mask, _IGNORE_VEL, vel)
    a = _pick(type_mask, _IGNORE_ACC, acc)
    y = NAN if type_mask & _IGNORE_YAW else float(yaw)
    yr = NAN if type_mask & _IGNORE_YAW_RATE else float(yaw_rate)
    for bits, raw in ((_IGNORE_POS, pos), (_IGNORE_VEL, vel), (_IGNORE_ACC, acc)):
        for bit, value in zip(bits, raw):
            if not type_mask & bit and not math.isfinite(value):
                return SetpointRejected("non_finite", None)  # NaN/inf in a used field
    if (not type_mask & _IGNORE_YAW and not math.isfinite(yaw)) or (
        not type_mask & _IGNORE_YAW_RATE and not math.isfinite(yaw_rate)
    ):
        return SetpointRejected("non_finite", None)
    used = [x for x in (*p, *v, *a) if not math.isnan(x)]
    body = frame == M.MAV_FRAME_BODY_NED
    if body:
        p = [NAN, NAN, NAN]  # PX4: position is not supported in the body frame
        if any(math.isnan(x) for x in v):
            v = [NAN, NAN, NAN]  # ... and a body velocity needs all three axes
        if any(math.isnan(x) for x in a):
            a = [NAN, NAN, NAN]
        used = [x for x in (*v, *a) if not math.isnan(x)]
    if not used:
        return SetpointRejected("empty", f"{message} invalid")
    return OffboardSetpoint(
        pos_ned_m=(p[0], p[1], p[2]),
        vel_m_s=(v[0], v[1], v[2]),
        acc_m_s2=(a[0], a[1], a[2]),
        yaw_rad=y,
        yaw_rate_rad_s=yr,
        body_frame=body,
    )
