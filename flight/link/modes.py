"""Flight-mode numbering of PX4 and ArduCopter: HEARTBEAT (base_mode, custom_mode) <-> FlightMode names.

Pure tables and three functions, shared by both link backends.
"""
from __future__ import annotations

from flight.control.checks import check_choice
from flight.control.types import FlightMode

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128

# PX4 custom_mode = main_mode << 16 | sub_mode << 24 (px4_custom_mode.h)
_PX4_MODES: dict[tuple[int, int], str] = {
    (1, 0): FlightMode.MANUAL,
    (2, 0): FlightMode.ALTCTL,
    (3, 0): FlightMode.POSCTL,
    (4, 1): FlightMode.HOLD,  # AUTO.READY
    (4, 2): FlightMode.TAKEOFF,
    (4, 3): FlightMode.HOLD,  # AUTO.LOITER
    (4, 4): FlightMode.MISSION,
    (4, 5): FlightMode.RTL,
    (4, 6): FlightMode.LAND,
    (5, 0): FlightMode.MANUAL,  # ACRO
    (6, 0): FlightMode.OFFBOARD,
    (7, 0): FlightMode.STABILIZE,
}
_PX4_MODE_NUMBERS: dict[str, tuple[int, int]] = {
    FlightMode.MANUAL: (1, 0),
    FlightMode.ALTCTL: (2, 0),
    FlightMode.POSCTL: (3, 0),
    FlightMode.HOLD: (4, 3),
    FlightMode.TAKEOFF: (4, 2),
    FlightMode.MISSION: (4, 4),
    FlightMode.RTL: (4, 5),
    FlightMode.LAND: (4, 6),
    FlightMode.OFFBOARD: (6, 0),
    FlightMode.STABILIZE: (7, 0),
}
# ArduCopter custom_mode numbers
_COPTER_MODES: dict[int, str] = {
    0: FlightMode.STABILIZE,
    1: FlightMode.MANUAL,  # ACRO
    2: FlightMode.ALTCTL,  # ALT_HOLD
    3: FlightMode.MISSION,  # AUTO
    4: FlightMode.GUIDED,
    5: FlightMode.LOITER,
    6: FlightMode.RTL,
    9: FlightMode.LAND,
    16: FlightMode.POSCTL,  # POSHOLD
    17: FlightMode.BRAKE,
}
_COPTER_MODE_NUMBERS: dict[str, int] = {
    FlightMode.STABILIZE: 0,
    FlightMode.ALTCTL: 2,
    FlightMode.MISSION: 3,
    FlightMode.GUIDED: 4,
    FlightMode.LOITER: 5,
    FlightMode.RTL: 6,
    FlightMode.LAND: 9,
    FlightMode.POSCTL: 16,
    FlightMode.BRAKE: 17,
}


def decode_mode(autopilot: str, base_mode: int, custom_mode: int) -> str:
    """FlightMode name of a HEARTBEAT's (base_mode, custom_mode) for `autopilot`."""
    if not base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return FlightMode.UNKNOWN
    if autopilot == "px4":
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        return _PX4_MODES.get((main, sub if main == 4 else 0), FlightMode.UNKNOWN)
    return _COPTER_MODES.get(custom_mode, FlightMode.UNKNOWN)


def px4_mode_numbers(mode: str) -> tuple[int, int]:
    """(main_mode, sub_mode) of a FlightMode for PX4's MAV_CMD_DO_SET_MODE params 2 and 3."""
    check_choice("PX4 mode", mode, sorted(_PX4_MODE_NUMBERS))
    return _PX4_MODE_NUMBERS[mode]


def copter_mode_number(mode: str) -> int:
    """ArduCopter custom_mode number of a FlightMode."""
    check_choice("ArduCopter mode", mode, sorted(_COPTER_MODE_NUMBERS))
    return _COPTER_MODE_NUMBERS[mode]

