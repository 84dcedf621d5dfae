"""The messages :class:`~sim.sitl.boat.SitlBoat` makes, filled in as ArduPilot Rover 4.7 SITL
fills them.

Streamed at their intervals (SITL's 1 Hz defaults, or what SET_MESSAGE_INTERVAL asked: see
:mod:`sim.sitl.boat_commands`), at most one of each a tick: HEARTBEAT, SYS_STATUS, GPS_RAW_INT,
GLOBAL_POSITION_INT, ATTITUDE, VFR_HUD, BATTERY_STATUS, POSITION_TARGET_GLOBAL_INT (in GUIDED)
and FENCE_STATUS (while fenced); HEARTBEAT also at least once a wall second whatever the
speed-up. HOME_POSITION and AUTOPILOT_VERSION come when asked (or, HOME_POSITION, when home
moves).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .autopilot_params import ParamTable
from .boat_model import BoatModel
from .boat_modes import _AUTOPILOT_MODES, _MANUAL_INPUT_MODES, MODES

# SYS_STATUS bits as SITL reports them; the geofence, GPS, AHRS and pre-arm ones change
_SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_GPS
            | mavlink.MAV_SYS_STATUS_AHRS | mavlink.MAV_SYS_STATUS_PREARM_CHECK
            | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY)
_GEOFENCE = mavlink.MAV_SYS_STATUS_GEOFENCE
FIRMWARE = "ArduRover V4.7.0-dev (trashfleet sim)"
_FW_VERSION = (4 << 24) | (7 << 16) | (0 << 8) | mavlink.FIRMWARE_VERSION_TYPE_DEV
_HEARTBEAT_WALL_S = 1.0


class _Telemetry:
    """The boat's outgoing messages: the streams it sends each tick, and the builders that
    SET_MESSAGE_INTERVAL and REQUEST_MESSAGE reach through ``_generators``.

    It reads the boat's state (mode, arming, fix and position estimate, motion model, home,
    GUIDED target, battery, last pre-arm result, the fence's state) and keeps the stream
    schedule (``_intervals``, ``_next_due``, ``_last_heartbeat_wall``); all it sends goes out by
    the boat's ``_send``.
    """

    sysid: int
    parameters: ParamTable
    model: BoatModel
    mode: str
    armed: bool
    gps_fix: bool
    position_ok: bool
    home: tuple[float, float]
    guided_target: tuple[float, float] | None
    battery_wh: float
    _battery_full_wh: float
    _prearm_ok: bool
    _position_reported: bool
    _home_set: bool
    _sim_now: float
    _intervals: dict[int, float]  # msg id -> interval in sim seconds
    _next_due: dict[int, float]
    _generators: dict[int, Callable[[], mavlink.MAVLink_message | None]]
    _last_heartbeat_wall: float
    _fence_enabled: int
    _fence_breaches: int
    _fence_breach_count: int
    _fence_breach_ms: int
    _avoid_limiting: bool
    _send: Callable[[mavlink.MAVLink_message], None]
    _fence_present: Callable[[], int]
    _fence_effective: Callable[[], int]
    if TYPE_CHECKING:
        @property
        def position(self) -> tuple[float, float]: ...

    def _emit_streams(self, sim_now: float, wall: float) -> None:
        for msg_id, interval in self._intervals.items():
            due = self._next_due.get(msg_id, 0.0)
            if sim_now < due:
                continue
            # At most one per tick; never queue a burst after a stall.
            self._next_due[msg_id] = max(due + interval, sim_now)
            msg = self._generators[msg_id]()
            if msg is not None:  # some exist only in a mode (GUIDED) or state (fenced)
                self._send(msg)
            if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
                self._last_heartbeat_wall = wall
        if wall - self._last_heartbeat_wall >= _HEARTBEAT_WALL_S:
            self._send(self._heartbeat())
            self._last_heartbeat_wall = wall

    def _message_generators(self) -> dict[int, Callable[[], mavlink.MAVLink_message | None]]:
        return {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: self._gps_raw,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position,
            mavlink.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            mavlink.MAVLINK_MSG_ID_VFR_HUD: self._vfr_hud,
            mavlink.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
            mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: self._battery_status,
            mavlink.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT: self._position_target,
            mavlink.MAVLINK_MSG_ID_FENCE_STATUS: self._fence_status,
        }

    def _time_boot_ms(self) -> int:
        return int(self._sim_now * 1000) & 0xFFFFFFFF

    def _heartbeat(self) -> mavlink.MAVLink_message:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.mode in _AUTOPILOT_MODES:
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.mode in _MANUAL_INPUT_MODES:
            base |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if self.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        state = mavlink.MAV_STATE_STANDBY if self.mode == "HOLD" else mavlink.MAV_STATE_ACTIVE
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_SURFACE_BOAT, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
            MODES[self.mode], state, 3)

    def _battery_fraction(self) -> float:
        return self.battery_wh / self._battery_full_wh if self._battery_full_wh else 0.0

    def _sys_status(self) -> mavlink.MAVLink_message:
        fence_present = bool(self._fence_present())
        # AC_Fence::sys_status_*: enabled unless FENCE_ACTION only reports; failed = breached
        fence_enabled = fence_present and self._fence_enabled != 0 and \
            int(self.parameters["FENCE_ACTION"]) != 0
        present = _SENSORS | (_GEOFENCE if fence_present else 0)
        enabled = present & ~(0 if fence_enabled else _GEOFENCE)
        health = present
        if not self.gps_fix:
            health &= ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
        if not self.position_ok:
            health &= ~mavlink.MAV_SYS_STATUS_AHRS
        if not self._prearm_ok:
            health &= ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
        if self._fence_breaches:
            health &= ~_GEOFENCE
        fraction = self._battery_fraction()
        volts = 10.5 + 2.1 * fraction
        amps = 1.5 + 5.0 * self.model.speed_m_s if self.armed else 0.3
        return mavlink.MAVLink_sys_status_message(
            present, enabled, health, 250, round(volts * 1000), round(amps * 100),
            round(100 * fraction), 0, 0, 0, 0, 0, 0)

    def _gps_raw(self) -> mavlink.MAVLink_message:
        fix = mavlink.GPS_FIX_TYPE_3D_FIX if self.gps_fix else mavlink.GPS_FIX_TYPE_NO_FIX
        lat, lon = self._reported_position()
        return mavlink.MAVLink_gps_raw_int_message(
            int(self._sim_now * 1e6), fix, lat, lon, 0, 80 if self.gps_fix else 9999, 65535,
            round(self.model.speed_m_s * 100), round(self.model.heading_deg * 100) % 36000,
            12 if self.gps_fix else 0)

    def _reported_position(self) -> tuple[int, int]:
        # ArduPilot has no position to report before its EKF uses GPS: it sends zeros.
        if not self.gps_fix:
            return 0, 0
        return round(self.model.lat * 1e7), round(self.model.lon * 1e7)

    def _global_position(self) -> mavlink.MAVLink_message:
        lat, lon = self._reported_position()
        self._position_reported = self._position_reported or bool(lat or lon)
        vn, ve = self.model.velocity_ne
        return mavlink.MAVLink_global_position_int_message(
            self._time_boot_ms(), lat, lon, 0, 0, round(vn * 100), round(ve * 100), 0,
            round(self.model.heading_deg * 100) % 36000)

    def _attitude(self) -> mavlink.MAVLink_message:
        yaw = math.radians(((self.model.heading_deg + 180.0) % 360.0) - 180.0)
        return mavlink.MAVLink_attitude_message(self._time_boot_ms(), 0, 0, yaw, 0, 0, 0)

    def _vfr_hud(self) -> mavlink.MAVLink_message:
        throttle = round(100 * self.model.speed_m_s / max(0.1, self.model.cruise_speed_m_s))
        return mavlink.MAVLink_vfr_hud_message(
            self.model.speed_m_s, self.model.speed_m_s, round(self.model.heading_deg) % 360,
            min(100, throttle), 0, 0)

    def _home_position(self) -> mavlink.MAVLink_message | None:
        if not self._home_set:
            return None  # ArduPilot has no home to tell before its first fix
        return mavlink.MAVLink_home_position_message(
            round(self.home[0] * 1e7), round(self.home[1] * 1e7), 0, 0, 0, 0,
            [1, 0, 0, 0], 0, 0, 0, int(self._sim_now * 1e6))

    def _autopilot_version(self) -> mavlink.MAVLink_message:
        caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT)
        return mavlink.MAVLink_autopilot_version_message(
            caps, _FW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0x1209, 0x5740,
            1000 + self.sysid)

    def _battery_status(self) -> mavlink.MAVLink_message:
        fraction = self._battery_fraction()
        cells = [round((10.5 + 2.1 * fraction) * 1000 / 3)] * 3 + [65535] * 7
        return mavlink.MAVLink_battery_status_message(
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767, cells,
            -1, -1, -1, round(100 * fraction))

    def _position_target(self) -> mavlink.MAVLink_message | None:
        if self.mode != "GUIDED":
            return None  # Rover streams it in GUIDED only
        lat, lon = self.guided_target or self.position
        return mavlink.MAVLink_position_target_global_int_message(
            self._time_boot_ms(), mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0xDF8,
            round(lat * 1e7), round(lon * 1e7), 0, 0, 0, 0, 0, 0, 0, 0, 0)

    def _fence_status(self) -> mavlink.MAVLink_message | None:
        if not self._fence_effective():
            return None  # ArduPilot reports the fence only while it is enabled
        kind = mavlink.FENCE_BREACH_BOUNDARY if self._fence_breaches else mavlink.FENCE_BREACH_NONE
        mitigation = (mavlink.FENCE_MITIGATE_VEL_LIMIT if self._avoid_limiting
                      else mavlink.FENCE_MITIGATE_NONE)
        return mavlink.MAVLink_fence_status_message(
            1 if self._fence_breaches else 0, self._fence_breach_count, kind,
            self._fence_breach_ms, mitigation)
