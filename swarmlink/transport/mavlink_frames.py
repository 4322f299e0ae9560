"""MAVLink 1 and 2 frames as bytes: where one ends, whose it is, what message it carries.

Owns the wire framing alone (magic, header layout, signature length), read without a dialect,
so that code which only needs to split or recognise frames (``mavlink_dialect.frames_to_decode``
before pymavlink decodes; the launcher spotting the mock's first HEARTBEAT) does not load
pymavlink. It decodes no payload and checks no CRC: that stays with pymavlink.
"""

from __future__ import annotations

from typing import Final

__all__ = ["HEARTBEAT_ID", "frame_at"]

HEARTBEAT_ID: Final = 0
"""MAVLINK_MSG_ID_HEARTBEAT (common.xml)."""

_V2_MAGIC: Final = 0xFD
_V1_MAGIC: Final = 0xFE
_V2_SIGNED: Final = 0x01  # incompat_flags: MAVLINK_IFLAG_SIGNED, a 13-byte signature follows
_V2_SIGNATURE_LEN: Final = 13


def frame_at(data: bytes, i: int = 0) -> tuple[int, int, int] | None:
    """``(end, sysid, msgid)`` of the whole frame that starts at ``data[i]``, or None.

    None when no MAVLink 1/2 magic is at ``i`` or the frame (or its header) runs past the end
    of ``data``. ``end`` is the index just past the frame (its CRC, and its signature if signed).

    Headers: MAVLink 2 is magic, len, incompat, compat, seq, sysid, compid, msgid (3 bytes,
    little-endian); MAVLink 1 is magic, len, seq, sysid, compid, msgid. Both then carry len
    payload bytes and a 2-byte CRC.
    """
    n = len(data)
    if i + 6 > n:  # shorter than either header (an empty datagram too)
        return None
    magic = data[i]
    if magic == _V2_MAGIC and i + 10 <= n:
        end = i + 12 + data[i + 1] + (_V2_SIGNATURE_LEN if data[i + 2] & _V2_SIGNED else 0)
        sysid, msgid = data[i + 5], data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
    elif magic == _V1_MAGIC:
        end = i + 8 + data[i + 1]
        sysid, msgid = data[i + 3], data[i + 5]
    else:
        return None
    return (end, sysid, msgid) if end <= n else None
