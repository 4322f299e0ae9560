"""What the mock sends: the telemetry messages, their field contents and default rates.

Owns: one builder per message id (``TelemetryBuilder.build``), the default stream tables of the
two PX4 link modes (docs/px4-facts.md §3, ONBOARD for the API link, NORMAL for the GCS link) and
the AUTOPILOT_VERSION contents. Builders read a ``Snapshot`` of one vehicle at one instant and
return a pymavlink message object; packing and sockets belong to
``link.py``, scheduling to ``server.py``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import development as mavlink

from mock_vehicle.geo import GeoOrigin
from mock_vehicle.model import Kinematics, VehicleState
from mock_vehicle.modes import NavMode, base_mode_for, custom_mode_for

__all__ = [
    "AUTOPILOT_CAPABILITIES",
    "FLIGHT_SW_VERSION",
    "GCS_STREAMS_HZ",
    "ONBOARD_STREAMS_HZ",
    "REQUESTABLE_ONLY",
    "Snapshot",
    "TelemetryBuilder",
    "standard_mode_for",
]

M = mavlink

#: Default rates of the API/onboard link [Hz]: the "recommended mock minimum" of
#: docs/px4-facts.md §3, plus SYSTEM_TIME and CURRENT_MODE as PX4 streams them on that link.
ONBOARD_STREAMS_HZ: dict[int, float] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 20.0,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 20.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: 1.0,
    M.MAVLINK_MSG_ID_ALTITUDE: 10.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    M.MAVLINK_MSG_ID_CURRENT_MODE: 0.5,
}

#: Default rates of the GCS link [Hz] (PX4's NORMAL mode column of §3).
GCS_STREAMS_HZ: dict[int, float] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 15.0,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: 1.0,
    M.MAVLINK_MSG_ID_ALTITUDE: 1.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    M.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    M.MAVLINK_MSG_ID_CURRENT_MODE: 0.5,
}

#: Messages that REQUEST_MESSAGE can produce but that cannot be streamed.
REQUESTABLE_ONLY = frozenset({M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 300})

AUTOPILOT_CAPABILITIES = (
    M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | M.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
    | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)  # no FTP, fence or rally: the mock only answers their downloads with "empty"
#    (docs/px4-facts.md §5.1)

#: v1.16.0, FIRMWARE_VERSION_TYPE_OFFICIAL: (major<<24)|(minor<<16)|(patch<<8)|255.
FLIGHT_SW_VERSION = (1 << 24) | (16 << 16) | (0 << 8) | 255

_SENSORS = (
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | M.MAV_SYS_STATUS_SENSOR_GPS
    | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | M.MAV_SYS_STATUS_AHRS
    | M.MAV_SYS_STATUS_SENSOR_BATTERY
)
#: What MOCK_HEALTH_FAIL marks unhealthy (MAVSDK then reports accelerometer calibration not ok).
_FAULTY = M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_AHRS

_STANDARD_MODES = {
    NavMode.POSCTL: M.MAV_STANDARD_MODE_POSITION_HOLD,
    NavMode.AUTO_RTL: M.MAV_STANDARD_MODE_SAFE_RECOVERY,
    NavMode.AUTO_MISSION: M.MAV_STANDARD_MODE_MISSION,
    NavMode.AUTO_LAND: M.MAV_STANDARD_MODE_LAND,
    NavMode.AUTO_TAKEOFF: M.MAV_STANDARD_MODE_TAKEOFF,
}

_UINT16_MAX = 0xFFFF
_GRAVITY_M_S2 = 9.81
_INT16_MAX = 0x7FFF
_NAN = float("nan")
_NAN21 = [_NAN] * 21


def standard_mode_for(mode: NavMode) -> int:
    """CURRENT_MODE.standard_mode as PX4 reports it (§14; Hold and Offboard are NON_STANDARD)."""
    return int(_STANDARD_MODES.get(mode, M.MAV_STANDARD_MODE_NON_STANDARD))


_INT32_MAX = 2**31 - 1


def _i32(x: float) -> int:
    """Round into int32 range (a wild home or target must not make a field unpackable)."""
    if not math.isfinite(x):
        return 0
    v = int(round(x))
    return -_INT32_MAX if v < -_INT32_MAX else _INT32_MAX if v > _INT32_MAX else v


def _deg_e7(deg: float) -> int:
    return _i32(deg * 1e7)


def _mm(metres: float) -> int:
    return _i32(metres * 1000.0)


def _i16(x: float) -> int:
    if not math.isfinite(x):
        return 0
    v = int(round(x))
    return -_INT16_MAX if v < -_INT16_MAX else _INT16_MAX if v > _INT16_MAX else v


def _u16(x: float) -> int:
    if not math.isfinite(x):
        return 0
    v = int(round(x))
    return 0 if v < 0 else 0xFFFE if v > 0xFFFE else v


def _tilt(snap: Snapshot) -> tuple[float, float]:
    """(roll, pitch) [rad] a multicopter needs for its current horizontal acceleration."""
    s = snap.state
    if not s.armed or s.landed:
        return 0.0, 0.0
    # with PX4 kinematics the thrust's acceleration (drag needs a tilt at constant speed)
    an, ae, _ = s.acc_lag_m_s2 if s.kinematics is Kinematics.PX4 else s.acc_ned_m_s2
    c, si = math.cos(snap.yaw_rad), math.sin(snap.yaw_rad)
    forward, right = c * an + si * ae, -si * an + c * ae
    return math.atan2(right, _GRAVITY_M_S2), -math.atan2(forward, _GRAVITY_M_S2)


def _quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) of the ZYX Euler angles (yaw, then pitch, then roll)."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


@dataclass
class Snapshot:
    """One vehicle at one instant, as its telemetry reports it."""

    state: VehicleState
    """The model state (the truth) at its last step."""
    params: Mapping[str, float]
    origin: GeoOrigin
    time_boot_ms: int
    pos_ned_m: tuple[float, float, float]
    """Reported position [m; local NED]: the truth extrapolated to now, plus the estimator's
    error with PX4 kinematics (every position-derived field uses it)."""
    vel_ned_m_s: tuple[float, float, float]
    """Reported velocity [m/s; local NED], likewise."""
    yaw_rad: float
    _latlon: tuple[float, float] | None = field(default=None, repr=False)

    @property
    def latlon(self) -> tuple[float, float]:
        """(lat_deg, lon_deg) of the position, computed once."""
        if self._latlon is None:
            self._latlon = self.origin.reproject(self.pos_ned_m[0], self.pos_ned_m[1])
        return self._latlon

    @property
    def alt_amsl_m(self) -> float:
        return self.origin.alt_m - self.pos_ned_m[2]

    @property
    def home_alt_amsl_m(self) -> float:
        return self.origin.alt_m - self.state.home_ned_m[2]


class TelemetryBuilder:
    """Builds the messages of one vehicle (system id, origin, time base fixed at creation)."""

    def __init__(self, sysid: int, origin: GeoOrigin) -> None:
        self.sysid = sysid
        self.origin = origin
        self._builders: dict[int, Callable[[Snapshot], object]] = {
            M.MAVLINK_MSG_ID_HEARTBEAT: self.heartbeat,
            M.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._extended_sys_state,
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position_ned,
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position_int,
            M.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._attitude_quaternion,
            M.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            M.MAVLINK_MSG_ID_GPS_RAW_INT: self._gps_raw_int,
            M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: self._gps_global_origin,
            M.MAVLINK_MSG_ID_ALTITUDE: self._altitude,
            M.MAVLINK_MSG_ID_BATTERY_STATUS: self._battery_status,
            M.MAVLINK_MSG_ID_SYSTEM_TIME: self._system_time,
            M.MAVLINK_MSG_ID_VFR_HUD: self._vfr_hud,
            M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: self._position_target_local_ned,
            M.MAVLINK_MSG_ID_ODOMETRY: self._odometry,
            M.MAVLINK_MSG_ID_MISSION_CURRENT: self._mission_current,
            M.MAVLINK_MSG_ID_CURRENT_MODE: self.current_mode,
            M.MAVLINK_MSG_ID_SCALED_PRESSURE: self._scaled_pressure,
            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
        }

    @property
    def message_ids(self) -> frozenset[int]:
        """Every message id ``build`` can produce."""
        return frozenset(self._builders)

    def build(self, msg_id: int, snap: Snapshot) -> object | None:
        """The message ``msg_id`` for ``snap``, or None if the mock cannot produce it."""
        builder = self._builders.get(msg_id)
        return None if builder is None else builder(snap)

    # ---- builders

    def heartbeat(self, snap: Snapshot) -> object:
        s = snap.state
        p = snap.params
        return M.MAVLink_heartbeat_message(
            int(p["MAV_TYPE"]) & 0xFF,
            M.MAV_AUTOPILOT_PX4,
            base_mode_for(s.mode, s.armed, s.offboard_ok(p)),
            custom_mode_for(s.mode),
            int(s.system_status(p)),
            3,
        )

    def current_mode(self, snap: Snapshot) -> object:
        s = snap.state
        return M.MAVLink_current_mode_message(
            standard_mode_for(s.mode), custom_mode_for(s.mode), custom_mode_for(s.user_mode)
        )

    def _sys_status(self, snap: Snapshot) -> object:
        p = snap.params
        health = _SENSORS & ~_FAULTY if p["MOCK_HEALTH_FAIL"] != 0 else _SENSORS
        if snap.state.arming_ok(p):
            health |= M.MAV_SYS_STATUS_PREARM_CHECK
        return M.MAVLink_sys_status_message(
            _SENSORS, _SENSORS, health, 100, 16200, 50, 100, 0, 0, 0, 0, 0, 0, 0, 0, 0
        )

    def _extended_sys_state(self, snap: Snapshot) -> object:
        return M.MAVLink_extended_sys_state_message(
            M.MAV_VTOL_STATE_UNDEFINED, int(snap.state.landed_state)
        )

    def _local_position_ned(self, snap: Snapshot) -> object:
        x, y, z = snap.pos_ned_m
        vx, vy, vz = snap.vel_ned_m_s
        return M.MAVLink_local_position_ned_message(snap.time_boot_ms, x, y, z, vx, vy, vz)

    def _heading_cdeg(self, snap: Snapshot) -> int:
        return int(round(math.degrees(snap.yaw_rad) * 100.0)) % 36000

    def _global_position_int(self, snap: Snapshot) -> object:
        lat, lon = snap.latlon
        vx, vy, vz = snap.vel_ned_m_s
        return M.MAVLink_global_position_int_message(
            snap.time_boot_ms,
            _deg_e7(lat),
            _deg_e7(lon),
            _mm(snap.alt_amsl_m),
            _mm(snap.alt_amsl_m - snap.home_alt_amsl_m),
            _i16(vx * 100.0),
            _i16(vy * 100.0),
            _i16(vz * 100.0),
            self._heading_cdeg(snap) % 36000,
        )

    def _attitude(self, snap: Snapshot) -> object:
        roll, pitch = _tilt(snap)
        return M.MAVLink_attitude_message(
            snap.time_boot_ms, roll, pitch, snap.yaw_rad, 0.0, 0.0, snap.state.yaw_rate_rad_s
        )

    def _attitude_quaternion(self, snap: Snapshot) -> object:
        roll, pitch = _tilt(snap)
        w, x, y, z = _quaternion(roll, pitch, snap.yaw_rad)
        return M.MAVLink_attitude_quaternion_message(
            snap.time_boot_ms, w, x, y, z, 0.0, 0.0, snap.state.yaw_rate_rad_s, [0.0, 0.0, 0.0, 0.0],
        )

    def _home_position(self, snap: Snapshot) -> object:
        s = snap.state
        lat, lon = self.origin.reproject(s.home_ned_m[0], s.home_ned_m[1])
        h = 0.5 * s.home_yaw_rad
        return M.MAVLink_home_position_message(
            _deg_e7(lat), _deg_e7(lon), _mm(snap.home_alt_amsl_m),
            s.home_ned_m[0], s.home_ned_m[1], s.home_ned_m[2],
            [math.cos(h), 0.0, 0.0, math.sin(h)], 0.0, 0.0, 0.0,
            snap.time_boot_ms * 1000,
        )

    def _gps_raw_int(self, snap: Snapshot) -> object:
        lat, lon = snap.latlon
        vn, ve, _ = snap.vel_ned_m_s
        speed = math.hypot(vn, ve)
        cog = int(round(math.degrees(math.atan2(ve, vn)) * 100.0)) % 36000 if speed > 0.1 else _UINT16_MAX
        alt_mm = _mm(snap.alt_amsl_m)
        return M.MAVLink_gps_raw_int_message(
            snap.time_boot_ms * 1000, M.GPS_FIX_TYPE_3D_FIX, _deg_e7(lat), _deg_e7(lon), alt_mm,
            80, 120, _u16(speed * 100.0), cog, 16, _i32(alt_mm + 47000.0), 500, 800, 200, 0, 0,
        )

    def _gps_global_origin(self, snap: Snapshot) -> object:
        o = self.origin
        return M.MAVLink_gps_global_origin_message(
            _deg_e7(o.lat_deg), _deg_e7(o.lon_deg), _mm(o.alt_m),
            snap.time_boot_ms * 1000,
        )

    def _altitude(self, snap: Snapshot) -> object:
        amsl = snap.alt_amsl_m
        height = -snap.pos_ned_m[2]
        return M.MAVLink_altitude_message(
            snap.time_boot_ms * 1000, amsl, amsl, -snap.pos_ned_m[2],
            amsl - snap.home_alt_amsl_m, height, height,
        )

    def _battery_status(self, snap: Snapshot) -> object:
        return M.MAVLink_battery_status_message(
            0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, _INT16_MAX,
            [4050, 4050, 4050, 4050] + [_UINT16_MAX] * 6, 50, -1, -1, 100, 0,
            M.MAV_BATTERY_CHARGE_STATE_OK, [0, 0, 0, 0], 0, 0,
        )

    def _system_time(self, snap: Snapshot) -> object:
        return M.MAVLink_system_time_message(int(time.time() * 1e6), snap.time_boot_ms)

    def _vfr_hud(self, snap: Snapshot) -> object:
        vn, ve, vd = snap.vel_ned_m_s
        speed = math.hypot(vn, ve)
        heading = int(round(math.degrees(snap.yaw_rad))) % 360
        throttle = 50 if snap.state.armed and not snap.state.landed else 0
        return M.MAVLink_vfr_hud_message(speed, speed, heading, throttle, snap.alt_amsl_m, -vd)

    def _position_target_local_ned(self, snap: Snapshot) -> object:
        s = snap.state
        if s.mode is NavMode.OFFBOARD and s.setpoint is not None:
            sp = s.setpoint
            x, y, z = sp.pos_ned_m
            vx, vy, vz = sp.vel_m_s
            ax, ay, az = sp.acc_m_s2
            yaw, yaw_rate = sp.yaw_rad, sp.yaw_rate_rad_s
        else:
            x, y, z = s.target_ned_m
            vx = vy = vz = ax = ay = az = yaw_rate = _NAN
            yaw = s.target_yaw_rad
        mask = 0
        for bit, value in zip((1, 2, 4, 8, 16, 32, 64, 128, 256, 1024, 2048),
                              (x, y, z, vx, vy, vz, ax, ay, az, yaw, yaw_rate)):
            if not math.isfinite(value):
                mask |= bit
        return M.MAVLink_position_target_local_ned_message(
            snap.time_boot_ms, M.MAV_FRAME_LOCAL_NED, mask, x, y, z, vx, vy, vz, ax, ay, az, yaw, yaw_rate
        )

    def _odometry(self, snap: Snapshot) -> object:
        x, y, z = snap.pos_ned_m
        vn, ve, vd = snap.vel_ned_m_s
        c, s = math.cos(snap.yaw_rad), math.sin(snap.yaw_rad)
        roll, pitch = _tilt(snap)
        return M.MAVLink_odometry_message(
            snap.time_boot_ms * 1000, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, x, y, z,
            list(_quaternion(roll, pitch, snap.yaw_rad)), c * vn + s * ve, -s * vn + c * ve, vd,
            0.0, 0.0, snap.state.yaw_rate_rad_s, _NAN21, _NAN21, 0, M.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100,
        )

    def _mission_current(self, snap: Snapshot) -> object:
        return M.MAVLink_mission_current_message(0, 0, M.MISSION_STATE_NO_MISSION, 0)

    def _scaled_pressure(self, snap: Snapshot) -> object:
        # ISA barometric formula: the pressure a perfect barometer would read at this altitude
        press_hpa = 1013.25 * (1.0 - 2.25577e-5 * snap.alt_amsl_m) ** 5.25588
        return M.MAVLink_scaled_pressure_message(snap.time_boot_ms, press_hpa, 0.0, 2000, 0)

    def _autopilot_version(self, snap: Snapshot) -> object:
        return M.MAVLink_autopilot_version_message(
            AUTOPILOT_CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 1,
            [0] * 8, [0] * 8, [0] * 8, 0, 0, 1000 + self.sysid - 1, [0] * 18,
        )
