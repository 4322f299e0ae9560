"""The mock vehicle on the wire, part 2: offboard setpoints and the loss failsafe, manual control,
bad input, signing and several vehicles in one process (pymavlink client, in-thread server).
"""

from __future__ import annotations

import math
import struct
import time

import pytest
from _mavclient import NAN, MavClient, wait_until
from _wire import ARM, FAST, HOLD, LAND, OFFBOARD, RTL, SET_MODE, TAKEOFF, arm, mode_is, start_offboard, take_off
from pymavlink.dialects.v20 import development as M

from mock_vehicle.model import Kinematics
from mock_vehicle.modes import NavMode, custom_mode_for
from mock_vehicle.params import MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32, PARAM_DEFS


# ---------------------------------------------------------------- offboard


def test_offboard_flight_and_loss_failsafe_timing(mock_env):
    # ideal kinematics: vx is 1.0 within 0.05 after 1 s (PX4's lag: test_mock_px4_dynamics.py)
    env = mock_env(params=FAST, kinematics=Kinematics.IDEAL)
    c = env.client
    take_off(env)
    start_offboard(env, (1.0, 0.0, 0.0))
    mode_is(c, OFFBOARD)
    t_end = time.monotonic() + 1.0
    last_sent = 0.0
    while time.monotonic() < t_end:  # 20 Hz, like MAVSDK
        c.velocity_ned(1.0, 0.0, 0.0)
        last_sent = time.monotonic()
        wait_until(lambda: time.monotonic() - last_sent >= 0.05, 0.2, "50 ms", pump=c.pump)
    lpn = c.latest("LOCAL_POSITION_NED")
    assert lpn.vx == pytest.approx(1.0, abs=0.05) and lpn.x > 0.5
    hb = c.wait_for("HEARTBEAT", 1.5, c.mark(), poll=lambda: c.velocity_ned(1.0, 0.0, 0.0))
    assert (hb.base_mode, hb.custom_mode, hb.system_status) == (145, OFFBOARD, M.MAV_STATE_ACTIVE)
    c.velocity_ned(1.0, 0.0, 0.0)
    last_sent = time.monotonic()
    mark = c.mark()
    # the stream stops here: COM_OF_LOSS_T (1.0 s) later the failsafe switches to RTL
    cm = c.wait_for("CURRENT_MODE", 2.0, mark, lambda m: m.custom_mode == RTL)
    t_failsafe = [r.t for r in c.timed("CURRENT_MODE", mark) if r.msg.custom_mode == RTL][0]
    assert t_failsafe - last_sent == pytest.approx(1.0, abs=0.15)  # COM_OF_LOSS_T, +-client latency
    assert cm.intended_custom_mode == OFFBOARD
    text = c.wait_for("STATUSTEXT", 0.5, mark, lambda m: m.text == "Failsafe activated\t")
    assert text.severity == M.MAV_SEVERITY_CRITICAL
    hb = c.wait_for("HEARTBEAT", 1.5, c.mark())
    assert (hb.custom_mode, hb.system_status, hb.base_mode) == (RTL, M.MAV_STATE_CRITICAL, 157)


def test_offboard_switch_needs_a_setpoint_newer_than_com_of_loss_t(mock_env):
    env = mock_env(params={**FAST, "COM_OF_LOSS_T": 0.3})
    c = env.client
    take_off(env)
    c.velocity_ned(0.0, 0.0, 0.0)
    wait_until(lambda: env.vehicle.state.setpoint is not None, 1.0, "setpoint received")
    wait_until(lambda: not env.vehicle.state.offboard_ok(env.vehicle.params), 2.0, "setpoint aged")
    mark = c.mark()
    c.command_long(SET_MODE, (1, 6, 0))
    wait_until(lambda: len(c.acks(SET_MODE, mark)) == 2, 1.0, "two ACKs")
    assert c.acks(SET_MODE, mark)[1].result == M.MAV_RESULT_TEMPORARILY_REJECTED


@pytest.mark.parametrize(
    ("frame", "mask", "vel", "text"),
    [
        (M.MAV_FRAME_LOCAL_OFFSET_NED, 0x9C7, (1.0, 0, 0), "coordinate frame 7 unsupported"),
        (M.MAV_FRAME_GLOBAL, 0x9C7, (1.0, 0, 0), "coordinate frame 0 unsupported"),
        (M.MAV_FRAME_LOCAL_NED, 0x9C7 | 512, (1.0, 0, 0), "force setpoint not supported"),
        (M.MAV_FRAME_LOCAL_NED, 0x9C7, (NAN, 0, 0), None),
        (M.MAV_FRAME_LOCAL_NED, 0x9C7, (math.inf, 0, 0), None),
        (M.MAV_FRAME_LOCAL_NED, 0xFFF & ~1024 & ~512, (1.0, 0, 0), "SET_POSITION_TARGET_LOCAL_NED invalid"),
    ],
)
def test_rejected_setpoints_are_not_proof_of_life(mock_env, frame, mask, vel, text):
    env = mock_env(params=FAST)
    c = env.client
    c.heartbeat()
    arm(c)  # armed on the ground is enough: switching to OFFBOARD now needs a valid setpoint
    mark = c.mark()
    c.send(M.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, 0, 0, 0, *vel, 0, 0, 0, 0, 0))
    c.command_long(SET_MODE, (1, 6, 0))
    wait_until(lambda: len(c.acks(SET_MODE, mark)) == 2, 1.0, "two ACKs")
    assert c.acks(SET_MODE, mark)[1].result == M.MAV_RESULT_TEMPORARILY_REJECTED
    if text is not None:
        wait_until(lambda: any(text in t for t in c.full_texts(mark)), 1.0, f"STATUSTEXT {text!r}")
    assert sum(v for k, v in env.vehicle.drops.items() if k.startswith("setpoint_")) == 1


def test_setpoints_disabled_by_mav_fwdextsp_and_filtered_on_target(mock_env):
    env = mock_env(params={**FAST, "MAV_FWDEXTSP": 0})
    c = env.client
    c.velocity_ned(0, 0, 0)
    c.velocity_ned(0, 0, 0, sysid=2)
    mark = c.mark()
    c.command_long(M.MAV_CMD_REQUEST_MESSAGE, (242,))
    c.ack(M.MAV_CMD_REQUEST_MESSAGE, mark)
    assert not env.vehicle.state.offboard_ok(env.vehicle.params)
    assert env.vehicle.drops["setpoint_disabled"] == 1


def test_body_frame_and_global_setpoints(mock_env):
    env = mock_env(params=FAST)
    c = env.client
    take_off(env)
    body_mask = 0x5C7  # MAVSDK set_velocity_body: vx, vy, vz and yaw rate
    c.send(M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, M.MAV_FRAME_BODY_NED, body_mask, 0, 0, 0, 0.5, 0, 0, 0, 0, 0, 0, 0))
    start_offboard(env, (0, 0, 0))
    origin = c.wait_for("GPS_GLOBAL_ORIGIN", 2.0)
    pos_mask = 0xDF8  # position only
    for _ in range(60):
        c.send(M.MAVLink_set_position_target_global_int_message(
            0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, pos_mask, origin.latitude,
            origin.longitude + 1000, 2.0, 0, 0, 0, 0, 0, 0, 0, 0))
        c.wait_for("LOCAL_POSITION_NED", 0.5, c.mark())
    lpn = c.latest("LOCAL_POSITION_NED")
    assert lpn.y > 1.0 and lpn.z < -1.2  # heading east to ~7.5 m, climbing to 2 m


def test_manual_control_enables_position_mode_and_its_loss_is_a_failsafe(mock_env):
    env = mock_env(params={"COM_RC_LOSS_T": 0.3})
    c = env.client
    c.heartbeat()
    mark = c.mark()

    def sticks() -> None:
        c.send(M.MAVLink_manual_control_message(1, 0, 0, 500, 0, 0))

    sticks()  # the first manual control source switches a fresh vehicle to Position (PX4)
    mode_is(c, custom_mode_for(NavMode.POSCTL), mark)
    sticks()
    arm(c)
    mark = c.mark()
    # sticks stop: after COM_RC_LOSS_T the NAV_RCL_ACT (2: Return) failsafe
    c.wait_for("STATUSTEXT", 2.0, mark, lambda m: m.text == "Failsafe activated\t")
    mode_is(c, RTL, mark)


# ---------------------------------------------------------------- bad input, signing, fleets


def test_garbage_never_crashes_and_is_counted(mock_env):
    env = mock_env()
    c = env.client
    good = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 242, *[NAN] * 6).pack(c.mav)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    unknown = bytearray(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(c.mav))
    unknown[7:10] = (60000).to_bytes(3, "little")  # a message id nobody knows
    for data in (b"", b"\x00" * 100, b"\xfd" * 5, bytes(bad_crc), good[:9], bytes(unknown),
                 bytes(range(256)) * 4, b"\xfe\x09" + bytes(20)):
        c.send_raw(data)
    mark = c.mark()
    c.command_long(M.MAV_CMD_REQUEST_MESSAGE, (242,))
    c.ack(M.MAV_CMD_REQUEST_MESSAGE, mark)
    drops = env.vehicle.drops
    assert drops["bad_crc"] >= 1 and drops["truncated"] >= 1 and drops["unknown_message"] >= 1
    assert env.server.thread.is_alive()


KEY = bytes(range(32))


def test_signing_signs_output_and_still_accepts_unsigned_input(mock_env):
    env = mock_env(signing_key=KEY, client_kwargs={"signing_key": KEY})
    c = env.client
    hb = c.wait_for("HEARTBEAT", 2.0)
    assert hb.get_header().incompat_flags & M.MAVLINK_IFLAG_SIGNED and hb._signed  # verified with KEY
    mark = c.mark()
    c.command_long(M.MAV_CMD_REQUEST_MESSAGE, (242,))  # unsigned, like MAVSDK
    assert c.ack(M.MAV_CMD_REQUEST_MESSAGE, mark).result == 0
    wrong = MavClient(signing_key=bytes(32))
    wrong.target = c.target
    try:
        wrong.command_long(ARM, (1,), sign=True)  # signed with the wrong key: dropped
        mark = c.mark()
        c.command_long(M.MAV_CMD_REQUEST_MESSAGE, (242,))
        c.ack(M.MAV_CMD_REQUEST_MESSAGE, mark)
        assert not env.vehicle.state.armed and env.vehicle.drops["bad_signature"] == 1
    finally:
        wrong.close()


def test_require_signing_drops_unsigned_input(mock_env):
    env = mock_env(signing_key=KEY, require_signing=True, client_kwargs={"signing_key": KEY})
    c = env.client
    c.wait_for("HEARTBEAT", 2.0)
    mark = c.mark()
    c.command_long(M.MAV_CMD_REQUEST_MESSAGE, (242,))  # unsigned
    c.command_long(M.MAV_CMD_REQUEST_MESSAGE, (49,), sign=True)
    c.ack(M.MAV_CMD_REQUEST_MESSAGE, mark)
    acks = c.acks(M.MAV_CMD_REQUEST_MESSAGE, mark)
    assert len(acks) == 1 and env.vehicle.drops["bad_signature"] == 1


def test_two_vehicles_have_own_ids_origins_and_filter_commands(mock_env):
    env = mock_env(count=2, first_sysid=7, onboard_to_client=False, spawns_ne_m=((0.0, 0.0), (0.0, 4.0)))
    c = env.client
    second = env.server.vehicle_addr(1)
    c.heartbeat()
    c.heartbeat(second)
    o7 = c.wait_for("GPS_GLOBAL_ORIGIN", 2.0, sysid=7)
    o8 = c.wait_for("GPS_GLOBAL_ORIGIN", 2.0, sysid=8)
    east_m = (o8.longitude - o7.longitude) * 1e-7 * 111_195.0 * math.cos(math.radians(o7.latitude * 1e-7))
    assert o7.latitude == o8.latitude and east_m == pytest.approx(4.0, abs=0.01)
    mark = c.mark()
    for addr in (c.target, second):  # like MAVSDK: every command to every remote
        c.command_long(ARM, (1,), sysid=8, target=addr)
    c.ack(ARM, mark, sysid=8)
    assert len(c.acks(ARM, mark)) == 1
    assert env.server.vehicle(1).state.armed and not env.server.vehicle(0).state.armed


def test_many_senders_do_not_multiply_the_output(mock_env):
    from mock_vehicle.server import MAX_PEERS_PER_LINK

    env = mock_env()
    senders = [env.new_client() for _ in range(MAX_PEERS_PER_LINK + 4)]
    for s in senders:
        s.heartbeat()
    last = senders[-1]
    last.wait_for("HEARTBEAT", 2.0)  # the newest peer is served ...
    link = env.vehicle.links[0]
    assert len(link.peers) == MAX_PEERS_PER_LINK and len(link.dests) == MAX_PEERS_PER_LINK + 1
    assert ("127.0.0.1", senders[0].port) not in link.peers  # ... the oldest was dropped
