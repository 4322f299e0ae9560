"""The mock's PX4 parameter set and its wire encoding.

Owns: the list of parameters (name, type, default, meaning), validation of values coming from
the command line or PARAM_SET, and PX4's *bytewise* INT32 encoding (docs/px4-facts.md §7: the
int32 bits travel inside PARAM_VALUE's float field). It must not know about sockets; each
``MockVehicle`` (``vehicle.py``) keeps one ``ParamStore`` and the model reads its limits from that mapping.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterator, Mapping
from dataclasses import dataclass

__all__ = [
    "MAV_PARAM_TYPE_INT32",
    "MAV_PARAM_TYPE_REAL32",
    "PARAM_DEFS",
    "ParamDef",
    "ParamStore",
    "decode_param_value",
    "default_params",
    "encode_param_value",
    "parse_param_assignment",
]

MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9

_INT32_MIN = -(2**31)
_INT32_MAX = 2**31 - 1


@dataclass(frozen=True)
class ParamDef:
    """One parameter as PX4 declares it."""

    name: str
    """PX4 name, at most 16 characters."""
    param_type: int
    """MAV_PARAM_TYPE_INT32 or MAV_PARAM_TYPE_REAL32 (PX4 has no other types)."""
    default: float
    """Default value (PX4 v1.16 / SIH SITL defaults, docs/px4-facts.md §5.3, §7 and §14)."""
    doc: str
    """What it does in the mock, with its unit."""


def _real(name: str, default: float, doc: str) -> ParamDef:
    return ParamDef(name, MAV_PARAM_TYPE_REAL32, float(default), doc)


def _int(name: str, default: int, doc: str) -> ParamDef:
    return ParamDef(name, MAV_PARAM_TYPE_INT32, float(default), doc)


#: Every parameter the mock serves, in PARAM_REQUEST_LIST order (stable indices).
PARAM_DEFS: tuple[ParamDef, ...] = (
    _int("COM_ARM_WO_GPS", 1, "allow arming without GPS (informational)"),
    _real("COM_DISARM_LAND", 2.0, "s landed before auto-disarm; <= 0 disables"),
    _real("COM_DISARM_PRFLT", 10.0, "s armed without takeoff before auto-disarm (+ COM_SPOOLUP_TIME); <= 0 disables"),
    _int("COM_DL_LOSS_T", 10, "s without GCS heartbeat before 'Connection to ground station lost'"),
    _real("COM_FAIL_ACT_T", 5.0, "s failsafe hold delay (not applied, as observed on PX4 SITL)"),
    _int("COM_HOME_EN", 1, "1: home is set on arming; 0: DO_SET_HOME is denied"),
    _int("COM_LOW_BAT_ACT", 3, "low battery action (informational; the battery never drains)"),
    _int("COM_OBL_RC_ACT", 0, "offboard-loss action: 0 Position 1 Altitude 2 Stabilized 3 Return 4 Land 5 Hold 6 Terminate 7 Disarm"),
    _real("COM_OF_LOSS_T", 1.0, "s without offboard setpoint before the offboard-loss failsafe"),
    _int("COM_RCL_EXCEPT", 0, "RC-loss exceptions bitmask (informational)"),
    _real("COM_RC_LOSS_T", 0.5, "s without MANUAL_CONTROL before manual control counts as lost"),
    _int("COM_RC_IN_MODE", 1, "manual control input mode (SITL sets 1)"),
    _real("COM_SPOOLUP_TIME", 1.0, "s of motor spool-up added to COM_DISARM_PRFLT"),
    _int("COM_TAKEOFF_ACT", 0, "action after takeoff: 0 Hold"),
    _int("MAV_COMP_ID", 1, "component id (read-only in the mock)"),
    _int("MAV_FWDEXTSP", 1, "1: accept external setpoints (SET_POSITION_TARGET_*); 0: drop them"),
    _int("MAV_SYS_ID", 1, "system id (read-only in the mock: the command line decides)"),
    _int("MAV_TYPE", 2, "MAV_TYPE reported in HEARTBEAT (2 quadrotor)"),
    _real("MC_YAWRATE_MAX", 200.0, "deg/s limit of commanded yaw rate (multicopter)"),
    _real("LNDMC_XY_VEL_MAX", 1.5, "m/s: px4 land detector, estimated horizontal speed below which it may land"),
    _real("LNDMC_Z_VEL_MAX", 0.25, "m/s: px4 land detector, estimated vertical speed below which it may land (2.5x once landed); landing needs a descent setpoint >= 1.1x this"),
    _real("MIS_TAKEOFF_ALT", 2.5, "m above the current altitude for NAV_TAKEOFF with NaN altitude"),
    _real("MOCK_ATT_TAU", 0.27, "mock only: s, px4 kinematics, first-order lag of the produced horizontal acceleration (attitude loop; fitted to PX4 SITL)"),
    _real("MOCK_EKF_DRIFT", 0.15, "mock only: m, px4, standard deviation of the position estimate's slow drift per axis (Gauss-Markov, clipped at 3x)"),
    _real("MOCK_EKF_DRIFT_T", 8.0, "mock only: s, px4, correlation time of that drift"),
    _real("MOCK_EKF_HDG_DR", 6.0, "mock only: deg, px4, standard deviation of the heading estimate's error in flight (it turns the velocity estimate)"),
    _real("MOCK_EKF_HDG_DRT", 10.0, "mock only: s, px4, correlation time of the heading estimate's error"),
    _real("MOCK_EKF_HDG_OFS", 7.0, "mock only: deg, px4, mean size of the heading estimate's error in flight (its sign drawn at boot)"),
    _real("MOCK_EKF_OFS_MAX", 0.2, "mock only: m, px4, largest horizontal estimate offset at boot"),
    _real("MOCK_EKF_OFS_MIN", 0.05, "mock only: m, px4, smallest horizontal estimate offset at boot (uniform between, random direction)"),
    _real("MOCK_EKF_OFS_Z", 0.2, "mock only: m, px4, vertical estimate offset at boot is uniform in +-this"),
    _real("MOCK_EKF_POS_NSE", 0.007, "mock only: m, px4, white noise (std per axis) on reported positions"),
    _real("MOCK_EKF_VEL_DR", 0.05, "mock only: m/s, px4, standard deviation of the velocity estimate's own slow error, horizontal axes, besides the heading error's (the controller holds it: the vehicle wanders)"),
    _real("MOCK_EKF_VEL_DRT", 4.0, "mock only: s, px4, correlation time of the velocity estimate's slow error"),
    _real("MOCK_EKF_VEL_DRZ", 0.15, "mock only: m/s, px4, standard deviation of the velocity estimate's slow error, vertical"),
    _real("MOCK_EKF_VEL_NSE", 0.023, "mock only: m/s, px4, white noise (std per axis) on reported velocities"),
    _real("MOCK_EKF_VPOS_G", 0.7, "mock only: px4, how much of the velocity estimate's error the position estimate integrates (fitted to PX4 SITL SIH: 0.5-0.9)"),
    _real("MOCK_EKF_VPOS_T", 1.2, "mock only: s, px4, time constant with which GNSS pulls that integrated error back (fitted to PX4 SITL SIH: 0.7-1.4; 0: none)"),
    _real("MOCK_EKF_Z_DRIFT", 0.0, "mock only: m/s, px4, the estimate sinks at this rate while armed on the ground before landing is detected (> LNDMC_Z_VEL_MAX: never detected)"),
    _int("MOCK_HEALTH_FAIL", 0, "mock only: 1 fails the preflight checks (SYS_STATUS health, arming denied)"),
    _real("MOCK_THR_TAU", 0.08, "mock only: s, px4 kinematics, first-order lag of the produced vertical acceleration (thrust, motors; fitted to PX4 SITL)"),
    _real("MOCK_UNI_YR_MAX", 90.0, "mock only: deg/s yaw-rate limit of --kinematics unicycle"),
    _real("MPC_ACC_DOWN_MAX", 3.0, "m/s^2 maximum downward acceleration of the auto modes (ideal: of everything)"),
    _real("MPC_ACC_HOR", 3.0, "m/s^2 horizontal acceleration of the auto modes (ideal: of everything)"),
    _real("MPC_ACC_HOR_MAX", 5.0, "m/s^2 (informational)"),
    _real("MPC_ACC_UP_MAX", 4.0, "m/s^2 maximum upward acceleration of the auto modes (ideal: of everything)"),
    _real("MPC_JERK_AUTO", 4.0, "m/s^3 (informational; the mock has no jerk limit)"),
    _real("MPC_LAND_ALT1", 10.0, "m above home: above it land descends at MPC_Z_V_AUTO_DN"),
    _real("MPC_LAND_ALT2", 5.0, "m above home: below it land descends at MPC_LAND_SPEED"),
    _real("MPC_LAND_SPEED", 0.7, "m/s final landing descent speed"),
    _real("MPC_THR_HOVER", 0.5, "px4 kinematics: normalised hover thrust (thrust <-> acceleration)"),
    _real("MPC_THR_MAX", 1.0, "px4 kinematics: normalised maximum collective thrust"),
    _real("MPC_THR_MIN", 0.12, "px4 kinematics: normalised minimum collective thrust"),
    _real("MPC_THR_XY_MARG", 0.3, "px4 kinematics: horizontal thrust margin kept when the vertical saturates"),
    _real("MPC_TILTMAX_AIR", 45.0, "deg, px4 kinematics: tilt limit (caps the horizontal acceleration)"),
    _real("MPC_TKO_SPEED", 1.5, "m/s takeoff climb speed"),
    _real("MPC_VELD_LP", 5.0, "Hz, px4 kinematics: low-pass cut-off of the velocity derivative (D term); 0: none"),
    _real("MPC_VEL_MANUAL", 10.0, "m/s horizontal speed at full stick in Position mode"),
    _real("MPC_XY_CRUISE", 5.0, "m/s horizontal speed of auto modes (Hold reposition, RTL)"),
    _real("MPC_XY_P", 0.95, "1/s horizontal gain for offboard position setpoints"),
    _real("MPC_XY_VEL_D_ACC", 0.2, "px4 kinematics: horizontal velocity D gain, (m/s^2)/(m/s^2)"),
    _real("MPC_XY_VEL_I_ACC", 0.4, "px4 kinematics: horizontal velocity I gain, 1/s^2"),
    _real("MPC_XY_VEL_MAX", 12.0, "m/s horizontal speed limit"),
    _real("MPC_XY_VEL_P_ACC", 1.8, "px4 kinematics: horizontal velocity P gain, 1/s"),
    _real("MPC_YAWRAUTO_MAX", 45.0, "deg/s yaw rate when tracking a yaw angle"),
    _real("MPC_Z_P", 1.0, "1/s vertical gain for offboard position setpoints"),
    _real("MPC_Z_VEL_D_ACC", 0.0, "px4 kinematics: vertical velocity D gain, (m/s^2)/(m/s^2)"),
    _real("MPC_Z_VEL_I_ACC", 2.0, "px4 kinematics: vertical velocity I gain, 1/s^2"),
    _real("MPC_Z_VEL_MAX_DN", 1.5, "m/s descent speed limit"),
    _real("MPC_Z_VEL_MAX_UP", 3.0, "m/s climb speed limit"),
    _real("MPC_Z_VEL_P_ACC", 4.0, "px4 kinematics: vertical velocity P gain, 1/s"),
    _real("MPC_Z_V_AUTO_DN", 1.5, "m/s auto descent speed"),
    _real("MPC_Z_V_AUTO_UP", 3.0, "m/s auto climb speed (RTL climb)"),
    _real("NAV_ACC_RAD", 10.0, "m acceptance radius (informational)"),
    _int("NAV_DLL_ACT", 0, "GCS-loss action (0: warn only, the only one the mock implements)"),
    _int("NAV_RCL_ACT", 2, "manual-control-loss action in Position mode: 1 Hold 2 Return 3 Land"),
    _real("RTL_DESCEND_ALT", 10.0, "m (informational: the final descent follows the MPC_LAND_* profile)"),
    _real("RTL_MIN_DIST", 10.0, "m: within this horizontal distance of home RTL does not climb"),
    _real("RTL_RETURN_ALT", 30.0, "m above home RTL climbs to before returning"),
    _real("SIH_KDV", 1.0, "N/(m/s), px4 kinematics: SIH's translational drag on the true velocity"),
    _real("SIH_MASS", 1.0, "kg, px4 kinematics: SIH's vehicle mass (drag deceleration = SIH_KDV / SIH_MASS * v)"),
    _int("SYS_AUTOSTART", 10040, "airframe (10040 sihsim_quadx, as PX4 SITL)"),
)

_DEFS_BY_NAME = {d.name: d for d in PARAM_DEFS}


def default_params(sysid: int) -> dict[str, float]:
    """Default values, with MAV_SYS_ID set to the vehicle's system id."""
    values = {d.name: d.default for d in PARAM_DEFS}
    values["MAV_SYS_ID"] = float(sysid)
    return values


def encode_param_value(param_type: int, value: float) -> float:
    """The float that goes into PARAM_VALUE.param_value (bytewise for INT32)."""
    if param_type == MAV_PARAM_TYPE_INT32:
        return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])
    return float(value)


def decode_param_value(param_type: int, wire_value: float) -> float:
    """Inverse of ``encode_param_value`` for PARAM_SET."""
    if param_type == MAV_PARAM_TYPE_INT32:
        return float(struct.unpack("<i", struct.pack("<f", wire_value))[0])
    return float(struct.unpack("<f", struct.pack("<f", wire_value))[0])


def parse_param_assignment(text: str) -> tuple[str, float]:
    """Parse ``NAME=VALUE`` from the command line.

    Raises:
        ValueError: unknown name, non-numeric or non-finite value, or a fraction for INT32,
            with a message naming the parameter.
    """
    name, sep, raw = text.partition("=")
    name = name.strip().upper()
    if not sep or not name:
        raise ValueError(f"--param must be NAME=VALUE; got {text!r}")
    definition = _DEFS_BY_NAME.get(name)
    if definition is None:
        raise ValueError(f"--param {name}: unknown parameter (known: docs/mock-vehicle.md, Parameters); got {text!r}")
    try:
        value = float(raw)
    except ValueError:
        raise ValueError(f"--param {name}: value must be a number; got {raw!r}") from None
    if not math.isfinite(value):
        raise ValueError(f"--param {name}: value must be finite; got {raw!r}")
    if definition.param_type == MAV_PARAM_TYPE_INT32:
        if value != int(value) or not _INT32_MIN <= value <= _INT32_MAX:
            raise ValueError(f"--param {name}: INT32 parameter needs an integer; got {raw!r}")
    return name, value


class ParamStore(Mapping[str, float]):
    """One vehicle's parameter values: a read-only mapping for the model, set() for PARAM_SET."""

    def __init__(self, sysid: int, overrides: Mapping[str, float] | None = None) -> None:
        self._values = default_params(sysid)
        for name, value in (overrides or {}).items():
            if name not in self._values:
                raise KeyError(name)
            self._values[name] = value
        self._names = [d.name for d in PARAM_DEFS]

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)

    @property
    def live(self) -> Mapping[str, float]:
        """The values as a plain dict, updated in place by ``set`` (fast lookups for the model)."""
        return self._values

    def index_of(self, name: str) -> int:
        """Stable index of ``name`` in PARAM_REQUEST_LIST order; -1 if unknown."""
        try:
            return self._names.index(name)
        except ValueError:
            return -1

    def name_at(self, index: int) -> str | None:
        """Name at ``index``, or None when out of range."""
        if 0 <= index < len(self._names):
            return self._names[index]
        return None

    def type_of(self, name: str) -> int:
        """MAV_PARAM_TYPE of ``name`` (KeyError if unknown)."""
        return _DEFS_BY_NAME[name].param_type

    def set(self, name: str, param_type: int, wire_value: float) -> bool:
        """Apply a PARAM_SET. Returns False (and changes nothing) when PX4 would not answer.

        PX4 answers nothing for an unknown name or a type mismatch (docs/px4-facts.md §7); the
        mock also refuses a non-finite REAL32, so NaN can never reach the kinematics.
        """
        definition = _DEFS_BY_NAME.get(name)
        if definition is None or definition.param_type != param_type:
            return False
        if not math.isfinite(wire_value) and param_type == MAV_PARAM_TYPE_REAL32:
            return False
        value = decode_param_value(param_type, wire_value)
        if not math.isfinite(value):
            return False
        if name in ("MAV_SYS_ID", "MAV_COMP_ID"):
            value = self._values[name]  # identity is fixed by the command line; echo the old value
        self._values[name] = value
        return True
