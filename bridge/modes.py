"""Flight-mode names <-> HEARTBEAT custom_mode numbers, per autopilot.

ArduPilot Rover (boats included) numbers its modes directly in ``custom_mode``. PX4 packs a
main mode and a sub mode into it: ``custom_mode = main << 16 | sub << 24``. The bridge speaks
ArduPilot names (GUIDED, HOLD, RTL, ...); for PX4 the closest modes stand in (HOLD is
AUTO.LOITER, GUIDED is AUTO.LOITER too, where PX4 takes DO_REPOSITION goto commands).
"""

from __future__ import annotations

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .errors import ModeError

# pymavlink's table (the simulated boats in sim/sitl use the same one)
ARDUPILOT_ROVER_MODES: dict[str, int] = {name: number for number, name
                                         in mavutil.mode_mapping_rover.items()}

_PX4_MAIN = {"MANUAL": 1, "ALTCTL": 2, "POSCTL": 3, "AUTO": 4, "ACRO": 5, "OFFBOARD": 6,
             "STABILIZED": 7}
_PX4_AUTO_SUB = {"READY": 1, "TAKEOFF": 2, "LOITER": 3, "MISSION": 4, "RTL": 5, "LAND": 6}


def _px4(main: str, sub: str | None = None) -> int:
    return (_PX4_MAIN[main] << 16) | ((_PX4_AUTO_SUB[sub] if sub else 0) << 24)


PX4_MODES: dict[str, int] = {
    "MANUAL": _px4("MANUAL"),
    "ACRO": _px4("ACRO"),
    "POSCTL": _px4("POSCTL"),
    "OFFBOARD": _px4("OFFBOARD"),
    "HOLD": _px4("AUTO", "LOITER"),
    "LOITER": _px4("AUTO", "LOITER"),
    "AUTO": _px4("AUTO", "MISSION"),
    "RTL": _px4("AUTO", "RTL"),
    "GUIDED": _px4("AUTO", "LOITER"),
}
# Decoding PX4 must not turn AUTO.LOITER into GUIDED: name it HOLD.
_PX4_NAMES = {v: k for k, v in PX4_MODES.items() if k not in ("LOITER", "GUIDED")}
_ARDUPILOT_NAMES = {v: k for k, v in ARDUPILOT_ROVER_MODES.items()}


def mode_table(autopilot: int) -> dict[str, int]:
    """The name -> custom_mode table for a MAV_AUTOPILOT value."""
    if autopilot == mavlink.MAV_AUTOPILOT_PX4:
        return PX4_MODES
    return ARDUPILOT_ROVER_MODES


def mode_number(autopilot: int, name: str) -> int:
    """custom_mode for a mode name; ModeError when this autopilot has no such mode."""
    table = mode_table(autopilot)
    try:
        return table[name.upper()]
    except KeyError:
        raise ModeError(f"unknown mode {name!r}; known: {', '.join(sorted(table))}") from None


def mode_name(autopilot: int, custom_mode: int) -> str:
    """A mode name for a heartbeat's custom_mode, or ``MODE(n)`` when unknown."""
    if autopilot == mavlink.MAV_AUTOPILOT_PX4:
        name = _PX4_NAMES.get(custom_mode & 0xFFFF0000)
    else:
        name = _ARDUPILOT_NAMES.get(custom_mode)
    return name if name is not None else f"MODE({custom_mode})"


def same_mode(autopilot: int, custom_mode: int, wanted: int) -> bool:
    """Whether a reported custom_mode is the wanted one (PX4's low 16 bits are unused)."""
    if autopilot == mavlink.MAV_AUTOPILOT_PX4:
        return custom_mode & 0xFFFF0000 == wanted & 0xFFFF0000
    return custom_mode == wanted
