"""The latest-known state of one vehicle, folded from its telemetry messages."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .modes import mode_name

PREARM_BIT = mavlink.MAV_SYS_STATUS_PREARM_CHECK  # ArduPilot: health bit set when checks pass
_HDG_UNKNOWN = 65535


@dataclass(frozen=True)
class Telemetry:
    """A snapshot of a vehicle's state. ``None`` means "not reported yet".

    ``time`` is the event-loop clock (``loop.time()``, seconds) of the message that last
    changed the snapshot. Positions are WGS84 degrees; ``alt_m`` is relative to home.
    """

    sysid: int
    time: float = 0.0
    lat: float | None = None
    lon: float | None = None
    alt_m: float | None = None
    heading_deg: float | None = None
    ground_speed_m_s: float | None = None
    mode: str = "UNKNOWN"
    custom_mode: int = -1
    armed: bool = False
    system_status: int = mavlink.MAV_STATE_UNINIT
    battery_voltage_v: float | None = None
    battery_current_a: float | None = None
    battery_remaining_pct: int | None = None
    gps_fix_type: int | None = None
    satellites_visible: int | None = None
    prearm_ok: bool | None = None
    home_lat: float | None = None  # the autopilot's home (HOME_POSITION): where RTL goes
    home_lon: float | None = None
    lost: bool = False

    @property
    def has_position(self) -> bool:
        """Whether a usable position has been reported (autopilots send 0, 0 before a fix)."""
        return self.lat is not None and self.lon is not None and (self.lat, self.lon) != (0, 0)


def fold(state: Telemetry, msg: mavlink.MAVLink_message, autopilot: int, now: float) -> Telemetry:
    """The state after one message; the same object when the message carries no telemetry.

    Values are taken as they come: the bridge drops messages that break the range rules of
    :mod:`bridge.edge` before they get here.
    """
    kind = msg.get_type()
    if kind == "GLOBAL_POSITION_INT":
        return replace(
            state,
            time=now,
            lat=msg.lat * 1e-7,
            lon=msg.lon * 1e-7,
            alt_m=msg.relative_alt * 1e-3,
            heading_deg=None if msg.hdg == _HDG_UNKNOWN else msg.hdg * 0.01,
            ground_speed_m_s=math.hypot(msg.vx, msg.vy) * 0.01,
        )
    if kind == "HEARTBEAT":
        return replace(
            state,
            time=now,
            mode=mode_name(autopilot, msg.custom_mode),
            custom_mode=msg.custom_mode,
            armed=bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED),
            system_status=msg.system_status,
        )
    if kind == "SYS_STATUS":
        prearm_known = bool(msg.onboard_control_sensors_present & PREARM_BIT)
        return replace(
            state,
            time=now,
            battery_voltage_v=None if msg.voltage_battery == 65535 else msg.voltage_battery * 1e-3,
            battery_current_a=None if msg.current_battery == -1 else msg.current_battery * 0.01,
            battery_remaining_pct=None if msg.battery_remaining == -1 else msg.battery_remaining,
            prearm_ok=bool(msg.onboard_control_sensors_health & PREARM_BIT)
            if prearm_known else state.prearm_ok,
        )
    if kind == "HOME_POSITION":
        return replace(state, time=now, home_lat=msg.latitude * 1e-7,
                       home_lon=msg.longitude * 1e-7)
    if kind == "GPS_RAW_INT":
        return replace(
            state, time=now, gps_fix_type=msg.fix_type,
            satellites_visible=None if msg.satellites_visible == 255 else msg.satellites_visible,
        )
    return state


