"""What the mission needs the autopilot's own parameters to say, set before arming.

A mission depends on four things that live in the autopilot, not in the planner:

- **the fence** is our polygon and nothing else: ArduPilot Rover's default ``FENCE_TYPE`` 6 adds a
  300 m circle around home (``FENCE_RADIUS``), which stopped a scout 361 m short of a water
  cell of the Plymouth site; PX4's equivalent circle is ``GF_MAX_HOR_DIST``;
- **the breach action** the site names (``autopilot.fence_action``: hold by default; on
  ArduPilot "hold" is Loiter-or-Hold, 6, because a Rover's plain Hold drifts);
- **the cruise speed** is the boat's ``speed_mps`` (ArduPilot ``WP_SPEED``, or ``CRUISE_SPEED``
  where there is no ``WP_SPEED``; PX4 has no common parameter: it gets DO_CHANGE_SPEED once
  in GUIDED, where it takes it);
- **the waypoint radius** sits inside the planner's arrival rule, so a boat stops where the
  planner counts it arrived (ArduPilot ``WP_RADIUS``, PX4 ``NAV_ACC_RAD``).

Each is set through the parameter protocol and read back (:meth:`bridge.Vehicle.set_param`);
what each parameter was before is returned, logged, and put back at the end when the site
asks (``autopilot.restore_params``).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

from bridge import ParamMissing, ParamValue, Vehicle
from bridge.params import same_value

log = logging.getLogger(__name__)

_FENCE_CIRCLE, _FENCE_POLYGON = 2, 4  # ArduPilot FENCE_TYPE bits
ARDUPILOT_FENCE_ACTION = {"report": 0, "rtl": 1, "hold": 6}  # Rover FailsafeAction
PX4_FENCE_ACTION = {"report": 1, "hold": 2, "rtl": 3}  # GF_ACTION
WAYPOINT_RADIUS_SHARE = 0.7  # of the arrival radius: margin for GPS noise and overshoot
MIN_WAYPOINT_RADIUS_M = 0.5
SPEED_PARAMS = ("WP_SPEED", "CRUISE_SPEED")  # ArduPilot reads them on entering a mode


@dataclass(frozen=True)
class Setting:
    """One parameter to set: the first of ``names`` the autopilot has gets ``value`` (a
    number, or a function of the current value). ``required``: the mission cannot fly
    without it (ParamMissing when the autopilot has none of the names)."""

    names: tuple[str, ...]
    value: float | Callable[[ParamValue], float]
    why: str
    required: bool = True

    def wanted(self, current: ParamValue) -> float:
        return self.value(current) if callable(self.value) else float(self.value)


@dataclass(frozen=True)
class ParamChange:
    """One parameter as the mission found it and as it left it."""

    name: str
    was: float
    now: float

    def record(self) -> dict[str, float]:
        """For the log: float32 parameters to the 7 digits they hold (0.8, not 0.800000012)."""
        return {"was": _digits(self.was), "now": _digits(self.now)}


def _digits(value: float) -> float:
    return float(f"{value:.7g}")


def waypoint_radius_m(arrival_radius_m: float) -> float:
    """The autopilot's waypoint radius for the planner's arrival radius."""
    return round(max(MIN_WAYPOINT_RADIUS_M, WAYPOINT_RADIUS_SHARE * arrival_radius_m), 2)


def polygon_only(current: ParamValue) -> float:
    """ArduPilot FENCE_TYPE with the polygon on and the circle around home off."""
    return float((int(current.value) | _FENCE_POLYGON) & ~_FENCE_CIRCLE)


def ardupilot_settings(speed_mps: float, arrival_radius_m: float,
                       fence_action: str) -> list[Setting]:
    """What an ArduPilot Rover boat is set to for the mission."""
    return [
        Setting(("FENCE_TYPE",), polygon_only, "polygon fence only, no circle around home"),
        Setting(("FENCE_ACTION",), ARDUPILOT_FENCE_ACTION[fence_action],
                f"fence breach action: {fence_action}"),
        Setting(SPEED_PARAMS, speed_mps, "cruise speed: the site's speed_mps"),
        Setting(("WP_RADIUS",), waypoint_radius_m(arrival_radius_m),
                "waypoint radius inside the planner's arrival radius"),
    ]


def px4_settings(arrival_radius_m: float, fence_action: str) -> list[Setting]:
    """What a PX4 boat is set to (the speed goes by DO_CHANGE_SPEED instead)."""
    return [
        Setting(("GF_ACTION",), PX4_FENCE_ACTION[fence_action],
                f"fence breach action: {fence_action}"),
        Setting(("GF_MAX_HOR_DIST",), 0.0, "no distance-from-home limit", required=False),
        Setting(("NAV_ACC_RAD",), waypoint_radius_m(arrival_radius_m),
                "acceptance radius inside the planner's arrival radius", required=False),
    ]


def settings_for(boat: Vehicle, speed_mps: float, arrival_radius_m: float,
                 fence_action: str) -> list[Setting]:
    """The settings for ``boat``'s autopilot family."""
    if boat.is_px4:
        return px4_settings(arrival_radius_m, fence_action)
    return ardupilot_settings(speed_mps, arrival_radius_m, fence_action)


async def _current(boat: Vehicle, setting: Setting) -> ParamValue | None:
    """The first of the setting's parameters the autopilot has (None: none of them)."""
    missing: ParamMissing | None = None
    for name in setting.names:
        try:
            return await boat.get_param(name)
        except ParamMissing as exc:
            missing = exc
    if setting.required:
        assert missing is not None  # a setting names at least one parameter
        raise ParamMissing(boat.sysid, " or ".join(setting.names), missing.timeout) from None
    log.warning("system %d has no %s; %s is left to its defaults", boat.sysid,
                " / ".join(setting.names), setting.why)
    return None


async def configure(boat: Vehicle, settings: list[Setting]) -> list[ParamChange]:
    """Set and read back every setting on ``boat``; returns each parameter's old and new value
    (unchanged ones too, so the log shows what the mission flew with)."""
    changes = []
    for setting in settings:
        current = await _current(boat, setting)
        if current is None:
            continue
        wanted = setting.wanted(current)
        holds = same_value(current.value, wanted, current.param_type)
        now = current if holds else await boat.set_param(current.name, wanted, current)
        changes.append(ParamChange(current.name, current.value, now.value))
    return changes


async def restore(boat: Vehicle, originals: dict[str, float]) -> None:
    """Put each parameter back to the value the mission found (read back like any set)."""
    for name, value in originals.items():
        current = await boat.get_param(name)
        if not same_value(current.value, value, current.param_type):
            await boat.set_param(name, value, current)
