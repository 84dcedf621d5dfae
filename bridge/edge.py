"""What the bridge lets in: range checks on the MAVLink fields it uses, and the drop counter.

Every field :func:`bridge.telemetry.fold` folds into :class:`~bridge.telemetry.Telemetry`
(and the few others the bridge reads) has a rule in :data:`RULES`, the one place those rules
live. A message breaking a rule is dropped whole before any vehicle sees it, so a vehicle's
state keeps its previous values rather than taking a latitude of 200 degrees or a battery at
120 %. Fields not listed are bounded by their wire type (a uint8 is 0..255) and used as is.

:class:`RejectLog` counts every dropped message by a short reason ("GLOBAL_POSITION_INT.lat
out of range", "unsigned", "spoofed route", ...) and logs without flooding: a WARNING the
first time a reason occurs, then at most one line per reason every ``interval_s`` carrying
the count since the last line (:mod:`bridge.reject_log`, with the rules here as hints).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from . import reject_log
from .reject_log import LOG_INTERVAL_S

log = logging.getLogger(__name__)

MAX_ALT_MM = 10_000_000  # 10 km: a boat's relative altitude is metres, this is only sanity
MAX_SPEED_CM_S = 10_000  # 100 m/s on any axis
HDG_UNKNOWN = 65535


@dataclass(frozen=True)
class Rule:
    """One field's rule: ``ok(value)`` must hold; ``expected`` says what is allowed."""

    field: str
    ok: Callable[[object], bool]
    expected: str
    problem: str = "out of range"


def _within(low: float, high: float, *also: int) -> Callable[[Any], bool]:
    # any wire value: one of a kind that does not compare raises TypeError, which check() drops
    return lambda v: low <= v <= high or v in also


def _finite(v: object) -> bool:
    values = v if isinstance(v, list | tuple) else (v,)
    return all(math.isfinite(x) for x in values)


def _enum(name: str) -> Callable[[object], bool]:
    values = frozenset(v for v, entry in mavlink.enums[name].items()
                       if not entry.name.endswith("_ENUM_END"))
    return lambda v: v in values


def _lat(field: str) -> Rule:
    return Rule(field, _within(-900_000_000, 900_000_000), "-90..90 deg (degE7)")


def _lon(field: str) -> Rule:
    return Rule(field, _within(-1_800_000_000, 1_800_000_000), "-180..180 deg (degE7)")


def _speed(field: str) -> Rule:
    return Rule(field, _within(-MAX_SPEED_CM_S, MAX_SPEED_CM_S), f"|{field}| <= 100 m/s (cm/s)")


def _finite_rules(*fields: str) -> tuple[Rule, ...]:
    return tuple(Rule(f, _finite, "a finite number", "not finite") for f in fields)


RULES: dict[str, tuple[Rule, ...]] = {
    "GLOBAL_POSITION_INT": (
        _lat("lat"), _lon("lon"),
        Rule("relative_alt", _within(-MAX_ALT_MM, MAX_ALT_MM), "|alt| < 10 km (mm)"),
        _speed("vx"), _speed("vy"), _speed("vz"),
        Rule("hdg", _within(0, 35999, HDG_UNKNOWN), "0..35999 cdeg or 65535 (unknown)"),
    ),
    "HEARTBEAT": (
        # custom_mode (uint32) and base_mode (uint8 flags) take any value: mode_name maps an
        # unknown number to "MODE(n)" and armed is one bit. system_status is an enum.
        Rule("system_status", _enum("MAV_STATE"), "a MAV_STATE value", "not a known value"),
    ),
    "SYS_STATUS": (
        Rule("battery_remaining", _within(-1, 100), "-1 (unknown) or 0..100 %"),
        # Every uint16 is a voltage (65535 means unknown) and every int16 a current (-1
        # unknown, negative while charging): the wire types bound them.
    ),
    "GPS_RAW_INT": (
        Rule("fix_type", _enum("GPS_FIX_TYPE"), "a GPS_FIX_TYPE value", "not a known value"),
        # satellites_visible is a uint8: 0..254, 255 = unknown, by its type.
    ),
    "POSITION_TARGET_GLOBAL_INT": (  # goto's read-back compares lat_int/lon_int
        _lat("lat_int"), _lon("lon_int"),
    ),
    "HOME_POSITION": (_lat("latitude"), _lon("longitude")),  # where RTL goes
    "MISSION_ITEM_INT": (  # a fence download turns param1 into a vertex count
        *_finite_rules("param1"),
    ),
    "ATTITUDE": _finite_rules("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed"),
    "VFR_HUD": _finite_rules("airspeed", "groundspeed", "alt", "climb"),
}


def check(msg: mavlink.MAVLink_message) -> str | None:
    """Why ``msg`` must be dropped ("TYPE.field out of range"), or None when it passes."""
    kind = msg.get_type()
    for rule in RULES.get(kind, ()):
        value = getattr(msg, rule.field, None)
        if value is None:
            continue  # an extension field a MAVLink 1 frame does not carry
        try:
            ok = rule.ok(value)
        except TypeError:  # a value of the wrong kind is as bad as one out of range
            ok = False
        if not ok:
            return f"{kind}.{rule.field} {rule.problem}"
    return None


def expected(reason: str) -> str:
    """What the rule behind a "TYPE.field problem" reason allows ("" for other reasons)."""
    kind, _, rest = reason.partition(".")
    field = rest.split(" ", 1)[0]
    for rule in RULES.get(kind, ()):
        if rule.field == field:
            return rule.expected
    return ""


class RejectLog(reject_log.RejectLog):
    """:class:`bridge.reject_log.RejectLog` with the bridge's defaults: logs to this module's
    logger, names the messages "MAVLink message" and hints with the rules' :func:`expected`."""

    def __init__(self, interval_s: float = LOG_INTERVAL_S,
                 clock: Callable[[], float] = time.monotonic,
                 logger: logging.Logger = log, *, what: str = "MAVLink message",
                 hint: Callable[[str], str] | None = None) -> None:
        if hint is None and what == "MAVLink message":
            hint = expected
        super().__init__(interval_s, clock, logger, what=what, hint=hint)
