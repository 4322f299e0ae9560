"""Wire-test helpers shared by the pymavlink test files of the mock vehicle."""

from __future__ import annotations

from _mavclient import MavClient, wait_until
from pymavlink.dialects.v20 import development as M

from mock_vehicle.modes import NavMode, custom_mode_for

__all__ = ["ARM", "FAST", "HOLD", "LAND", "OFFBOARD", "RTL", "SET_MODE", "TAKEOFF", "arm", "mode_is",
           "start_offboard", "take_off"]

HOLD = custom_mode_for(NavMode.AUTO_LOITER)
OFFBOARD = custom_mode_for(NavMode.OFFBOARD)
RTL = custom_mode_for(NavMode.AUTO_RTL)
TAKEOFF = custom_mode_for(NavMode.AUTO_TAKEOFF)
LAND = custom_mode_for(NavMode.AUTO_LAND)
FAST = {"MIS_TAKEOFF_ALT": 1.0, "MPC_TKO_SPEED": 3.0}

ARM = M.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = M.MAV_CMD_DO_SET_MODE


def arm(client: MavClient, expect: int = M.MAV_RESULT_ACCEPTED, sysid: int = 1) -> None:
    mark = client.mark()
    client.command_long(ARM, (1,), sysid=sysid)
    assert client.ack(ARM, mark).result == expect


def mode_is(client: MavClient, custom: int, since: int = 0) -> object:
    return client.wait_for("CURRENT_MODE", 3.0, since, lambda m: m.custom_mode == custom,
                           what=f"CURRENT_MODE custom_mode {custom:#x}")


def take_off(env: object) -> None:
    c = env.client  # type: ignore[attr-defined]
    c.heartbeat()
    arm(c)
    mark = c.mark()
    c.command_long(M.MAV_CMD_NAV_TAKEOFF)
    assert c.ack(M.MAV_CMD_NAV_TAKEOFF, mark).result == 0
    mode_is(c, HOLD, mark)  # takeoff finished: Hold


def start_offboard(env: object, vel: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
    c = env.client  # type: ignore[attr-defined]
    c.velocity_ned(*vel)
    mark = c.mark()
    c.command_long(SET_MODE, (1, 6, 0))
    acks = wait_until(lambda: len(c.acks(SET_MODE, mark)) >= 2 and c.acks(SET_MODE, mark), 2.0, "two ACKs")
    assert [a.result for a in acks] == [0, 0]


