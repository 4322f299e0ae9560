"""Hostile MAVLink traffic for fuzzing the mock vehicle, and the PX4 constants it needs.

Owns the generator of datagrams (``FuzzCorpus``) and the "junk" setpoints PX4 drops
(``junk_setpoint``); ``test_fuzz.py`` owns the sockets and the checks. Must not contain
anything that could legitimately arm the vehicle under test: see ``FuzzCorpus``.
"""

from __future__ import annotations

import math
import random
import struct
from collections.abc import Callable

from pymavlink.dialects.v10 import common as mavlink1
from pymavlink.dialects.v20 import common as mavlink2
from pymavlink.generator.mavcrc import x25crc

__all__ = [
    "ARMED_FLAG",
    "GCS_COMPID",
    "GCS_SYSID",
    "HOLD_CUSTOM_MODE",
    "INF",
    "INT32_MAX",
    "M",
    "NAN",
    "OFFBOARD_CUSTOM_MODE",
    "VELOCITY_ONLY_MASK",
    "FuzzCorpus",
    "junk_setpoint",
]

GCS_SYSID, GCS_COMPID = 245, 190
M = mavlink2
NAN, INF = math.nan, math.inf
#: Values that must never crash a float handler.
NASTY_FLOATS = (NAN, INF, -INF, -0.0, 1e38, -1e38, 3.4e38, 1e-45)
INT32_MAX, INT32_MIN = 2**31 - 1, -(2**31)

# PX4 custom modes (docs/px4-facts.md §2.1): (main << 16) | (sub << 24).
HOLD_CUSTOM_MODE = (4 << 16) | (3 << 24)
OFFBOARD_CUSTOM_MODE = 6 << 16
ARMED_FLAG = M.MAV_MODE_FLAG_SAFETY_ARMED

# type_mask bits are "ignore" bits (docs/px4-facts.md §6).
VELOCITY_ONLY_MASK = (
    M.POSITION_TARGET_TYPEMASK_X_IGNORE
    | M.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | M.POSITION_TARGET_TYPEMASK_Z_IGNORE
    | M.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | M.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)
#: Frames PX4 v1.16 accepts for SET_POSITION_TARGET_LOCAL_NED; everything else is dropped.
SUPPORTED_LOCAL_FRAMES = (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_NED)
ODD_FRAMES = tuple(f for f in (*range(0, 26), 99, 254, 255) if f not in SUPPORTED_LOCAL_FRAMES)


class FuzzCorpus:
    """Generates hostile datagrams for a vehicle with sysid ``own``.

    Rule: no *valid, correctly addressed* frame in here may arm vehicle ``own`` or its
    sibling ``own + 1``, so "nobody armed" is a fair assertion. Valid frames addressed to
    ``own`` only carry NaN/inf/out-of-range values or harmless requests; everything that
    could legitimately change flight state (ARM p1=1, SETUP_SIGNING, MANUAL_CONTROL, stream
    rates of known messages, PARAM_SET of real parameters) goes to other sysids/compids.
    """

    def __init__(self, own: int, seed: int) -> None:
        self.own = own
        self.rng = random.Random(seed)
        self.codec = M.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
        self.codec1 = mavlink1.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
        self.other_sysids = (own + 1, own + 5, 1, 2, 200, GCS_SYSID, 255)
        self.random_message_classes = list(M.mavlink_map.values())
        self.counts: dict[str, int] = {}
        self.kinds: list[tuple[str, Callable[[], bytes]]] = [
            ("random_bytes", self.random_bytes),
            ("magic_garbage", self.magic_garbage),
            ("flipped", self.flipped),
            ("truncated", self.truncated),
            ("bad_crc", self.bad_crc),
            ("unknown_msgid", self.unknown_msgid),
            ("nan_inf_to_own", self.nan_inf_to_own),
            ("to_other_target", self.to_other_target),
            ("odd_setpoint", self.odd_setpoint),
            ("random_message", self.random_message),
            ("structural", self.structural),
        ]
        self.weights = [8, 8, 16, 10, 6, 6, 16, 10, 10, 6, 4]

    def next(self) -> bytes:
        name, make = self.rng.choices(self.kinds, self.weights)[0]
        self.counts[name] = self.counts.get(name, 0) + 1
        return make()

    # -- helpers

    def pack(self, msg: object, src: tuple[int, int] | None = None) -> bytes:
        sysid, compid = src if src is not None else self.random_source()
        self.codec.srcSystem, self.codec.srcComponent = sysid, compid
        return msg.pack(self.codec)  # type: ignore[attr-defined]

    def random_source(self) -> tuple[int, int]:
        r = self.rng.random()
        if r < 0.7:
            return (GCS_SYSID, GCS_COMPID)
        if r < 0.8:
            return (255, 190)  # QGC's pair, which MAVSDK filters
        if r < 0.85:
            return (self.own, 1)  # spoofing the vehicle itself
        return (self.rng.randrange(256), self.rng.randrange(256))

    def nasty(self) -> float:
        return self.rng.choice(NASTY_FLOATS)

    def maybe_nasty(self, p: float = 0.5) -> float:
        return self.nasty() if self.rng.random() < p else self.rng.uniform(-1e4, 1e4)

    def frame_v2(
        self, msgid: int, payload: bytes, crc_extra: int, incompat: int = 0, sysid: int = GCS_SYSID
    ) -> bytes:
        header = struct.pack(
            "<BBBBBBBHB",
            0xFD,
            len(payload),
            incompat,
            0,
            self.rng.randrange(256),
            sysid,
            GCS_COMPID,
            msgid & 0xFFFF,
            msgid >> 16,
        )
        crc = x25crc(header[1:] + payload)
        crc.accumulate(bytes([crc_extra]))
        return header + payload + struct.pack("<H", crc.crc)

    def valid_frame(self) -> bytes:
        """A correctly framed frame from one of the 'safe' valid generators."""
        return self.rng.choice(
            (self.nan_inf_to_own, self.to_other_target, self.odd_setpoint, self.heartbeat)
        )()

    def heartbeat(self) -> bytes:
        msg = M.MAVLink_heartbeat_message(
            self.rng.randrange(256),
            self.rng.randrange(256),
            self.rng.randrange(256),
            self.rng.randrange(2**32),
            self.rng.randrange(256),
            self.rng.randrange(256),
        )
        return self.pack(msg)

    def command_long(self, target: tuple[int, int], command: int, *params: float) -> bytes:
        p = list(params) + [NAN] * (7 - len(params))
        return self.pack(
            M.MAVLink_command_long_message(target[0], target[1], command, self.rng.randrange(4), *p)
        )

    def command_int(
        self, target: tuple[int, int], command: int, p1_4: list[float], x: int, y: int, z: float
    ) -> bytes:
        msg = M.MAVLink_command_int_message(
            target[0], target[1], self.rng.randrange(256), command, 0, 0, *p1_4, x, y, z
        )
        return self.pack(msg)

    def own_target(self) -> tuple[int, int]:
        return (self.own, self.rng.choice((1, 0)))

    # -- categories

    def random_bytes(self) -> bytes:
        return self.rng.randbytes(self.rng.choice((0, 1, 2, 5, 11, 12, 20, 64, 280, self.rng.randrange(600))))

    def magic_garbage(self) -> bytes:
        magic = self.rng.choice((b"\xfd", b"\xfe", b"\xfd\xfd"))
        return magic + self.rng.randbytes(self.rng.randrange(300))

    def flipped(self) -> bytes:
        frame = bytearray(self.valid_frame())
        for _ in range(self.rng.choice((1, 1, 2, 3, 8))):
            frame[self.rng.randrange(len(frame))] ^= 1 << self.rng.randrange(8)
        return bytes(frame)

    def truncated(self) -> bytes:
        frame = self.valid_frame()
        return frame[: self.rng.randrange(len(frame))]

    def bad_crc(self) -> bytes:
        frame = bytearray(self.valid_frame())
        frame[-1 - self.rng.randrange(2)] ^= 1 + self.rng.randrange(255)
        return bytes(frame)

    def unknown_msgid(self) -> bytes:
        msgid = self.rng.choice((2**24 - 1, 60000, 12345, 9999, 500, 4095, self.rng.randrange(2**24)))
        while msgid in M.mavlink_map:
            msgid = self.rng.randrange(2**24)
        payload = self.rng.randbytes(self.rng.randrange(256))
        return self.frame_v2(msgid, payload, crc_extra=self.rng.randrange(256))

    def nan_inf_to_own(self) -> bytes:
        """Valid frames to ``own`` with NaN/inf/out-of-range values, or harmless requests."""
        t = self.own_target()
        n = self.nasty
        choice = self.rng.randrange(16)
        if choice == 0:  # ARM/DISARM with p1 that is neither 0 nor 1 (PX4: no ACK), or disarm
            p1 = self.rng.choice((NAN, INF, -INF, 2.0, -1.0, 7.0, 0.0))
            return self.command_long(t, M.MAV_CMD_COMPONENT_ARM_DISARM, p1, n(), n())
        if choice == 1:
            return self.command_long(
                t,
                M.MAV_CMD_DO_SET_MODE,
                self.rng.choice((NAN, INF, 1.0, 157.0)),
                self.rng.choice((NAN, INF, -INF, -1.0, 0.0, 300.0, 4.0, 6.0, 3.0)),
                self.rng.choice((NAN, INF, 0.0, 3.0, 99.0)),
                n(),
            )
        if choice == 2:
            return self.command_long(t, M.MAV_CMD_NAV_TAKEOFF, n(), n(), n(), n(), n(), n(), n())
        if choice == 3:
            return self.command_long(
                t,
                self.rng.choice((M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_RETURN_TO_LAUNCH)),
                n(),
                n(),
                n(),
                n(),
                n(),
                n(),
                n(),
            )
        if choice == 4:  # non-finite home: PX4 DENIED
            nonfinite = (NAN, INF, -INF)
            return self.command_long(
                t,
                M.MAV_CMD_DO_SET_HOME,
                0.0,
                n(),
                n(),
                n(),
                self.rng.choice(nonfinite),
                self.rng.choice(nonfinite),
                self.rng.choice(nonfinite),
            )
        if choice == 5:
            nonfinite = (NAN, INF, -INF)
            return self.command_long(
                t,
                M.MAV_CMD_DO_REPOSITION,
                n(),
                self.rng.choice((NAN, 0.0, 1.0, 3.0)),
                n(),
                n(),
                self.rng.choice(nonfinite),
                self.rng.choice(nonfinite),
                self.rng.choice(nonfinite),
            )
        if choice == 6:  # stream-rate commands for message ids that do not exist
            cmd = self.rng.choice(
                (M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAV_CMD_REQUEST_MESSAGE)
            )
            p1 = self.rng.choice((NAN, INF, -INF, 1e12, -5.0, 9999.0, 70000.0, 2.0**24))
            return self.command_long(
                t, cmd, p1, self.rng.choice((NAN, INF, -INF, 0.0, 1e6, -1.0)), n(), n(), n(), n(), n()
            )
        if choice == 7:  # requests that must get an answer, with NaN in the unused params
            cmd = self.rng.choice(
                (
                    M.MAV_CMD_REQUEST_MESSAGE,
                    M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                    M.MAV_CMD_REQUEST_PROTOCOL_VERSION,
                    M.MAV_CMD_GET_HOME_POSITION,
                    M.MAV_CMD_GET_MESSAGE_INTERVAL,
                )
            )
            p1 = float(self.rng.choice((148, 242, 49, 245, 1, 24, 33, 32, 147, 300, 0)))
            return self.command_long(t, cmd, p1, n(), n(), n(), n(), n(), n())
        if choice == 8:  # unknown commands: UNSUPPORTED
            cmd = self.rng.choice((31999, 0, 65535, 1, 50000))
            return self.command_long(t, cmd, n(), n(), n(), n(), n(), n(), n())
        if choice == 9:  # COMMAND_INT with NaN-as-int coordinates and inf altitude
            cmd = self.rng.choice(
                (
                    M.MAV_CMD_DO_REPOSITION,
                    M.MAV_CMD_DO_SET_HOME,
                    M.MAV_CMD_NAV_LAND,
                    M.MAV_CMD_DO_SET_MODE,
                    31999,
                )
            )
            xy = (INT32_MAX, INT32_MIN, 0x7FF80000, 0)
            return self.command_int(
                t, cmd, [n(), n(), n(), n()], self.rng.choice(xy), self.rng.choice(xy), n()
            )
        if choice == 10:  # parameters that do not exist, or a type mismatch (PX4: no reply)
            name = self.rng.choice(
                (b"FUZZ_NOPE", b"", b"\xff\xfe\x00garbage", b"A" * 16, b"SYS_AUTOSTART", b"\x00")
            )
            ptype = M.MAV_PARAM_TYPE_REAL32 if name == b"SYS_AUTOSTART" else self.rng.randrange(256)
            return self.pack(M.MAVLink_param_set_message(t[0], t[1], name, n(), ptype))
        if choice == 11:
            name = self.rng.choice((b"FUZZ_NOPE", b"", b"\xff\xfe\xfd", b"MIS_TAKEOFF_ALT", b"Z" * 16))
            index = self.rng.choice((-1, -2, 32767, -32768, self.rng.randrange(-32768, 32768)))
            return self.pack(M.MAVLink_param_request_read_message(t[0], t[1], name, index))
        if choice == 12:
            if self.rng.random() < 0.01:  # a full list is a burst of PARAM_VALUEs; keep it rare
                return self.pack(M.MAVLink_param_request_list_message(t[0], t[1]))
            return self.pack(M.MAVLink_mission_request_list_message(t[0], t[1], self.rng.randrange(256)))
        if choice == 13:
            return self.pack(
                M.MAVLink_mission_count_message(
                    t[0], t[1], self.rng.randrange(65536), self.rng.randrange(256)
                )
            )
        if choice == 14:
            if self.rng.random() < 0.5:
                return self.pack(
                    M.MAVLink_ping_message(self.rng.randrange(2**64), self.rng.randrange(2**32), 0, 0)
                )
            return self.pack(
                M.MAVLink_timesync_message(
                    self.rng.randrange(-(2**63), 2**63), self.rng.randrange(-(2**63), 2**63)
                )
            )
        # SET_ATTITUDE_TARGET with a NaN/inf quaternion (not in offboard: no effect)
        q = [n(), n(), n(), n()]
        return self.pack(
            M.MAVLink_set_attitude_target_message(
                0, t[0], t[1], self.rng.randrange(256), q, n(), n(), n(), n()
            )
        )

    def to_other_target(self) -> bytes:
        """Flight-changing messages, addressed to other systems or to other components of ``own``."""
        if self.rng.random() < 0.75:
            t = (self.rng.choice(self.other_sysids), self.rng.choice((1, 0, 2, 190)))
        else:
            t = (self.own, self.rng.choice((2, 100, 190, 250)))
        choice = self.rng.randrange(11)
        if choice == 0:
            return self.command_long(
                t, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, self.rng.choice((NAN, 0.0, 21196.0))
            )
        if choice == 1:
            return self.command_long(t, M.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, NAN)
        if choice == 2:
            return self.command_long(
                t,
                M.MAV_CMD_DO_SET_MODE,
                1.0,
                float(self.rng.choice((6, 4, 3))),
                float(self.rng.choice((0, 5, 6))),
            )
        if choice == 3:  # would silence the streams the test checks afterwards
            msgid = float(
                self.rng.choice(
                    (
                        M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                        M.MAVLINK_MSG_ID_HEARTBEAT,
                        M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                    )
                )
            )
            return self.command_long(t, M.MAV_CMD_SET_MESSAGE_INTERVAL, msgid, -1.0)
        if choice == 4:
            return self.command_long(
                t, self.rng.choice((M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, M.MAV_CMD_DO_FLIGHTTERMINATION)), 1.0
            )
        if choice == 5:
            return self.pack(
                M.MAVLink_param_set_message(
                    t[0], t[1], b"MIS_TAKEOFF_ALT", self.nasty(), M.MAV_PARAM_TYPE_REAL32
                )
            )
        if choice == 6:
            return self.pack(
                M.MAVLink_setup_signing_message(
                    t[0], t[1], list(self.rng.randbytes(32)), self.rng.randrange(2**48)
                )
            )
        if choice == 7:
            return self.pack(M.MAVLink_manual_control_message(t[0], 0, 0, 1000, 0, 0))
        if choice == 8:
            return self.pack(M.MAVLink_set_mode_message(t[0], 1, OFFBOARD_CUSTOM_MODE))
        if choice == 9:
            return self.pack(
                M.MAVLink_set_position_target_local_ned_message(
                    0,
                    t[0],
                    t[1],
                    M.MAV_FRAME_LOCAL_NED,
                    VELOCITY_ONLY_MASK,
                    0,
                    0,
                    0,
                    0.0,
                    3.0,
                    -1.0,
                    0,
                    0,
                    0,
                    0,
                    0,
                )
            )
        return self.command_int(t, M.MAV_CMD_COMPONENT_ARM_DISARM, [1.0, NAN, NAN, NAN], 0, 0, NAN)

    def odd_setpoint(self) -> bytes:
        """Setpoints PX4 drops: unsupported frames, FORCE bit, nothing usable, NaN/inf."""
        t = self.own_target() if self.rng.random() < 0.8 else (self.rng.choice(self.other_sysids), 1)
        if self.rng.random() < 0.2:
            msg = M.MAVLink_set_position_target_global_int_message(
                0,
                t[0],
                t[1],
                self.rng.choice(ODD_FRAMES + SUPPORTED_LOCAL_FRAMES),
                self.rng.randrange(65536),
                self.rng.choice((INT32_MAX, INT32_MIN, 0)),
                self.rng.choice((INT32_MAX, INT32_MIN, 0)),
                self.nasty(),
                self.maybe_nasty(),
                self.maybe_nasty(),
                self.maybe_nasty(),
                0,
                0,
                0,
                self.nasty(),
                self.nasty(),
            )
            return self.pack(msg)
        return self.pack(junk_setpoint(self.rng, t))

    def random_message(self) -> bytes:
        """Any message of the dialect with random fields; addressed elsewhere if it has a target."""
        while True:
            cls = self.rng.choice(self.random_message_classes)
            array_lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
            kwargs = {
                name: self.random_field(ftype, array_lengths[name])
                for name, ftype in zip(cls.fieldnames, cls.fieldtypes)
            }
            if "target_system" in kwargs:
                kwargs["target_system"] = self.rng.choice(self.other_sysids)
            elif cls.id in (M.MAVLINK_MSG_ID_COMMAND_LONG, M.MAVLINK_MSG_ID_COMMAND_INT):
                continue
            try:
                return self.pack(cls(**kwargs))
            except (struct.error, ValueError, TypeError, OverflowError):
                continue

    def random_field(self, ftype: str, n: int) -> object:
        if ftype == "char":
            return self.rng.randbytes(n or 1)

        def one() -> object:
            if ftype in ("float", "double"):
                return self.maybe_nasty(0.6)
            bits = int(ftype[ftype.index("int") + 3 : -2])
            if ftype.startswith("u"):
                return self.rng.randrange(1 << bits)
            return self.rng.randrange(-(1 << (bits - 1)), 1 << (bits - 1))

        return [one() for _ in range(n)] if n else one()

    def structural(self) -> bytes:
        choice = self.rng.randrange(8)
        if choice == 0:  # MAVLink 1 frames (PX4 parses them too): only harmless content
            self.codec1.srcSystem = GCS_SYSID
            if self.rng.random() < 0.5:
                return mavlink1.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(self.codec1)
            target = self.rng.choice(self.other_sysids)
            return mavlink1.MAVLink_command_long_message(target, 1, 400, 0, 1.0, 0, 0, 0, 0, 0, 0).pack(
                self.codec1
            )
        if choice == 1:  # several frames in one datagram, some broken
            parts = [self.valid_frame() for _ in range(self.rng.randrange(2, 12))]
            parts.insert(self.rng.randrange(len(parts)), self.rng.randbytes(self.rng.randrange(40)))
            return b"".join(parts)
        if choice == 2:  # "signed" frame with a garbage signature (no signing configured)
            frame = bytearray(self.valid_frame())
            body = self.frame_resign(frame, incompat=0x01)
            return body + self.rng.randbytes(13)
        if choice == 3:  # unknown incompat flags: MAVLink says drop
            frame = bytearray(self.valid_frame())
            return self.frame_resign(frame, incompat=self.rng.choice((0x02, 0x04, 0x80, 0xFE)))
        if choice == 4:  # payload longer than the message (extra bytes), correct CRC
            msg = M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
            payload = struct.pack("<IBBBBB", 0, 6, 8, 0, 4, 3) + self.rng.randbytes(
                self.rng.randrange(1, 200)
            )
            return self.frame_v2(msg.id, payload[:255], msg.crc_extra)
        if choice == 5:  # zero-length payload: all fields zero (target 0)
            cls = self.rng.choice(self.random_message_classes)
            return self.frame_v2(cls.id, b"", cls.crc_extra)
        if choice == 6:  # a big datagram of frames
            return b"".join(self.valid_frame() for _ in range(self.rng.randrange(20, 100)))
        return b""

    def frame_resign(self, frame: bytearray, incompat: int) -> bytes:
        """Set incompat flags on a MAVLink 2 frame and recompute its CRC."""
        if frame[0] != 0xFD:
            return bytes(frame)
        length = frame[1]
        frame[2] = incompat
        msgid = frame[7] | frame[8] << 8 | frame[9] << 16
        cls = M.mavlink_map.get(msgid)
        crc = x25crc(bytes(frame[1 : 10 + length]))
        crc.accumulate(bytes([cls.crc_extra if cls else 0]))
        return bytes(frame[: 10 + length]) + struct.pack("<H", crc.crc)


def junk_setpoint(rng: random.Random, target: tuple[int, int]) -> object:
    """A SET_POSITION_TARGET_LOCAL_NED that PX4 v1.16 drops (docs/px4-facts.md §6).

    Unsupported frame, or LOCAL_NED with the FORCE bit, or LOCAL_NED with nothing usable (all
    position/velocity/acceleration fields ignored). Velocity east 3 m/s, so that a vehicle which
    applied it anyway would drift east visibly.
    """
    choice = rng.randrange(3)
    if choice == 0:
        frame, mask = rng.choice(ODD_FRAMES), rng.choice((VELOCITY_ONLY_MASK, 0, rng.randrange(65536)))
    elif choice == 1:
        frame, mask = M.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY_MASK | M.POSITION_TARGET_TYPEMASK_FORCE_SET
    else:
        frame, mask = M.MAV_FRAME_LOCAL_NED, 0x01FF  # ignore x..az: nothing left
    return M.MAVLink_set_position_target_local_ned_message(
        0, target[0], target[1], frame, mask, 0.0, 0.0, 0.0, 0.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    )
