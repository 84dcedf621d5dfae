"""The parameter table of our simulated ArduPilot Rover boat (:mod:`sim.sitl.boat`).

Names, MAVLink types and defaults as ArduPilot Rover 4.7 SITL reports them for the motorboat
frame (read off a freshly booted ``../shared/sitl/ardurover``). It is a subset, in ArduPilot's
own order: the parameters that change what the simulated boat does (fence, speeds, radii,
boot mode) and those a ground station or our planner reads. ArduPilot has ~1236; a ground
station sees our ``len(ROVER_PARAMS)`` with indices 0..count-1, consistent in every message.

Values are stored as ArduPilot stores them (``AP_Param::set_float``): integers are the float
plus 0.01 away from zero, truncated and clamped to the type's range (so 2.9999 is 3, 2.5 is 2);
REAL32 values are rounded to float32.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterator
from dataclasses import dataclass

INT8, INT16, INT32, REAL32 = 2, 4, 6, 9  # MAV_PARAM_TYPE
_RANGES = {INT8: (-128, 127), INT16: (-32768, 32767), INT32: (-2**31, 2**31 - 1)}


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: its name, MAV_PARAM_TYPE and ArduPilot's default."""

    name: str
    type: int
    default: float


def _p(name: str, type_: int, default: float) -> ParamSpec:
    return ParamSpec(name, type_, default)


ROVER_PARAMS: tuple[ParamSpec, ...] = (
    _p("FORMAT_VERSION", INT16, 16),
    _p("LOG_BITMASK", INT32, 65535),
    _p("INITIAL_MODE", INT8, 0),  # the mode it boots in: MANUAL
    _p("CRUISE_SPEED", REAL32, 5.0),  # used where WP_SPEED is 0
    _p("CRUISE_THROTTLE", INT8, 30),
    _p("PILOT_STEER_TYPE", INT8, 0),
    _p("FS_ACTION", INT8, 2),
    _p("FS_TIMEOUT", REAL32, 1.5),
    _p("FS_THR_ENABLE", INT8, 1),
    _p("FS_THR_VALUE", INT16, 910),
    _p("FS_GCS_ENABLE", INT8, 0),
    _p("FS_CRASH_CHECK", INT8, 0),
    _p("FS_EKF_ACTION", INT8, 1),
    _p("FS_EKF_THRESH", REAL32, 0.8),
    _p("MODE_CH", INT8, 8),
    _p("MODE1", INT8, 0),
    _p("MODE2", INT8, 0),
    _p("MODE3", INT8, 11),
    _p("MODE4", INT8, 10),
    _p("MODE5", INT8, 2),
    _p("MODE6", INT8, 0),  # SITL's RC channel 8 sits at 1800: switch position 6
    _p("AHRS_EKF_TYPE", INT8, 3),
    _p("ARMING_REQUIRE", INT8, 1),
    _p("ARMING_CHECK", INT32, 1),
    _p("ARMING_OPTIONS", INT32, 0),
    _p("BATT_MONITOR", INT8, 4),
    _p("BATT_CAPACITY", INT32, 3300),
    _p("BATT_LOW_VOLT", REAL32, 0.0),
    _p("BATT_FS_LOW_ACT", INT8, 0),
    _p("GPS1_TYPE", INT8, 1),
    _p("MIS_TOTAL", INT16, 0),
    _p("MIS_RESTART", INT8, 0),
    _p("MIS_OPTIONS", INT16, 0),
    _p("ATC_ACCEL_MAX", REAL32, 1.0),
    _p("ATC_STR_RAT_MAX", REAL32, 120.0),
    _p("ATC_DECEL_MAX", REAL32, 0.0),
    _p("TURN_RADIUS", REAL32, 0.9),
    _p("RTL_SPEED", REAL32, 0.0),  # 0: RTL at WP_SPEED
    _p("FRAME_CLASS", INT8, 2),  # 2: boat
    _p("AVOID_ENABLE", INT8, 3),  # bit 0: slow down and stop short of the fence
    _p("AVOID_MARGIN", REAL32, 2.0),
    _p("FRAME_TYPE", INT8, 0),
    _p("LOIT_TYPE", INT8, 0),
    _p("RALLY_TOTAL", INT8, 0),
    _p("RALLY_LIMIT_KM", REAL32, 0.5),
    _p("LOIT_RADIUS", REAL32, 2.0),
    _p("WP_SPEED", REAL32, 5.0),  # GUIDED/AUTO speed, read on entering the mode (0: CRUISE_)
    _p("WP_RADIUS", REAL32, 3.0),  # within it a waypoint counts as reached
    _p("WP_PIVOT_ANGLE", INT16, 60),
    _p("WP_ACCEL", REAL32, 0.0),
    _p("WP_JERK", REAL32, 0.0),
    _p("LOIT_SPEED_GAIN", REAL32, 0.5),
    _p("FS_OPTIONS", INT32, 0),
    _p("FENCE_ENABLE", INT8, 0),
    _p("FENCE_TYPE", INT8, 6),  # bitmask: 1 alt max, 2 circle around home, 4 polygons, 8 alt min
    _p("FENCE_ACTION", INT8, 1),  # 0 report, 1 RTL, 2 HOLD, 3/4 SmartRTL, 5 disarm, 6 LOITER
    _p("FENCE_RADIUS", REAL32, 300.0),
    _p("FENCE_MARGIN", REAL32, 2.0),
    _p("FENCE_TOTAL", INT8, 0),
    _p("FENCE_OPTIONS", INT16, 0),
    _p("FENCE_NTF_FREQ", REAL32, 1.0),
    _p("SERIAL0_BAUD", INT32, 115),
    _p("SERIAL0_PROTOCOL", INT8, 2),
    _p("MAV_SYSID", INT16, 1),  # the boat's system id: set from the constructor
    _p("MAV_GCS_SYSID", INT16, 255),
    _p("MAV_OPTIONS", INT16, 0),
)


def stored_value(value: float, param_type: int) -> float:
    """``value`` as ArduPilot stores a parameter of ``param_type`` (see the module doc)."""
    if param_type in _RANGES:
        low, high = _RANGES[param_type]
        nudged = value + (0.01 if value >= 0 else -0.01)
        return float(max(low, min(high, math.trunc(nudged))))
    return struct.unpack("<f", struct.pack("<f", value))[0]


class ParamTable:
    """The boat's parameters: values by name, indices in :data:`ROVER_PARAMS` order."""

    def __init__(self, overrides: dict[str, float] | None = None) -> None:
        self._specs = {spec.name: spec for spec in ROVER_PARAMS}
        self._index = {spec.name: i for i, spec in enumerate(ROVER_PARAMS)}
        self._values = {spec.name: stored_value(spec.default, spec.type) for spec in ROVER_PARAMS}
        for name, value in (overrides or {}).items():
            self.set(name, value)

    def __len__(self) -> int:
        return len(ROVER_PARAMS)

    def __contains__(self, name: object) -> bool:
        return name in self._specs

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._index)

    def set(self, name: str, value: float) -> float:
        """Store ``value`` (NaN and infinities are ignored, as ArduPilot does); the new value."""
        if math.isfinite(value):
            self._values[name] = stored_value(value, self._specs[name].type)
        return self._values[name]

    def type_of(self, name: str) -> int:
        """The MAV_PARAM_TYPE of ``name``."""
        return self._specs[name].type

    def index_of(self, name: str) -> int:
        """The index of ``name`` in the list (what PARAM_REQUEST_LIST reports)."""
        return self._index[name]

    def name_at(self, index: int) -> str | None:
        """The parameter at ``index``, None if out of range."""
        return ROVER_PARAMS[index].name if 0 <= index < len(ROVER_PARAMS) else None
