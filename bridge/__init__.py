"""MAVLink 2 bridge to autopilots (ArduPilot Rover boats first, PX4 second) over asyncio.

Public API: :class:`Bridge` (links, routing by system id, heartbeat, link-loss watchdog),
:class:`Vehicle` (arm, modes, goto, hold, RTL, fence, telemetry), :class:`Telemetry`
snapshots, the :mod:`bridge.errors` exceptions, the mission protocol types, and MAVLink 2
signing (:mod:`bridge.signing`: key files, the signature rules). What the bridge lets in is
range-checked by :mod:`bridge.edge`.
"""

from .bridge import LOST_AFTER_S, Bridge, VehicleEvent
from .errors import (
    ArmingRefused,
    BackgroundTaskFailed,
    BridgeError,
    BridgeTimeout,
    CommandRefused,
    CommandTimeout,
    MissionTransferError,
    ModeError,
    ParamMissing,
    ParamNotSet,
    TargetNotAccepted,
    TargetOutsideArea,
    TransportError,
    VehicleLost,
    VehicleNotFound,
    WrongMode,
)
from .link import Link
from .mission_protocol import Fence, MissionItem
from .params import ParamValue
from .signing import SigningPolicy, generate_signing_key, load_signing_key, passphrase_key
from .telemetry import Telemetry, distance_m
from .transport import Address, parse_address
from .vehicle import Area, StatusText, StreamRates, Vehicle

__all__ = [
    "LOST_AFTER_S", "Address", "Area", "ArmingRefused", "BackgroundTaskFailed", "Bridge",
    "BridgeError", "BridgeTimeout", "CommandRefused", "CommandTimeout", "Fence", "Link",
    "MissionItem", "MissionTransferError", "ModeError", "ParamMissing", "ParamNotSet",
    "ParamValue", "SigningPolicy", "StatusText",
    "StreamRates", "TargetNotAccepted", "TargetOutsideArea", "Telemetry", "TransportError",
    "Vehicle", "VehicleEvent", "VehicleLost", "VehicleNotFound", "WrongMode", "distance_m",
    "generate_signing_key", "load_signing_key", "parse_address", "passphrase_key",
]
