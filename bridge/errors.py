"""Errors raised by the MAVLink bridge.

Every async call of the bridge either succeeds or raises one of these, so a mission loop can
tell "the boat said no" (:class:`CommandRefused`) from "the boat said nothing"
(:class:`CommandTimeout`) from "we refused to ask" (:class:`TargetOutsideArea`).
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mav


def _enum_name(enum: str, value: int) -> str:
    entry = mav.enums.get(enum, {}).get(value)
    return entry.name if entry is not None else str(value)


class BridgeError(Exception):
    """Base class of every bridge error."""


class TransportError(BridgeError):
    """An address could not be parsed, opened, or a needed package is missing."""


class BridgeTimeout(BridgeError, TimeoutError):
    """Something we waited for did not happen in time."""


class VehicleNotFound(BridgeTimeout):
    """No heartbeat from the wanted system id arrived in time."""


class VehicleLost(BridgeError):
    """The vehicle's heartbeat stopped; commands are not sent to a lost vehicle."""


class CommandTimeout(BridgeTimeout):
    """A command got no COMMAND_ACK, even after retries."""

    def __init__(self, command: int, sysid: int, timeout: float) -> None:
        self.command = command
        self.sysid = sysid
        super().__init__(
            f"no COMMAND_ACK for {_enum_name('MAV_CMD', command)} from system {sysid} "
            f"within {timeout:.1f} s"
        )


class CommandRefused(BridgeError):
    """The vehicle answered a command with a result other than MAV_RESULT_ACCEPTED.

    ``reason`` holds the last STATUSTEXT the vehicle sent around the refusal, when there is one
    (ArduPilot explains refused arming with "PreArm: ..." texts).
    """

    def __init__(self, command: int, result: int, sysid: int, reason: str = "") -> None:
        self.command = command
        self.result = result
        self.sysid = sysid
        self.reason = reason
        text = (
            f"system {sysid} refused {_enum_name('MAV_CMD', command)}: "
            f"{_enum_name('MAV_RESULT', result)}"
        )
        super().__init__(f"{text} ({reason})" if reason else text)

    @property
    def command_name(self) -> str:
        """The MAV_CMD name of the refused command."""
        return _enum_name("MAV_CMD", self.command)

    @property
    def result_name(self) -> str:
        """The MAV_RESULT name the vehicle answered."""
        return _enum_name("MAV_RESULT", self.result)


class ArmingRefused(CommandRefused):
    """Arming stayed refused until the timeout ran out."""


class ModeError(BridgeError):
    """A flight mode name is unknown for this autopilot, or the mode did not take."""


class WrongMode(BridgeError):
    """A call needs the vehicle in another mode (e.g. goto needs GUIDED)."""


class TargetOutsideArea(BridgeError):
    """A position target lies outside the allowed water area; nothing was sent."""

    def __init__(self, lat: float, lon: float) -> None:
        self.lat = lat
        self.lon = lon
        super().__init__(f"target {lat:.7f}, {lon:.7f} is outside the water area; not sent")


class TargetNotAccepted(BridgeError):
    """The vehicle did not take a position target (e.g. it lies outside its own fence)."""


class MissionTransferError(BridgeError):
    """A mission/fence upload or download failed (MISSION_ACK error or protocol timeout)."""

    def __init__(self, message: str, result: int | None = None) -> None:
        self.result = result
        if result is not None:
            message = f"{message}: {_enum_name('MAV_MISSION_RESULT', result)}"
        super().__init__(message)


class BackgroundTaskFailed(BridgeError):
    """A background task of the bridge (heartbeat, link watchdog, ...) died.

    ``task`` names it; the exception it died of is ``__cause__`` (and ``Bridge.failure``).
    """

    def __init__(self, task: str, cause: BaseException) -> None:
        self.task = task
        super().__init__(f"bridge task {task!r} died: {type(cause).__name__}: {cause}")


class ParamMissing(BridgeTimeout):
    """A parameter read got no PARAM_VALUE, even after retries: the autopilot has no such
    parameter (ArduPilot does not answer for unknown names) or the link is silent."""

    def __init__(self, sysid: int, name: str, timeout: float) -> None:
        self.sysid = sysid
        self.name = name
        self.timeout = timeout
        super().__init__(f"system {sysid} did not answer for parameter {name} within "
                         f"{timeout:.1f} s (no such parameter on this autopilot?)")


class ParamNotSet(BridgeError):
    """A PARAM_SET was not taken: the read-back shows another value, or none came."""

    def __init__(self, sysid: int, name: str, wanted: float, got: float | None) -> None:
        self.sysid = sysid
        self.name = name
        self.wanted = wanted
        self.got = got
        seen = "no read-back" if got is None else f"it reads back {got:g}"
        super().__init__(f"system {sysid} did not take {name} = {wanted:g}: {seen}")
