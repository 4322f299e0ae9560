"""The mock vehicle on the wire: a pymavlink client over loopback UDP against an in-thread server.

HEARTBEAT encoding and rates, streams and their contents, SET_MESSAGE_INTERVAL / REQUEST_MESSAGE,
commands and their ACKs (results, addressing, target filtering, NaN-safety, retransmissions),
STATUSTEXT rules and GCS links, parameters, mission stubs, TIMESYNC / PING.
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


# ---------------------------------------------------------------- heartbeat and streams


def test_heartbeat_is_px4_and_streams_keep_their_rates(mock_env):
    env = mock_env()
    c = env.client
    hb = c.wait_for("HEARTBEAT", 2.0)
    assert (hb.type, hb.autopilot, hb.base_mode, hb.custom_mode, hb.system_status, hb.mavlink_version) == (
        M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 29, HOLD, M.MAV_STATE_STANDBY, 3)
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    mark = c.mark()
    t0 = time.monotonic()
    wait_until(lambda: time.monotonic() - t0 >= 3.0, 4.0, "3 s of telemetry", pump=c.pump)
    rates = {name: len(c.messages(name, mark)) / 3.0 for name in
             ("HEARTBEAT", "LOCAL_POSITION_NED", "SYS_STATUS", "EXTENDED_SYS_STATE", "ATTITUDE",
              "GLOBAL_POSITION_INT", "GPS_RAW_INT", "ALTITUDE")}
    expect = {"HEARTBEAT": 1, "LOCAL_POSITION_NED": 30, "SYS_STATUS": 5, "EXTENDED_SYS_STATE": 5,
              "ATTITUDE": 20, "GLOBAL_POSITION_INT": 10, "GPS_RAW_INT": 5, "ALTITUDE": 10}
    for name, hz in expect.items():
        assert abs(rates[name] - hz) <= max(0.1 * hz, 0.34), f"{name}: {rates[name]:.2f} Hz, want {hz}"
    seqs = [r.msg.get_seq() for r in c.received[mark:]]
    assert all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:]))  # one sequence per link, no gaps


def test_stream_contents_match_px4_fields(mock_env):
    # ideal kinematics: telemetry is exactly the truth (PX4's estimate: test_mock_px4_dynamics.py)
    env = mock_env(home=__import__("mock_vehicle.geo", fromlist=["GeoOrigin"]).GeoOrigin(47.0, 8.0, 500.0),
                   spawns_ne_m=((10.0, -20.0),),
                   kinematics=Kinematics.IDEAL)
    c = env.client
    origin = c.wait_for("GPS_GLOBAL_ORIGIN")
    home = c.wait_for("HOME_POSITION", 3.0)
    gpi = c.wait_for("GLOBAL_POSITION_INT")
    sys_status = c.wait_for("SYS_STATUS")
    ess = c.wait_for("EXTENDED_SYS_STATE")
    lpn = c.wait_for("LOCAL_POSITION_NED")
    gps = c.wait_for("GPS_RAW_INT")
    # the local origin is the vehicle's own spawn point, 10 m N and 20 m W of --home
    assert origin.latitude == home.latitude == gpi.lat
    assert origin.latitude > 470000000 and origin.longitude < 80000000 and origin.altitude == 500000
    assert (lpn.x, lpn.y, lpn.z) == (0.0, 0.0, 0.0)
    assert gpi.alt == 500000 and gpi.relative_alt == 0 and 0 <= gpi.hdg < 36000
    assert (home.x, home.y, home.z) == (0.0, 0.0, 0.0)
    assert gps.fix_type == 3 and gps.satellites_visible > 5
    needed = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_3D_MAG
              | M.MAV_SYS_STATUS_SENSOR_GPS | M.MAV_SYS_STATUS_AHRS | M.MAV_SYS_STATUS_SENSOR_BATTERY)
    for field in ("onboard_control_sensors_present", "onboard_control_sensors_enabled",
                  "onboard_control_sensors_health"):
        assert getattr(sys_status, field) & needed == needed
    assert sys_status.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
    assert (ess.landed_state, ess.vtol_state) == (M.MAV_LANDED_STATE_ON_GROUND, M.MAV_VTOL_STATE_UNDEFINED)


def test_health_failure_param_clears_prearm_and_health_bits(mock_env):
    env = mock_env(params={"MOCK_HEALTH_FAIL": 1})
    c = env.client
    s = c.wait_for("SYS_STATUS")
    assert not s.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
    assert not s.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    assert c.wait_for("HEARTBEAT").system_status == M.MAV_STATE_UNINIT
    c.heartbeat()
    mark = c.mark()
    c.command_long(ARM, (1,))
    assert c.ack(ARM, mark).result == M.MAV_RESULT_TEMPORARILY_REJECTED
    c.wait_for("STATUSTEXT", 1.0, mark, lambda m: "Arming denied" in m.text)


def test_set_message_interval_changes_rates_and_refuses_what_px4_refuses(mock_env):
    env = mock_env()
    c = env.client
    c.wait_for("HEARTBEAT")
    interval = M.MAV_CMD_SET_MESSAGE_INTERVAL
    cases = [
        ((M.MAVLINK_MSG_ID_HEARTBEAT, 500000), M.MAV_RESULT_FAILED),
        ((9999, 100000), M.MAV_RESULT_FAILED),
        ((M.MAVLINK_MSG_ID_ATTITUDE, 100000, 1), M.MAV_RESULT_FAILED),  # p3 must be 0/NaN
        ((M.MAVLINK_MSG_ID_ATTITUDE, NAN), M.MAV_RESULT_FAILED),
        ((M.MAVLINK_MSG_ID_ATTITUDE, -1), M.MAV_RESULT_ACCEPTED),
        ((M.MAVLINK_MSG_ID_VFR_HUD, 100000, 0, 0, 0, 0, 0), M.MAV_RESULT_ACCEPTED),
    ]
    for params, result in cases:
        mark = c.mark()
        c.command_long(interval, params)
        assert c.ack(interval, mark).result == result, params
    mark = c.mark()
    t0 = time.monotonic()
    wait_until(lambda: time.monotonic() - t0 >= 1.5, 2.0, "1.5 s", pump=c.pump)
    assert not c.messages("ATTITUDE", mark)  # stopped
    assert abs(len(c.messages("VFR_HUD", mark)) / 1.5 - 10.0) <= 1.5  # enabled at 10 Hz
    c.command_long(interval, (M.MAVLINK_MSG_ID_ATTITUDE, 0))  # back to the default 20 Hz
    mark = c.mark()
    c.command_long(M.MAV_CMD_GET_MESSAGE_INTERVAL, (M.MAVLINK_MSG_ID_ATTITUDE,))
    mi = c.wait_for("MESSAGE_INTERVAL", 1.0, mark)
    assert (mi.message_id, mi.interval_us) == (M.MAVLINK_MSG_ID_ATTITUDE, 50000)
    mark = c.mark()
    c.command_long(M.MAV_CMD_GET_MESSAGE_INTERVAL, (M.MAVLINK_MSG_ID_HEARTBEAT,))
    assert c.wait_for("MESSAGE_INTERVAL", 1.0, mark).interval_us == 1000000


def test_request_message_sends_the_message_before_the_ack(mock_env):
    env = mock_env()
    c = env.client
    c.wait_for("HEARTBEAT")
    for msg_id, name in [(148, "AUTOPILOT_VERSION"), (242, "HOME_POSITION"), (49, "GPS_GLOBAL_ORIGIN"),
                         (245, "EXTENDED_SYS_STATE"), (32, "LOCAL_POSITION_NED")]:
        mark = c.mark()
        c.command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, -1))
        c.ack(M.MAV_CMD_SET_MESSAGE_INTERVAL, mark)
        mark = c.mark()
        c.command_long(M.MAV_CMD_REQUEST_MESSAGE, (msg_id,))
        ack = c.ack(M.MAV_CMD_REQUEST_MESSAGE, mark)
        assert ack.result == 0
        order = [r.msg.get_type() for r in c.received[mark:]]
        assert name in order and order.index(name) < order.index("COMMAND_ACK"), order
    version = c.latest("AUTOPILOT_VERSION")
    assert version.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert version.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert not version.capabilities & M.MAV_PROTOCOL_CAPABILITY_FTP
    assert version.flight_sw_version == 0x011000FF
    mark = c.mark()
    c.command_long(M.MAV_CMD_REQUEST_MESSAGE, (9999,))
    assert c.ack(M.MAV_CMD_REQUEST_MESSAGE, mark).result == M.MAV_RESULT_DENIED
    mark = c.mark()
    c.command_long(519)  # REQUEST_PROTOCOL_VERSION: message 300, not in pymavlink's dialect
    assert c.ack(519, mark).result == 0
    unknown = [r.msg for r in c.received[mark:] if r.msg.get_type() == "UNKNOWN_300"]
    assert unknown, "PROTOCOL_VERSION (300) frame"
    frame = bytes(unknown[0].get_msgbuf())
    payload = frame[10:10 + frame[1]].ljust(22, b"\0")  # MAVLink 2 trims trailing zeros
    assert struct.unpack("<HHH", payload[:6]) == (200, 100, 200)


# ---------------------------------------------------------------- commands and ACKs


def test_ack_goes_to_the_sender_with_its_ids_and_not_to_other_peers(mock_env):
    env = mock_env()
    other = env.new_client(sysid=200, compid=1)
    other.heartbeat()
    sender = env.new_client(sysid=77, compid=42)
    mark_o = other.mark()
    mark = sender.mark()
    sender.command_long(M.MAV_CMD_REQUEST_MESSAGE, (242,))
    ack = sender.ack(M.MAV_CMD_REQUEST_MESSAGE, mark)
    assert (ack.target_system, ack.target_component, ack.progress, ack.result_param2) == (77, 42, 0, 0)
    assert ack.get_srcSystem() == 1 and ack.get_srcComponent() == 1
    other.wait_for("HEARTBEAT", 2.0, mark_o)  # the other peer does get telemetry ...
    assert not other.messages("COMMAND_ACK", mark_o)  # ... but not somebody else's ACK


def test_commands_for_other_systems_or_components_are_ignored(mock_env):
    env = mock_env()
    c = env.client
    c.wait_for("HEARTBEAT")
    mark = c.mark()
    c.command_long(ARM, (1,), sysid=2)
    c.command_long(ARM, (1,), compid=5)
    c.command_long(ARM, (1,), sysid=0)
    c.command_long(M.MAV_CMD_REQUEST_MESSAGE, (242,), compid=0)  # compid 0 is accepted
    c.ack(M.MAV_CMD_REQUEST_MESSAGE, mark)
    c.command_long(520, (1,), sysid=0)  # REQUEST_AUTOPILOT_CAPABILITIES also takes sysid 0
    c.ack(520, mark)
    assert not c.acks(ARM, mark) and not env.vehicle.state.armed


def test_unknown_command_is_unsupported_and_nan_params_are_safe(mock_env):
    env = mock_env()
    c = env.client
    mark = c.mark()
    c.command_long(31999)
    assert c.ack(31999, mark).result == M.MAV_RESULT_UNSUPPORTED
    mark = c.mark()
    c.command_long(ARM, (1, NAN, NAN, NAN, NAN, NAN, NAN))
    assert c.ack(ARM, mark).result == 0
    for cmd in (SET_MODE, M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LAND, M.MAV_CMD_DO_REPOSITION,
                M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_DO_SET_HOME):
        mark = c.mark()
        c.command_long(cmd, (math.inf, NAN, -math.inf, NAN, NAN, NAN, NAN))
        c.ack(cmd, mark)
    assert env.server.thread.is_alive()


def test_arm_disarm_results_and_texts(mock_env):
    env = mock_env(params=FAST)
    c = env.client
    c.heartbeat()
    mark = c.mark()
    c.command_long(ARM, (2,))  # neither arm nor disarm: a text and no ACK (PX4 v1.16)
    c.wait_for("STATUSTEXT", 1.0, mark)
    arm(c)
    arm(c)  # already armed: ACCEPTED
    hb = c.wait_for("HEARTBEAT", 2.0, c.mark())
    assert hb.base_mode == 157 and hb.system_status == M.MAV_STATE_ACTIVE
    mark = c.mark()
    c.command_long(ARM, (0,))
    assert c.ack(ARM, mark).result == 0
    c.wait_for("STATUSTEXT", 1.0, mark, lambda m: m.text == "Disarmed by external command\t")
    take_off(env)
    mark = c.mark()
    c.command_long(ARM, (0,))
    assert c.ack(ARM, mark).result == M.MAV_RESULT_TEMPORARILY_REJECTED
    c.wait_for("STATUSTEXT", 1.0, mark, lambda m: m.text == "Disarming denied: not landed\t"
               and m.severity == M.MAV_SEVERITY_CRITICAL)
    mark = c.mark()
    c.command_long(ARM, (0, 21196))  # forced: motors off in the air
    assert c.ack(ARM, mark).result == 0 and not env.vehicle.state.armed


def test_do_set_mode_sends_two_acks_and_rejects_offboard_without_setpoints_in_air(mock_env):
    env = mock_env(params=FAST)
    c = env.client
    mark = c.mark()
    c.command_long(SET_MODE, (1, 3, 0))  # POSCTL while disarmed: accepted
    wait_until(lambda: len(c.acks(SET_MODE, mark)) == 2, 1.0, "two ACKs")
    assert [a.result for a in c.acks(SET_MODE, mark)] == [0, 0]
    assert c.wait_for("HEARTBEAT", 2.0, c.mark()).system_status == M.MAV_STATE_UNINIT
    c.command_long(SET_MODE, (1, 4, 3))
    mode_is(c, HOLD, mark)
    take_off(env)
    mark = c.mark()
    c.command_long(SET_MODE, (129, 6, NAN))
    wait_until(lambda: len(c.acks(SET_MODE, mark)) == 2, 1.0, "two ACKs")
    assert [a.result for a in c.acks(SET_MODE, mark)] == [0, M.MAV_RESULT_TEMPORARILY_REJECTED]
    c.wait_for("STATUSTEXT", 1.0, mark, lambda m: "Switching to Offboard is currently not available" in m.text)
    mark = c.mark()
    c.command_long(SET_MODE, (1, 4, 99))
    wait_until(lambda: len(c.acks(SET_MODE, mark)) == 2, 1.0, "two ACKs")
    assert c.acks(SET_MODE, mark)[1].result == M.MAV_RESULT_TEMPORARILY_REJECTED


def test_set_mode_message_is_acked_as_do_set_mode(mock_env):
    env = mock_env()
    c = env.client
    mark = c.mark()
    c.send(M.MAVLink_set_mode_message(1, 1, custom_mode_for(NavMode.POSCTL)))
    assert c.ack(SET_MODE, mark).result == 0
    mode_is(c, custom_mode_for(NavMode.POSCTL), mark)


def test_retransmitted_takeoff_does_not_climb_twice(mock_env):
    env = mock_env(params=FAST)
    c = env.client
    c.heartbeat()
    arm(c)
    mark = c.mark()
    for _ in range(3):  # MAVSDK resends the identical COMMAND_LONG when an ACK is late
        c.command_long(M.MAV_CMD_NAV_TAKEOFF)
    wait_until(lambda: len(c.acks(M.MAV_CMD_NAV_TAKEOFF, mark)) == 3, 1.0, "three ACKs")
    assert c.texts(mark).count("Using default takeoff altitude: 1.0 m\t") == 1
    mode_is(c, HOLD, mark)
    wait_until(lambda: abs(env.vehicle.state.pos_ned_m[2] + 1.0) < 0.06, 3.0, "hover at 1 m")
    assert c.wait_for("EXTENDED_SYS_STATE", 1.0, c.mark()).landed_state == M.MAV_LANDED_STATE_IN_AIR


def test_takeoff_land_and_auto_disarm_on_the_wire(mock_env):
    env = mock_env(params={**FAST, "COM_DISARM_LAND": 0.5, "MPC_LAND_SPEED": 1.5})
    c = env.client
    take_off(env)
    mark = c.mark()
    c.command_long(M.MAV_CMD_NAV_LAND)
    assert c.ack(M.MAV_CMD_NAV_LAND, mark).result == 0
    c.wait_for("EXTENDED_SYS_STATE", 2.0, mark, lambda m: m.landed_state == M.MAV_LANDED_STATE_LANDING)
    c.wait_for("STATUSTEXT", 5.0, mark, lambda m: m.text == "Landing detected\t")
    c.wait_for("STATUSTEXT", 2.0, mark, lambda m: m.text == "Disarmed by landing\t")
    mode_is(c, HOLD, mark)
    hb = c.wait_for("HEARTBEAT", 2.0, c.mark())
    assert (hb.base_mode, hb.custom_mode, hb.system_status) == (29, HOLD, M.MAV_STATE_STANDBY)


def test_takeoff_while_disarmed_is_accepted_and_only_changes_mode(mock_env):
    env = mock_env()
    c = env.client
    mark = c.mark()
    c.command_long(M.MAV_CMD_NAV_TAKEOFF)
    assert c.ack(M.MAV_CMD_NAV_TAKEOFF, mark).result == 0
    mode_is(c, TAKEOFF, mark)
    assert env.vehicle.state.landed


def test_rtl_and_reposition_commands(mock_env):
    env = mock_env(params={**FAST, "MPC_XY_CRUISE": 8.0})
    c = env.client
    take_off(env)
    origin = c.wait_for("GPS_GLOBAL_ORIGIN", 2.0)
    reposition = M.MAV_CMD_DO_REPOSITION
    mark = c.mark()
    c.command_int(reposition, M.MAV_FRAME_GLOBAL_INT, (NAN, 0), origin.latitude, origin.longitude, 490.0)
    assert c.ack(reposition, mark).result == M.MAV_RESULT_UNSUPPORTED  # CHANGE_MODE flag missing
    mark = c.mark()
    c.command_int(reposition, M.MAV_FRAME_GLOBAL_INT, (NAN, 1), 0x7FF80000, 0x7FF80000, 490.0)
    assert c.ack(reposition, mark).result == M.MAV_RESULT_DENIED  # NaN sent as int
    mark = c.mark()
    target_lat = origin.latitude + 900  # ~10 m north
    c.command_int(reposition, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, (NAN, 1, 0, NAN), target_lat,
                  origin.longitude, 3.0)
    assert c.ack(reposition, mark).result == 0
    wait_until(lambda: abs(c.latest("LOCAL_POSITION_NED").x - 10.0) < 0.2
               and abs(c.latest("LOCAL_POSITION_NED").z + 3.0) < 0.2, 8.0, "reposition reached",
               pump=c.pump)
    mark = c.mark()
    c.command_long(M.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    assert c.ack(M.MAV_CMD_NAV_RETURN_TO_LAUNCH, mark).result == 0
    mode_is(c, RTL, mark)
    c.wait_for("STATUSTEXT", 1.0, mark, lambda m: m.text == "Returning to launch\t"
               or m.text.startswith("RTL: start return"))
    hb = c.wait_for("HEARTBEAT", 2.0, c.mark())
    assert hb.custom_mode == RTL and hb.system_status == M.MAV_STATE_ACTIVE  # commanded: not CRITICAL


def test_flight_termination_and_home_commands(mock_env):
    env = mock_env()
    c = env.client
    mark = c.mark()
    c.command_long(M.MAV_CMD_DO_FLIGHTTERMINATION, (1,))
    assert c.ack(M.MAV_CMD_DO_FLIGHTTERMINATION, mark).result == M.MAV_RESULT_DENIED  # disarmed
    mark = c.mark()
    c.command_long(M.MAV_CMD_DO_SET_HOME, (0, NAN, NAN, NAN, NAN, NAN, NAN))
    assert c.ack(M.MAV_CMD_DO_SET_HOME, mark).result == M.MAV_RESULT_DENIED  # no coordinates
    mark = c.mark()
    c.command_long(M.MAV_CMD_DO_SET_HOME, (0, NAN, NAN, NAN, 95.0, 8.0, 500.0))
    assert c.ack(M.MAV_CMD_DO_SET_HOME, mark).result == M.MAV_RESULT_DENIED  # latitude out of range
    mark = c.mark()
    c.command_long(M.MAV_CMD_DO_CHANGE_ALTITUDE, (NAN,))
    assert c.ack(M.MAV_CMD_DO_CHANGE_ALTITUDE, mark).result == M.MAV_RESULT_DENIED
    mark = c.mark()
    c.command_long(M.MAV_CMD_DO_SET_HOME, (1,))
    assert c.ack(M.MAV_CMD_DO_SET_HOME, mark).result == 0


# ---------------------------------------------------------------- STATUSTEXT and GCS links


def test_statustext_only_after_a_gcs_heartbeat(mock_env):
    env = mock_env()
    c = env.client
    mark = c.mark()
    c.command_long(ARM, (1,))
    c.ack(ARM, mark)
    c.command_long(ARM, (0,))
    wait_until(lambda: len(c.acks(ARM, mark)) == 2, 1.0, "both ACKs")
    assert not c.messages("STATUSTEXT", mark)  # ACKs yes, texts no
    c.heartbeat()
    c.wait_for("HEARTBEAT", 2.0, c.mark())
    mark = c.mark()
    c.command_long(ARM, (1,))
    c.wait_for("STATUSTEXT", 1.0, mark, lambda m: m.text == "Armed by external command\t"
               and m.severity == M.MAV_SEVERITY_INFO and m.id == 0)


def test_long_statustext_is_split_in_50_byte_chunks(mock_env):
    env = mock_env()
    c = env.client
    c.heartbeat()
    c.command_long(SET_MODE, (1, 3, 0))
    mark = c.mark()
    c.command_long(ARM, (1,))
    c.ack(ARM, mark)
    chunks = wait_until(lambda: len(c.messages("STATUSTEXT", mark)) >= 2 and c.messages("STATUSTEXT", mark),
                        1.0, "two STATUSTEXT chunks")
    assert chunks[0].text == "Arming denied: Resolve system health failures firs"
    assert chunks[1].text == "t\t" and chunks[0].id == chunks[1].id != 0
    assert (chunks[0].chunk_seq, chunks[1].chunk_seq) == (0, 1)


def test_gcs_link_streams_forwards_heartbeats_and_reports_gcs_loss(mock_env):
    env = mock_env(gcs=True, params={"COM_DL_LOSS_T": 1})
    api, gcs = env.client, env.gcs
    assert gcs is not None
    gcs.wait_for("HEARTBEAT", 2.0)
    gcs.wait_for("VFR_HUD", 1.0)  # the GCS link has PX4's NORMAL-mode stream set
    assert not api.messages("VFR_HUD")
    mark = api.mark()
    gcs.heartbeat()
    api.wait_for("HEARTBEAT", 2.0, mark, sysid=245, what="GCS heartbeat forwarded to the API link")
    api.heartbeat()
    mark_g = gcs.mark()
    api.command_long(M.MAV_CMD_REQUEST_MESSAGE, (242,))
    api.ack(M.MAV_CMD_REQUEST_MESSAGE, mark)
    assert not gcs.messages("COMMAND_ACK", mark_g)  # ACKs stay on their link
    # silence on the GCS link for > COM_DL_LOSS_T, then a heartbeat again
    api.wait_for("STATUSTEXT", 4.0, mark, lambda m: m.text == "Connection to ground station lost\t",
                 poll=api.heartbeat)
    mark = api.mark()
    gcs.heartbeat()
    api.wait_for("STATUSTEXT", 2.0, mark, lambda m: m.text == "GCS connection regained\t")


def test_udpout_client_learned_from_its_first_message(mock_env):
    env = mock_env(onboard_to_client=False)  # nowhere configured to send: like MAVSDK udpout
    c = env.client
    assert c.mark() == 0  # it has nowhere to send until it hears from us
    c.heartbeat()
    c.wait_for("HEARTBEAT", 2.0)
    c.wait_for("LOCAL_POSITION_NED", 1.0)


# ---------------------------------------------------------------- parameters


def test_param_list_read_and_bytewise_int32(mock_env):
    env = mock_env(params={"MIS_TAKEOFF_ALT": 3.5})
    c = env.client
    mark = c.mark()
    c.send(M.MAVLink_param_request_list_message(1, 1))
    values = wait_until(lambda: len(c.messages("PARAM_VALUE", mark)) >= len(PARAM_DEFS)
                        and c.messages("PARAM_VALUE", mark), 2.0, "all PARAM_VALUEs")
    assert sorted(v.param_index for v in values) == list(range(len(PARAM_DEFS)))
    assert {v.param_count for v in values} == {len(PARAM_DEFS)}
    by_name = {v.param_id: v for v in values}
    auto = by_name["SYS_AUTOSTART"]
    assert auto.param_type == MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", auto.param_value))[0] == 10040
    assert by_name["MIS_TAKEOFF_ALT"].param_value == 3.5
    assert by_name["MAV_SYS_ID"].param_type == MAV_PARAM_TYPE_INT32
    for index, name in [(-1, b"RTL_RETURN_ALT"), (by_name["COM_OF_LOSS_T"].param_index, b"")]:
        mark = c.mark()
        c.send(M.MAVLink_param_request_read_message(1, 1, name, index))
        c.wait_for("PARAM_VALUE", 1.0, mark)
    mark = c.mark()
    c.send(M.MAVLink_param_request_read_message(1, 1, b"NO_SUCH", -1))
    c.send(M.MAVLink_param_request_read_message(1, 1, b"", 999))
    c.command_long(M.MAV_CMD_REQUEST_MESSAGE, (242,))
    c.ack(M.MAV_CMD_REQUEST_MESSAGE, mark)
    assert not c.messages("PARAM_VALUE", mark)  # unknown: no answer


def test_param_set_echoes_exact_value_and_type_and_drives_the_model(mock_env):
    env = mock_env()
    c = env.client
    mark = c.mark()
    c.send(M.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", 1.25, MAV_PARAM_TYPE_REAL32))
    echo = c.wait_for("PARAM_VALUE", 1.0, mark)
    assert (echo.param_id, echo.param_value, echo.param_type) == ("MIS_TAKEOFF_ALT", 1.25, MAV_PARAM_TYPE_REAL32)
    wire = struct.unpack("<f", struct.pack("<i", 4))[0]
    mark = c.mark()
    c.send(M.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", wire, MAV_PARAM_TYPE_INT32))
    echo = c.wait_for("PARAM_VALUE", 1.0, mark)
    assert struct.unpack("<i", struct.pack("<f", echo.param_value))[0] == 4
    assert env.vehicle.params["COM_OBL_RC_ACT"] == 4
    mark = c.mark()
    c.send(M.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", 2.0, MAV_PARAM_TYPE_INT32))  # wrong type
    c.send(M.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", NAN, MAV_PARAM_TYPE_REAL32))
    c.send(M.MAVLink_param_set_message(1, 1, b"NOPE", 2.0, MAV_PARAM_TYPE_REAL32))
    c.send(M.MAVLink_param_set_message(2, 1, b"MIS_TAKEOFF_ALT", 9.0, MAV_PARAM_TYPE_REAL32))  # not us
    c.command_long(M.MAV_CMD_REQUEST_MESSAGE, (242,))
    c.ack(M.MAV_CMD_REQUEST_MESSAGE, mark)
    assert not c.messages("PARAM_VALUE", mark)
    assert env.vehicle.params["MIS_TAKEOFF_ALT"] == 1.25
    c.heartbeat()
    mark = c.mark()
    c.command_long(M.MAV_CMD_NAV_TAKEOFF)
    c.wait_for("STATUSTEXT", 1.0, mark, lambda m: m.text == "Using default takeoff altitude: 1.2 m\t")


# ---------------------------------------------------------------- missions, timesync, ping


def test_mission_downloads_are_empty_and_uploads_refused(mock_env):
    env = mock_env()
    c = env.client
    for mission_type in (0, 1, 2):
        mark = c.mark()
        c.send(M.MAVLink_mission_request_list_message(1, 1, mission_type))
        count = c.wait_for("MISSION_COUNT", 1.0, mark)
        assert (count.count, count.mission_type, count.target_system, count.target_component) == (
            0, mission_type, 245, 190)
    mark = c.mark()
    c.send(M.MAVLink_mission_clear_all_message(1, 1, 0))
    assert c.wait_for("MISSION_ACK", 1.0, mark).type == M.MAV_MISSION_ACCEPTED
    mark = c.mark()
    c.send(M.MAVLink_mission_count_message(1, 1, 3, 0))
    assert c.wait_for("MISSION_ACK", 1.0, mark).type == M.MAV_MISSION_UNSUPPORTED
    assert not c.messages("MISSION_REQUEST_INT", mark)


def test_timesync_ping_and_system_time(mock_env):
    env = mock_env()
    c = env.client
    mark = c.mark()
    c.send(M.MAVLink_timesync_message(0, 123456789))
    ts = c.wait_for("TIMESYNC", 1.0, mark)
    assert ts.ts1 == 123456789 and ts.tc1 > 0
    c.send(M.MAVLink_timesync_message(5, 42))  # an answer to a request we never made: ignored
    c.send(M.MAVLink_ping_message(777, 9, 0, 0))
    ping = c.wait_for("PING", 1.0, mark)
    assert (ping.time_usec, ping.seq, ping.target_system, ping.target_component) == (777, 9, 245, 190)
    st = c.wait_for("SYSTEM_TIME", 2.0)
    assert abs(st.time_unix_usec / 1e6 - time.time()) < 5.0


def test_a_refused_command_resent_after_the_cause_is_fixed_is_evaluated_again(mock_env):
    env = mock_env()
    c = env.client
    c.command_long(SET_MODE, (1, 6, 0))  # Offboard while disarmed: accepted, but cannot arm yet
    mark = c.mark()
    c.command_long(ARM, (1,))
    assert c.ack(ARM, mark).result == M.MAV_RESULT_TEMPORARILY_REJECTED
    c.velocity_ned(0.0, 0.0, 0.0)
    mark = c.mark()
    c.command_long(ARM, (1,))  # byte-identical resend, now with a setpoint
    assert c.ack(ARM, mark).result == M.MAV_RESULT_ACCEPTED
