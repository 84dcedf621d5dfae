"""The commands :class:`~sim.sitl.boat.SitlBoat` takes, as ArduPilot Rover 4.7 takes them.

COMMAND_LONG and COMMAND_INT (each answered with COMMAND_ACK; UNSUPPORTED for unknown
commands), SET_MODE, SET_POSITION_TARGET_GLOBAL_INT and SETUP_SIGNING; with them the arming
checks, the mode changes, the GUIDED target, home, and the stream requests
(SET_MESSAGE_INTERVAL, REQUEST_MESSAGE). The parameter and mission protocols are
:mod:`sim.sitl.boat_params` and :mod:`sim.sitl.boat_mission`; ``SitlBoat._message_handlers``
says which part takes which message.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .autopilot_params import ParamTable
from .boat_fence import _FENCE_RECOVERY_S, FENCE_ALT_MAX, FENCE_CIRCLE, FENCE_POLYGON, fence_names
from .boat_model import BoatModel
from .boat_modes import _DRIVING_MODES, _NEEDS_POSITION, MODE_NAMES, MODES

_GLOBAL_FRAMES = {mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                  mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT, mavlink.MAV_FRAME_GLOBAL_INT,
                  mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                  mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT}
_POS_IGNORED = (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE
                | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE)
_ARDUPILOT_FORCE = 21196  # ArduPilot's "force" magic for arm/disarm param2


class _Commands:
    """The boat's command handling: COMMAND_LONG / COMMAND_INT, arming and disarming, mode
    changes, GUIDED targets, home, stream intervals and requests, and SETUP_SIGNING.

    It changes the boat's mode, arming, GUIDED target, mission index, cruise speed (on the
    motion model), home lock and stream schedule; it reads the parameters, fix and position
    estimate, battery, the mission items and the fence's breaches. Fence enabling is
    :class:`~sim.sitl.boat_fence._FenceBehaviour`'s, the signing key and home the boat's own.
    """

    parameters: ParamTable
    model: BoatModel
    items: dict[int, list]
    mode: str
    armed: bool
    gps_fix: bool
    position_ok: bool
    battery_wh: float
    guided_target: tuple[float, float] | None
    mission_index: int
    _home_set: bool
    _home_locked: bool
    _next_home_check: float
    _rtl_reached: bool
    _sim_now: float
    _intervals: dict[int, float]  # msg id -> interval in sim seconds
    _next_due: dict[int, float]
    _generators: dict[int, Callable[[], mavlink.MAVLink_message | None]]
    _fence_breaches: int
    _fence_recovery_until: float
    _send: Callable[[mavlink.MAVLink_message], None]
    _send_text: Callable[[int, str], None]
    _set_home: Callable[[tuple[float, float]], None]
    _set_signing: Callable[[bytes | None, int | None], None]
    _fence_enable: Callable[[int, float], int]
    _fence_effective: Callable[[], int]
    if TYPE_CHECKING:
        @property
        def position(self) -> tuple[float, float]: ...

    def _on_setup_signing(self, msg) -> None:
        # Reaches here only signed with our key, or while we have none: the parser drops
        # the rest.
        if self.armed:
            self._send_text(mavlink.MAV_SEVERITY_WARNING, "ERROR: Won't setup signing when armed")
            return
        key = bytes(msg.secret_key)
        if msg.initial_timestamp == 0 and not any(key):
            self._set_signing(None, None)
        else:
            self._set_signing(key, msg.initial_timestamp)

    def _on_command_long(self, msg) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                  msg.param7)
        self._ack(msg, self._command(msg.command, params, (msg.param5, msg.param6), False))

    def _on_command_int(self, msg) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        self._ack(msg, self._command(msg.command, params, (msg.x * 1e-7, msg.y * 1e-7), True))

    def _ack(self, msg, result: int) -> None:
        self._send(mavlink.MAVLink_command_ack_message(
            msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    def _command(self, command: int, p: tuple, location: tuple[float, float],
                 as_int: bool) -> int:
        if command == mavlink.MAV_CMD_DO_REPOSITION:  # ArduPilot takes it as COMMAND_INT only
            return self._reposition(p, location) if as_int else mavlink.MAV_RESULT_UNSUPPORTED
        handlers = {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: lambda: self._arm_disarm(p[0], p[1]),
            mavlink.MAV_CMD_DO_SET_MODE: lambda: self._set_mode(int(p[1]))
            if int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            else mavlink.MAV_RESULT_DENIED,
            mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda: self._set_mode(MODES["RTL"]),
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: lambda: self._set_interval(int(p[0]), p[1]),
            mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: lambda: self._report_interval(int(p[0])),
            mavlink.MAV_CMD_REQUEST_MESSAGE: lambda: self._request_message(int(p[0])),
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
                lambda: self._request_message(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
            mavlink.MAV_CMD_GET_HOME_POSITION: self._get_home_position,
            mavlink.MAV_CMD_DO_FENCE_ENABLE: lambda: self._fence_enable(int(p[0]), p[1]),
            mavlink.MAV_CMD_DO_CHANGE_SPEED: lambda: self._change_speed(p[1]),
            mavlink.MAV_CMD_DO_SET_HOME: lambda: self._do_set_home(p[0], location),
        }
        handler = handlers.get(command)
        return handler() if handler is not None else mavlink.MAV_RESULT_UNSUPPORTED

    def _arming_failure(self) -> str | None:
        """The first of ArduPilot's arming checks that fails now (None: it may arm)."""
        if not self.gps_fix:
            return "AHRS: waiting for home"
        if self.mode in _NEEDS_POSITION and not self.position_ok:
            return "AHRS: not using configured AHRS type"
        if self.battery_wh <= 0:
            return "Battery 1 below minimum arming capacity"
        breached = self._fence_breaches & self._fence_effective()
        if breached:
            return f"Vehicle breaching {fence_names(breached)}"
        return None

    def _arm_disarm(self, arm: float, force: float) -> int:
        if arm < 0.5:
            self._disarm()
            return mavlink.MAV_RESULT_ACCEPTED
        if self.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        failure = None if int(force) == _ARDUPILOT_FORCE else self._arming_failure()
        if failure is not None:
            self._send_text(mavlink.MAV_SEVERITY_CRITICAL, f"Arm: {failure}")
            return mavlink.MAV_RESULT_FAILED
        self.armed = True
        self._send_text(mavlink.MAV_SEVERITY_INFO, "Throttle armed")
        return mavlink.MAV_RESULT_ACCEPTED

    def _disarm(self) -> None:
        if self.armed:
            self.armed = False
            self._send_text(mavlink.MAV_SEVERITY_INFO, "Throttle disarmed")
            self._next_home_check = 0.0  # home follows at once (Rover's update_home)

    def _mode_allowed(self, name: str) -> bool:
        # as ArduPilot: a disarmed boat takes any mode; an armed one needs a position estimate
        if name in _NEEDS_POSITION and self.armed and not self.position_ok:
            return False
        # Rover will not enter AUTO without a mission beyond home
        return name != "AUTO" or len(self.items[mavlink.MAV_MISSION_TYPE_MISSION]) > 1

    def _set_mode(self, number: int) -> int:
        name = MODE_NAMES.get(number)
        if name is None or name == "INITIALISING":
            return mavlink.MAV_RESULT_FAILED
        if not self._mode_allowed(name):
            self._send_text(mavlink.MAV_SEVERITY_WARNING, "Flight mode change failed")
            return mavlink.MAV_RESULT_FAILED
        self._change_mode(name)
        return mavlink.MAV_RESULT_ACCEPTED

    def _change_mode(self, name: str) -> None:
        """A mode change as Rover::set_mode makes it: during a breach it starts the fence's
        manual recovery (breaches ignored for 10 s)."""
        if name == self.mode:
            return  # Rover does not re-enter the mode it is in
        if self._fence_breaches & (FENCE_CIRCLE | FENCE_POLYGON | FENCE_ALT_MAX):
            self._fence_recovery_until = self._sim_now + _FENCE_RECOVERY_S
            self._send_text(mavlink.MAV_SEVERITY_INFO, "Manual recovery started")
        self._enter_mode(name)

    def _enter_mode(self, name: str) -> None:
        if name == self.mode:
            return
        self.model.stop()
        self.guided_target = None
        self._rtl_reached = False
        if name == "AUTO":
            self.mission_index = 1
        self.model.cruise_speed_m_s = self._mode_speed(name)
        self.mode = name

    def _mode_speed(self, name: str) -> float:
        """The speed a mode sails at, read on entering it (AR_WPNav's default speed)."""
        speed = self.parameters["WP_SPEED"] or self.parameters["CRUISE_SPEED"]
        if name in ("RTL", "SMART_RTL") and self.parameters["RTL_SPEED"] > 0:
            speed = self.parameters["RTL_SPEED"]
        return speed

    def _set_interval(self, msg_id: int, interval_us: float) -> int:
        if msg_id not in self._generators:
            return mavlink.MAV_RESULT_FAILED
        if interval_us < 0:
            self._intervals.pop(msg_id, None)
        else:
            seconds = 1.0 if interval_us == 0 else interval_us * 1e-6
            self._intervals[msg_id] = seconds
            self._next_due[msg_id] = self._sim_now  # first one now, as ArduPilot does
        return mavlink.MAV_RESULT_ACCEPTED

    def _report_interval(self, msg_id: int) -> int:
        interval = self._intervals.get(msg_id)
        us = -1 if interval is None else round(interval * 1e6)
        self._send(mavlink.MAVLink_message_interval_message(msg_id, us))
        return mavlink.MAV_RESULT_ACCEPTED

    def _request_message(self, msg_id: int) -> int:
        generator = self._generators.get(msg_id)
        if generator is None:
            return mavlink.MAV_RESULT_FAILED
        if msg_id == mavlink.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT and self.mode != "GUIDED":
            return mavlink.MAV_RESULT_FAILED

        def send() -> None:
            msg = generator()
            if msg is not None:  # e.g. no home yet: accepted, and nothing comes (ArduPilot)
                self._send(msg)

        # ArduPilot acks first and sends the message from its queue shortly after.
        asyncio.get_running_loop().call_soon(send)
        return mavlink.MAV_RESULT_ACCEPTED

    def _get_home_position(self) -> int:
        if not self._home_set:
            return mavlink.MAV_RESULT_FAILED
        return self._request_message(mavlink.MAVLINK_MSG_ID_HOME_POSITION)

    def _change_speed(self, speed: float) -> int:
        # Rover takes a new speed only while a mode drives the boat somewhere (GUIDED
        # stopped or loitering, MANUAL and HOLD refuse it); it lasts until the mode changes.
        driving = self.model.target is not None or (
            self.mode == "GUIDED" and self.guided_target is not None)  # set, not yet steered
        if self.mode not in _DRIVING_MODES or not driving or speed < 0:
            return mavlink.MAV_RESULT_FAILED
        self.model.cruise_speed_m_s = speed
        return mavlink.MAV_RESULT_ACCEPTED

    def _do_set_home(self, use_current: float, location: tuple[float, float]) -> int:
        if use_current >= 0.5:
            if not self.gps_fix:
                return mavlink.MAV_RESULT_FAILED
            location = self.position
        self._home_locked = True  # Rover's set_home(loc, lock=true)
        self._send_text(mavlink.MAV_SEVERITY_INFO,
                        f"Set HOME to {location[0]:.6f} {location[1]:.6f} at 0.00m")
        self._set_home(location)
        return mavlink.MAV_RESULT_ACCEPTED

    def _reposition(self, p: tuple, location: tuple[float, float]) -> int:
        """DO_REPOSITION as Rover handles it: optionally switch to GUIDED, then set the target
        (outside the fence too: the fence acts once the boat gets there)."""
        change_mode = int(p[1]) & mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
        if self.mode != "GUIDED" and not change_mode:
            return mavlink.MAV_RESULT_DENIED
        if location == (0.0, 0.0):
            return mavlink.MAV_RESULT_DENIED
        if self.mode != "GUIDED" and self._set_mode(MODES["GUIDED"]) != mavlink.MAV_RESULT_ACCEPTED:
            return mavlink.MAV_RESULT_FAILED
        if p[0] > 0:  # NaN (unchanged) compares false
            self.model.cruise_speed_m_s = p[0]
        self.guided_target = location
        return mavlink.MAV_RESULT_ACCEPTED

    def _on_position_target(self, msg) -> None:
        if self.mode != "GUIDED" or msg.coordinate_frame not in _GLOBAL_FRAMES:
            return
        if msg.type_mask & _POS_IGNORED:
            return  # velocity-only targets: not modelled
        # Rover takes a destination outside the fence: avoidance and the breach action act
        self.guided_target = (msg.lat_int * 1e-7, msg.lon_int * 1e-7)
