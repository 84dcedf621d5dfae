"""The MAVLink mission protocol (client side) and the geofence items it carries.

Upload: MISSION_COUNT -> the vehicle asks for each item with MISSION_REQUEST_INT (or the legacy
MISSION_REQUEST) -> we answer MISSION_ITEM_INT -> the vehicle ends with MISSION_ACK. Download:
MISSION_REQUEST_LIST -> MISSION_COUNT -> we ask MISSION_REQUEST_INT per item -> MISSION_ITEM_INT
-> we end with MISSION_ACK. The same exchange serves missions, fences and rally points; only
``mission_type`` differs. Lost messages are re-sent on a per-step timeout.

The mission service will upload waypoint missions through :func:`upload_items` too.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .errors import MissionTransferError

LatLon = tuple[float, float]

FENCE = mavlink.MAV_MISSION_TYPE_FENCE
MISSION = mavlink.MAV_MISSION_TYPE_MISSION
RALLY = mavlink.MAV_MISSION_TYPE_RALLY

_VERTEX_IN = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
_VERTEX_OUT = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
_CIRCLE_IN = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
_CIRCLE_OUT = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
_RETURN_POINT = mavlink.MAV_CMD_NAV_FENCE_RETURN_POINT

STEP_TIMEOUT_S = 1.0
"""How long one step (an item request, the final ack) may take before we re-send."""


class MissionPeer(Protocol):
    """What the protocol needs of a vehicle: its ids, a way to send and to listen."""

    sysid: int
    compid: int

    def send(self, msg: mavlink.MAVLink_message) -> None: ...

    def listen(self, *types: str) -> contextlib.AbstractContextManager[asyncio.Queue]: ...


@dataclass(frozen=True)
class MissionItem:
    """One MISSION_ITEM_INT worth of data; ``x``/``y`` are degrees (sent as 1e7 integers)."""

    command: int
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    frame: int = mavlink.MAV_FRAME_GLOBAL
    autocontinue: int = 1

    def to_message(
        self, seq: int, target: tuple[int, int], mission_type: int
    ) -> mavlink.MAVLink_mission_item_int_message:
        """The MISSION_ITEM_INT that carries this item as number ``seq``."""
        return mavlink.MAVLink_mission_item_int_message(
            target[0], target[1], seq, self.frame, self.command, 0, self.autocontinue,
            self.param1, self.param2, self.param3, self.param4,
            round(self.x * 1e7), round(self.y * 1e7), self.z, mission_type,
        )

    @classmethod
    def from_message(cls, msg: mavlink.MAVLink_message) -> MissionItem:
        """Read MISSION_ITEM_INT (integer x/y) or legacy MISSION_ITEM (float x/y)."""
        if msg.get_type() == "MISSION_ITEM_INT":
            x, y = round(msg.x * 1e-7, 7), round(msg.y * 1e-7, 7)  # drop float noise
        else:
            x, y = msg.x, msg.y
        return cls(
            command=msg.command, x=x, y=y, z=msg.z,
            param1=msg.param1, param2=msg.param2, param3=msg.param3, param4=msg.param4,
            frame=msg.frame, autocontinue=msg.autocontinue,
        )


@dataclass
class Fence:
    """Geofence polygons and circles as (lat, lon) degrees; circles are (lat, lon, radius_m)."""

    inclusions: list[list[LatLon]] = field(default_factory=list)
    exclusions: list[list[LatLon]] = field(default_factory=list)
    inclusion_circles: list[tuple[float, float, float]] = field(default_factory=list)
    exclusion_circles: list[tuple[float, float, float]] = field(default_factory=list)
    return_point: LatLon | None = None


def fence_items(fence: Fence) -> list[MissionItem]:
    """Encode a fence as mission items (ArduPilot/PX4 fence protocol)."""
    items: list[MissionItem] = []
    for polygons, command in ((fence.inclusions, _VERTEX_IN), (fence.exclusions, _VERTEX_OUT)):
        for polygon in polygons:
            vertices = _open_ring(polygon)
            if len(vertices) < 3:
                raise ValueError("a fence polygon needs at least 3 distinct vertices")
            items += [MissionItem(command, lat, lon, param1=len(vertices)) for lat, lon in vertices]
    for circles, command in ((fence.inclusion_circles, _CIRCLE_IN),
                             (fence.exclusion_circles, _CIRCLE_OUT)):
        items += [MissionItem(command, lat, lon, param1=r) for lat, lon, r in circles]
    if fence.return_point is not None:
        items.append(MissionItem(_RETURN_POINT, *fence.return_point))
    return items


def _open_ring(polygon: Sequence[LatLon]) -> list[LatLon]:
    # A closed ring (first == last, as GeoJSON/shapely write it) would send a duplicate vertex.
    vertices = [(float(lat), float(lon)) for lat, lon in polygon]
    if len(vertices) > 1 and vertices[0] == vertices[-1]:
        vertices.pop()
    return vertices


def fence_from_items(items: Sequence[MissionItem]) -> Fence:
    """Decode fence items back into polygons (vertex runs are split by their count)."""
    fence = Fence()
    current: list[LatLon] = []
    for item in items:
        if item.command in (_VERTEX_IN, _VERTEX_OUT):
            current.append((item.x, item.y))
            if len(current) >= int(item.param1):
                target = fence.inclusions if item.command == _VERTEX_IN else fence.exclusions
                target.append(current)
                current = []
        elif item.command == _CIRCLE_IN:
            fence.inclusion_circles.append((item.x, item.y, item.param1))
        elif item.command == _CIRCLE_OUT:
            fence.exclusion_circles.append((item.x, item.y, item.param1))
        elif item.command == _RETURN_POINT:
            fence.return_point = (item.x, item.y)
    if current:
        raise MissionTransferError(f"fence polygon ends after {len(current)} vertices")
    return fence


async def _next(queue: asyncio.Queue, mission_type: int, timeout: float):
    """The next protocol message of this mission type, or None after ``timeout`` seconds."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    while (left := deadline - loop.time()) > 0:
        try:
            msg = await asyncio.wait_for(queue.get(), left)
        except TimeoutError:
            return None
        if getattr(msg, "mission_type", MISSION) == mission_type:
            return msg
    return None


@contextlib.contextmanager
def _budget(timeout: float, what: str) -> Iterator[None]:
    # One overall bound on the transfer, on top of the per-step re-sends.
    try:
        yield
    except TimeoutError:
        raise MissionTransferError(f"{what} did not finish within {timeout:.1f} s") from None


async def upload_items(
    peer: MissionPeer, items: Sequence[MissionItem], mission_type: int = MISSION,
    timeout: float = 15.0, retries: int = 5,
) -> None:
    """Upload ``items`` (empty clears); raise MissionTransferError on refusal or silence."""
    with _budget(timeout, "upload"):
        async with asyncio.timeout(timeout):
            await _upload(peer, items, mission_type, retries)


async def _upload(
    peer: MissionPeer, items: Sequence[MissionItem], mission_type: int, retries: int
) -> None:
    target = (peer.sysid, peer.compid)
    with peer.listen("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK") as queue:
        last = mavlink.MAVLink_mission_count_message(*target, len(items), mission_type)
        peer.send(last)
        misses = 0
        while True:
            msg = await _next(queue, mission_type, STEP_TIMEOUT_S)
            if msg is None:
                misses += 1
                if misses > retries:
                    raise MissionTransferError("upload: the vehicle stopped answering")
                peer.send(last)
                continue
            misses = 0
            if msg.get_type() == "MISSION_ACK":
                if msg.type == mavlink.MAV_MISSION_INVALID_SEQUENCE:
                    # ArduPilot's complaint about a duplicate item (it re-requested one we
                    # had answered, both answers arrived); its transfer goes on
                    continue
                if msg.type != mavlink.MAV_MISSION_ACCEPTED:
                    raise MissionTransferError("upload refused", msg.type)
                return
            if msg.seq >= len(items):
                raise MissionTransferError(f"upload: vehicle asked for item {msg.seq} of "
                                           f"{len(items)}")
            last = items[msg.seq].to_message(msg.seq, target, mission_type)
            peer.send(last)


async def download_items(
    peer: MissionPeer, mission_type: int = MISSION, timeout: float = 15.0, retries: int = 5,
) -> list[MissionItem]:
    """Download the vehicle's items of one mission type."""
    with _budget(timeout, "download"):
        async with asyncio.timeout(timeout):
            return await _download(peer, mission_type, retries)


async def _ask(peer: MissionPeer, queue: asyncio.Queue, request, accept, mission_type: int,
               retries: int):
    """Send ``request`` until a message passing ``accept`` arrives; MISSION_ACK means failure."""
    for _ in range(retries + 1):
        peer.send(request)
        while (msg := await _next(queue, mission_type, STEP_TIMEOUT_S)) is not None:
            if msg.get_type() == "MISSION_ACK":
                raise MissionTransferError("download refused", msg.type)
            if accept(msg):
                return msg
    raise MissionTransferError("download: the vehicle stopped answering")


async def _download(peer: MissionPeer, mission_type: int, retries: int) -> list[MissionItem]:
    target = (peer.sysid, peer.compid)
    with peer.listen("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_ACK") as queue:
        count_msg = await _ask(
            peer, queue, mavlink.MAVLink_mission_request_list_message(*target, mission_type),
            lambda m: m.get_type() == "MISSION_COUNT", mission_type, retries,
        )
        items = []
        for seq in range(count_msg.count):
            request = mavlink.MAVLink_mission_request_int_message(*target, seq, mission_type)
            msg = await _ask(
                peer, queue, request,
                lambda m, seq=seq: m.get_type().startswith("MISSION_ITEM") and m.seq == seq,
                mission_type, retries,
            )
            items.append(MissionItem.from_message(msg))
        peer.send(mavlink.MAVLink_mission_ack_message(
            *target, mavlink.MAV_MISSION_ACCEPTED, mission_type))
        return items


async def clear_items(peer: MissionPeer, mission_type: int = MISSION, timeout: float = 5.0) -> None:
    """Clear one mission type with MISSION_CLEAR_ALL, waiting for its MISSION_ACK."""
    target = (peer.sysid, peer.compid)
    with _budget(timeout, "clear"):
        async with asyncio.timeout(timeout):
            with peer.listen("MISSION_ACK") as queue:
                clear = mavlink.MAVLink_mission_clear_all_message(*target, mission_type)
                while True:
                    peer.send(clear)
                    msg = await _next(queue, mission_type, STEP_TIMEOUT_S)
                    if msg is None:
                        continue
                    if msg.type != mavlink.MAV_MISSION_ACCEPTED:
                        raise MissionTransferError("clear refused", msg.type)
                    return
