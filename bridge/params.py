"""The MAVLink parameter protocol, seen from the ground: read one, set one with read-back.

PARAM_REQUEST_READ (by name) -> PARAM_VALUE; PARAM_SET -> PARAM_VALUE echoing the value the
vehicle now holds. Both are re-sent on silence: neither request is acked otherwise, and a
vehicle that does not have the parameter stays silent (ArduPilot does), so "no answer after
the retries" is read as "no such parameter" (:class:`~bridge.errors.ParamMissing`).

Values travel as a float. ArduPilot converts integers to float ("C cast"); PX4 puts the
integer's bytes into the float ("bytewise"): :func:`decode` and :func:`encode` take the
``bytewise`` flag to read and write both.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import struct
from collections.abc import Iterator
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .errors import ParamMissing, ParamNotSet
from .mission_protocol import MissionPeer

REQUEST_TIMEOUT_S = 0.5  # wall seconds before a read or set is sent again
RETRIES = 4
_INT_TYPES = {
    mavlink.MAV_PARAM_TYPE_UINT8: "<B", mavlink.MAV_PARAM_TYPE_INT8: "<b",
    mavlink.MAV_PARAM_TYPE_UINT16: "<H", mavlink.MAV_PARAM_TYPE_INT16: "<h",
    mavlink.MAV_PARAM_TYPE_UINT32: "<I", mavlink.MAV_PARAM_TYPE_INT32: "<i",
}


# What the parameter protocol needs from a vehicle is what the mission protocol needs: its ids,
# send, and a queue of its messages by type (bridge.vehicle.Vehicle is one).
ParamPeer = MissionPeer


@dataclass(frozen=True)
class ParamValue:
    """One parameter as the vehicle reported it: its value (decoded) and MAV_PARAM_TYPE."""

    name: str
    value: float
    param_type: int

    @property
    def is_integer(self) -> bool:
        return self.param_type in _INT_TYPES


def decode(raw: float, param_type: int, bytewise: bool) -> float:
    """The value a PARAM_VALUE's float carries, for either encoding."""
    if bytewise and param_type in _INT_TYPES:
        return float(struct.unpack(_INT_TYPES[param_type], struct.pack("<f", raw)[
            :struct.calcsize(_INT_TYPES[param_type])])[0])
    return float(raw)


def encode(value: float, param_type: int, bytewise: bool) -> float:
    """The float to put in PARAM_SET for ``value`` of ``param_type``."""
    if param_type in _INT_TYPES:
        number = round(value)
        if bytewise:
            fmt = _INT_TYPES[param_type]
            packed = struct.pack(fmt, number).ljust(4, b"\0")
            return struct.unpack("<f", packed)[0]
        return float(number)
    return float(value)


def same_value(a: float, b: float, param_type: int) -> bool:
    """Whether a read-back matches what was set (integers exactly, floats to float32)."""
    if not (math.isfinite(a) and math.isfinite(b)):
        return False  # a NaN read-back is no confirmation (PX4's bytewise ints are decoded first)
    if param_type in _INT_TYPES:
        return round(a) == round(b)
    return math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-6)


def _name(msg: mavlink.MAVLink_message) -> str:
    raw = msg.param_id
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.rstrip("\0")


def _id_bytes(name: str) -> bytes:
    encoded = name.encode("ascii")
    if not 0 < len(encoded) <= 16:
        raise ValueError(f"parameter name '{name}' must be 1 to 16 ASCII characters")
    return encoded


@contextlib.contextmanager
def _values(peer: ParamPeer) -> Iterator[asyncio.Queue]:
    with peer.listen("PARAM_VALUE") as queue:
        yield queue


async def _answer(queue: asyncio.Queue, name: str, timeout: float):
    """The next PARAM_VALUE for ``name`` within ``timeout`` (others are skipped: ArduPilot
    sends some on its own), or None."""
    loop = asyncio.get_running_loop()
    until = loop.time() + timeout
    while (left := until - loop.time()) > 0:
        try:
            msg = await asyncio.wait_for(queue.get(), left)
        except TimeoutError:
            return None
        if _name(msg) == name:
            return msg
    return None


async def read(peer: ParamPeer, name: str, *, bytewise: bool = False,
               retries: int = RETRIES) -> ParamValue:
    """Read parameter ``name``; ParamMissing when the vehicle never answers."""
    request = mavlink.MAVLink_param_request_read_message(peer.sysid, peer.compid, _id_bytes(name),
                                                         -1)
    with _values(peer) as queue:
        for _ in range(retries):
            peer.send(request)
            msg = await _answer(queue, name, REQUEST_TIMEOUT_S)
            if msg is not None:
                return ParamValue(name, decode(msg.param_value, msg.param_type, bytewise),
                                  msg.param_type)
    raise ParamMissing(peer.sysid, name, retries * REQUEST_TIMEOUT_S)


async def write(peer: ParamPeer, current: ParamValue, value: float, *, bytewise: bool = False,
                retries: int = RETRIES) -> ParamValue:
    """Set ``current``'s parameter to ``value`` (in its own type) and return the read-back;
    ParamNotSet when the vehicle echoes another value or never echoes."""
    name, kind = current.name, current.param_type
    request = mavlink.MAVLink_param_set_message(peer.sysid, peer.compid, _id_bytes(name),
                                                encode(value, kind, bytewise), kind)
    echoed: ParamValue | None = None
    with _values(peer) as queue:
        for _ in range(retries):
            peer.send(request)
            msg = await _answer(queue, name, REQUEST_TIMEOUT_S)
            if msg is None:
                continue
            echoed = ParamValue(name, decode(msg.param_value, msg.param_type, bytewise),
                                msg.param_type)
            if same_value(echoed.value, value, kind):
                return echoed
    raise ParamNotSet(peer.sysid, name, value, None if echoed is None else echoed.value)
