"""MAVLink 2 bridge to autopilots (ArduPilot Rover boats first, PX4 second) over asyncio.

Public API: :class:`Bridge` (links, routing by system id, heartbeat, link-loss watchdog),
:class:`Vehicle` (arm, modes, goto, hold, RTL, fence, telemetry), :class:`Telemetry`
snapshots, the :mod:`bridge.errors` exceptions, the mission protocol types, and MAVLink 2
signing (:mod:`bridge.signing`: key files, the signature rules). What the bridge lets in is
range-checked by :mod:`bridge.edge`. :class:`Forwarder` (:mod:`bridge.forward`) shares the
boats with a ground station such as QGroundControl.

The names below load their module (and with it pymavlink) on first use, so that importing a
submodule that needs no MAVLink (:mod:`bridge.reject_log`, used by the Zenoh bus client) stays
light; ``from bridge import Bridge`` works as before.
"""

from typing import TYPE_CHECKING

import lazy_loader as lazy

if TYPE_CHECKING:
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
    from .forward import Forwarder
    from .geo import distance_m
    from .link import Link
    from .mission_protocol import Fence, MissionItem
    from .params import ParamValue
    from .signing import SigningPolicy, generate_signing_key, load_signing_key, passphrase_key
    from .telemetry import Telemetry
    from .transport import Address, parse_address
    from .vehicle import Area, StatusText, StreamRates, Vehicle

__getattr__, __dir__, _ = lazy.attach(__name__, submod_attrs={
    "bridge": ["LOST_AFTER_S", "Bridge", "VehicleEvent"],
    "errors": ["ArmingRefused", "BackgroundTaskFailed", "BridgeError", "BridgeTimeout",
               "CommandRefused", "CommandTimeout", "MissionTransferError", "ModeError",
               "ParamMissing", "ParamNotSet", "TargetNotAccepted", "TargetOutsideArea",
               "TransportError", "VehicleLost", "VehicleNotFound", "WrongMode"],
    "forward": ["Forwarder"],
    "link": ["Link"],
    "mission_protocol": ["Fence", "MissionItem"],
    "params": ["ParamValue"],
    "signing": ["SigningPolicy", "generate_signing_key", "load_signing_key",
                "passphrase_key"],
    "geo": ["distance_m"],
    "telemetry": ["Telemetry"],
    "transport": ["Address", "parse_address"],
    "vehicle": ["Area", "StatusText", "StreamRates", "Vehicle"],
})

__all__ = [
    "LOST_AFTER_S", "Address", "Area", "ArmingRefused", "BackgroundTaskFailed", "Bridge",
    "BridgeError", "BridgeTimeout", "CommandRefused", "CommandTimeout", "Fence", "Forwarder",
    "Link",
    "MissionItem", "MissionTransferError", "ModeError", "ParamMissing", "ParamNotSet",
    "ParamValue", "SigningPolicy", "StatusText",
    "StreamRates", "TargetNotAccepted", "TargetOutsideArea", "Telemetry", "TransportError",
    "Vehicle", "VehicleEvent", "VehicleLost", "VehicleNotFound", "WrongMode", "distance_m",
    "generate_signing_key", "load_signing_key", "parse_address", "passphrase_key",
]

