"""PX4 flight modes as they appear on the wire: custom_mode, base_mode and system_status.

This module owns the encoding tables of docs/px4-facts.md (§2, §2.1, §14 HEARTBEAT table) and the
decoding of DO_SET_MODE / SET_MODE arguments into a mode. It is pure: no sockets, no clock,
no pymavlink. The numbers are PX4's ``px4_custom_mode.h`` and MAVLink's ``MAV_MODE_FLAG`` /
``MAV_STATE`` values, named here once so nothing else uses bare numbers.
"""

from __future__ import annotations

import enum
import math

__all__ = [
    "MAV_MODE_FLAG_CUSTOM_MODE_ENABLED",
    "MAV_MODE_FLAG_AUTO_ENABLED",
    "MAV_MODE_FLAG_GUIDED_ENABLED",
    "MAV_MODE_FLAG_STABILIZE_ENABLED",
    "MAV_MODE_FLAG_MANUAL_INPUT_ENABLED",
    "MAV_MODE_FLAG_SAFETY_ARMED",
    "MavState",
    "NavMode",
    "base_mode_for",
    "custom_mode_for",
    "mode_from_custom_mode",
    "mode_from_set_mode",
    "nan_safe_round",
]

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_AUTO_ENABLED = 4
MAV_MODE_FLAG_GUIDED_ENABLED = 8
MAV_MODE_FLAG_STABILIZE_ENABLED = 16
MAV_MODE_FLAG_MANUAL_INPUT_ENABLED = 64
MAV_MODE_FLAG_SAFETY_ARMED = 128


class MavState(enum.IntEnum):
    """HEARTBEAT.system_status values PX4 uses (MAV_STATE)."""

    UNINIT = 0
    STANDBY = 3
    ACTIVE = 4
    CRITICAL = 5
    FLIGHT_TERMINATION = 8


class NavMode(enum.Enum):
    """A PX4 navigation state; the value is (main_mode, sub_mode) of ``px4_custom_mode``."""

    MANUAL = (1, 0)
    ALTCTL = (2, 0)
    POSCTL = (3, 0)
    AUTO_TAKEOFF = (4, 2)
    AUTO_LOITER = (4, 3)
    AUTO_MISSION = (4, 4)
    AUTO_RTL = (4, 5)
    AUTO_LAND = (4, 6)
    ACRO = (5, 0)
    OFFBOARD = (6, 0)
    STABILIZED = (7, 0)
    TERMINATION = (10, 0)

    @property
    def is_auto(self) -> bool:
        """AUTO.* modes: base_mode gets AUTO|GUIDED|STABILIZE."""
        main: int = self.value[0]
        return main == 4

    @property
    def needs_manual_control(self) -> bool:
        """Modes that cannot run without an RC or joystick (MANUAL_CONTROL) source."""
        return self in _MANUAL_MODES

    @property
    def prevents_arming(self) -> bool:
        """PX4 ``mode_requirements.cpp``: arming is refused in these whatever the checks say."""
        return self in (NavMode.AUTO_RTL, NavMode.AUTO_LAND, NavMode.TERMINATION)

    @property
    def px4_name(self) -> str:
        """PX4's nav-state name as MAVProxy prints it ("AUTO.LOITER", "OFFBOARD")."""
        return _PX4_NAMES[self]

    @property
    def label(self) -> str:
        """The mode's name as PX4 words it in STATUSTEXT ("Switching to Offboard ...")."""
        return _LABELS[self]


_MANUAL_MODES = frozenset(
    {NavMode.MANUAL, NavMode.ALTCTL, NavMode.POSCTL, NavMode.ACRO, NavMode.STABILIZED}
)

_LABELS = {
    NavMode.MANUAL: "Manual",
    NavMode.ALTCTL: "Altitude",
    NavMode.POSCTL: "Position",
    NavMode.AUTO_TAKEOFF: "Takeoff",
    NavMode.AUTO_LOITER: "Hold",
    NavMode.AUTO_MISSION: "Mission",
    NavMode.AUTO_RTL: "Return",
    NavMode.AUTO_LAND: "Land",
    NavMode.ACRO: "Acro",
    NavMode.OFFBOARD: "Offboard",
    NavMode.STABILIZED: "Stabilized",
    NavMode.TERMINATION: "Termination",
}

_PX4_NAMES = {
    NavMode.AUTO_TAKEOFF: "AUTO.TAKEOFF",
    NavMode.AUTO_LOITER: "AUTO.LOITER",
    NavMode.AUTO_MISSION: "AUTO.MISSION",
    NavMode.AUTO_RTL: "AUTO.RTL",
    NavMode.AUTO_LAND: "AUTO.LAND",
    **{m: m.name for m in (NavMode.MANUAL, NavMode.ALTCTL, NavMode.POSCTL, NavMode.ACRO,
                           NavMode.OFFBOARD, NavMode.STABILIZED, NavMode.TERMINATION)},
}

_BY_MAIN_SUB = {mode.value: mode for mode in NavMode}


def custom_mode_for(mode: NavMode) -> int:
    """HEARTBEAT.custom_mode: ``(main << 16) | (sub << 24)`` (union px4_custom_mode)."""
    main, sub = mode.value
    return (main << 16) | (sub << 24)


def mode_from_custom_mode(custom_mode: int) -> NavMode | None:
    """Decode a custom_mode (SET_MODE message) with PX4's DO_SET_MODE rules."""
    return _mode_from_main_sub((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)


def _mode_from_main_sub(main: int, sub: int) -> NavMode | None:
    if main == 4 and sub == 0:
        return NavMode.AUTO_MISSION  # PX4: AUTO without a sub mode means MISSION
    if main != 4:
        sub = 0 if main != 3 else sub  # only POSCTL (and AUTO) have meaningful sub modes here
    return _BY_MAIN_SUB.get((main, sub))


def nan_safe_round(value: float, default: int = 0) -> int:
    """``lroundf`` that maps NaN / infinity to ``default`` instead of raising.

    docs/px4-facts.md §5, §13.1.
    """
    if not math.isfinite(value):
        return default
    if abs(value) > 2**40:
        return default
    return int(math.floor(value + 0.5)) if value >= 0 else -int(math.floor(-value + 0.5))


def mode_from_set_mode(base_mode: float, main_mode: float, sub_mode: float) -> NavMode | None:
    """Decode DO_SET_MODE params 1-3 the way PX4's Commander does (docs/px4-facts.md §5.1).

    Returns None when the request names no mode the mock can run (the caller answers
    TEMPORARILY_REJECTED, as PX4 does for an unsupported auto mode).
    """
    base = nan_safe_round(base_mode)
    if base & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return _mode_from_main_sub(nan_safe_round(main_mode), nan_safe_round(sub_mode))
    if base & MAV_MODE_FLAG_AUTO_ENABLED:
        return NavMode.AUTO_MISSION
    if base & MAV_MODE_FLAG_MANUAL_INPUT_ENABLED:
        if base & MAV_MODE_FLAG_GUIDED_ENABLED:
            return NavMode.POSCTL
        if base & MAV_MODE_FLAG_STABILIZE_ENABLED:
            return NavMode.STABILIZED
        return NavMode.MANUAL
    return None


def base_mode_for(mode: NavMode, armed: bool, offboard_signal_ok: bool) -> int:
    """HEARTBEAT.base_mode as PX4 builds it (§14: Hold 29/157, Offboard 1/17/145, Position 81).

    Args:
        mode: the active navigation state.
        armed: adds SAFETY_ARMED.
        offboard_signal_ok: in OFFBOARD the flags follow the active control mode, so
            STABILIZE is set only while a fresh setpoint stream exists.
    """
    flags = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if mode.is_auto:
        flags |= (
            MAV_MODE_FLAG_AUTO_ENABLED
            | MAV_MODE_FLAG_GUIDED_ENABLED
            | MAV_MODE_FLAG_STABILIZE_ENABLED
        )
    elif mode is NavMode.OFFBOARD:
        if offboard_signal_ok or armed:
            flags |= MAV_MODE_FLAG_STABILIZE_ENABLED
    elif mode is NavMode.ACRO:
        flags |= MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    elif mode.needs_manual_control:
        flags |= MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED
    if armed:
        flags |= MAV_MODE_FLAG_SAFETY_ARMED
    return flags
