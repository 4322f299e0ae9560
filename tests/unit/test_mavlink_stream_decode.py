"""The pymavlink backend decodes its two high-rate streams (LOCAL_POSITION_NED, ATTITUDE) itself;
pymavlink's own parser is the oracle: every datagram, intact or damaged, must leave the link in
the same state with the same drop counts either way."""

from __future__ import annotations

import logging
import math
import random

import numpy as np
import pytest
from pymavlink.dialects.v20 import development as M

from swarmlink.transport.mavlink_link import MavlinkVehicleLink
from swarmlink.transport.vehicle_link import parse_mavlink_url

PEER = ("127.0.0.1", 9)


class PymavlinkOnly(MavlinkVehicleLink):
    """The reference: every datagram through pymavlink's parser."""

    def _receive_stream(self, data: bytes, addr: tuple[str, int], now_s: float) -> bool:
        return False


def _link(cls: type[MavlinkVehicleLink]) -> MavlinkVehicleLink:
    link = cls(parse_mavlink_url("udpout://127.0.0.1:9"), 7, mission_origin=(47.0, 8.0, 400.0))
    link._peer = PEER
    return link


def _datagrams(rng: random.Random, count: int):
    sender = M.MAVLink(None, srcSystem=7, srcComponent=1)
    for _ in range(count):
        sender.srcSystem = 7 if rng.random() > 0.05 else 8
        sender.srcComponent = 1 if rng.random() > 0.05 else 2
        # zeros: MAVLink 2 drops a payload's trailing zero bytes, so some frames come short
        values = [rng.choice((0.0, -0.0, 1e-30, rng.uniform(-1e3, 1e3))) for _ in range(6)]
        kind = rng.choice((M.MAVLink_local_position_ned_message, M.MAVLink_attitude_message,
                           M.MAVLink_altitude_message))
        msg = kind(rng.randrange(2**32), *values)
        buf = bytearray(msg.pack(sender))
        damage = rng.random()
        if damage < 0.05:
            buf[rng.randrange(len(buf))] ^= 1 << rng.randrange(8)
        elif damage < 0.08:
            del buf[rng.randrange(len(buf)):]
        elif damage < 0.10:
            buf = buf + buf  # two frames in one datagram: left to pymavlink
        yield bytes(buf)


def _same_state(a: MavlinkVehicleLink, b: MavlinkVehicleLink) -> bool:
    sa, sb = a._state, b._state
    yaw_same = sa.yaw_rad == sb.yaw_rad or (math.isnan(sa.yaw_rad) and math.isnan(sb.yaw_rad))
    return (sa.position_s == sb.position_s and sa.updated_s == sb.updated_s and yaw_same
            and np.array_equal(sa.local_pos, sb.local_pos, equal_nan=True)
            and np.array_equal(sa.vel, sb.vel, equal_nan=True)
            and a.drops == b.drops and a.unread_datagrams == b.unread_datagrams)


@pytest.mark.parametrize("seed", [1, 2])
def test_stream_decoding_matches_pymavlink_on_intact_and_damaged_datagrams(seed, caplog):
    caplog.set_level(logging.ERROR, logger="swarmlink.transport.mavlink_link")
    fast, reference = _link(MavlinkVehicleLink), _link(PymavlinkOnly)
    rng = random.Random(seed)
    for k, data in enumerate(_datagrams(rng, 3000)):
        fast._receive(data, PEER, float(k))
        reference._receive(data, PEER, float(k))
        assert _same_state(fast, reference), f"datagram {k}: {data.hex()}"
    # the run exercised every outcome, so the comparison covered each branch
    for reason in ("bad_crc", "foreign_sysid", "foreign_compid", "truncated"):
        assert fast.drops[reason] > 0, reason
    assert fast._state.position_s > 0 and math.isfinite(fast._state.yaw_rad)
    for link in (fast, reference):
        link.close()
