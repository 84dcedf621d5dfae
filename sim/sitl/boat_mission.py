"""The vehicle side of the MAVLink mission protocol for :class:`~sim.sitl.boat.SitlBoat`.

Missions (item 0 is home, AUTO starts at item 1), fences (validated as ArduPilot validates
them) and rally points. Uploads are asked for item by item with MISSION_REQUEST, or
MISSION_REQUEST_INT with ``request_style="request_int"``, re-asked each wall second and given
up after five tries; legacy MISSION_ITEMs are taken (with ArduPilot's warning, once an upload)
and stored as MISSION_ITEM_INT. Downloads, MISSION_CLEAR_ALL and MISSION_SET_CURRENT too.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .autopilot_params import ParamTable
from .boat_fence import _FENCE_COMMANDS, _FENCE_LOAD_S, _FENCE_VERTEX

_MISSION_TYPES = (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_FENCE,
                  mavlink.MAV_MISSION_TYPE_RALLY)
_MAX_ITEMS = {mavlink.MAV_MISSION_TYPE_MISSION: 700, mavlink.MAV_MISSION_TYPE_FENCE: 84,
              mavlink.MAV_MISSION_TYPE_RALLY: 20}
_TOTAL_PARAMS = {mavlink.MAV_MISSION_TYPE_MISSION: "MIS_TOTAL",
                 mavlink.MAV_MISSION_TYPE_FENCE: "FENCE_TOTAL",
                 mavlink.MAV_MISSION_TYPE_RALLY: "RALLY_TOTAL"}
_RETRY_WALL_S = 1.0  # mission protocol re-request period (wall)


@dataclass
class _Upload:
    """A mission upload in progress (vehicle side)."""

    mission_type: int
    count: int
    peer: tuple[int, int]
    items: list = field(default_factory=list)
    last_request: float = 0.0
    tries: int = 0
    legacy_warned: bool = False  # said once per upload that MISSION_ITEM_INT is wanted


class _MissionProtocol:
    """The boat's mission server: uploads, downloads and clearing of its missions, fences and
    rally points.

    It keeps the boat's ``items`` (by mission type), the upload in progress (``_upload``,
    checked each tick through ``_check_upload``), the mission index AUTO steers by and the
    MIS_TOTAL / FENCE_TOTAL / RALLY_TOTAL parameters; a new fence starts its load delay
    (``_fence_loaded_at``, read by :class:`~sim.sitl.boat_fence._FenceBehaviour`).
    """

    parameters: ParamTable
    items: dict[int, list]
    home: tuple[float, float]
    mission_index: int
    request_style: str
    _sim_now: float
    _upload: _Upload | None
    _fence_loaded_at: float
    _send: Callable[[mavlink.MAVLink_message], None]
    _send_text: Callable[[int, str], None]

    def _mission_ack(self, to: tuple[int, int], mission_type: int, result: int) -> None:
        self._send(mavlink.MAVLink_mission_ack_message(*to, result, mission_type))

    def _on_mission_count(self, msg) -> None:
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.mission_type not in _MISSION_TYPES:
            self._mission_ack(peer, msg.mission_type, mavlink.MAV_MISSION_UNSUPPORTED)
            return
        if msg.count > _MAX_ITEMS[msg.mission_type]:
            self._mission_ack(peer, msg.mission_type, mavlink.MAV_MISSION_NO_SPACE)
            return
        if msg.count == 0:
            self._store(msg.mission_type, [])
            self._mission_ack(peer, msg.mission_type, mavlink.MAV_MISSION_ACCEPTED)
            return
        self._upload = _Upload(msg.mission_type, msg.count, peer)
        self._request_next(asyncio.get_running_loop().time())

    def _request_next(self, wall: float) -> None:
        up = self._upload
        assert up is not None  # called only while an upload is in progress
        up.last_request = wall
        request = (mavlink.MAVLink_mission_request_message if self.request_style == "request"
                   else mavlink.MAVLink_mission_request_int_message)
        self._send(request(*up.peer, len(up.items), up.mission_type))

    def _check_upload(self, wall: float) -> None:
        up = self._upload
        if up is None or wall - up.last_request < _RETRY_WALL_S:
            return
        up.tries += 1
        if up.tries > 5:
            self._upload = None
            self._mission_ack(up.peer, up.mission_type, mavlink.MAV_MISSION_OPERATION_CANCELLED)
            return
        self._request_next(wall)

    def _on_mission_item(self, msg) -> None:
        up = self._upload
        if up is None or msg.mission_type != up.mission_type:
            return
        if msg.seq != len(up.items):
            self._request_next(asyncio.get_running_loop().time())  # duplicate or gap: re-ask
            return
        if msg.get_type() == "MISSION_ITEM":  # legacy float item: store as int like INT ones
            if not up.legacy_warned:
                up.legacy_warned = True
                self._send_text(mavlink.MAV_SEVERITY_WARNING,
                                "got MISSION_ITEM; GCS should send MISSION_ITEM_INT")
            msg = mavlink.MAVLink_mission_item_int_message(
                msg.target_system, msg.target_component, msg.seq, msg.frame, msg.command,
                msg.current, msg.autocontinue, msg.param1, msg.param2, msg.param3, msg.param4,
                round(msg.x * 1e7), round(msg.y * 1e7), msg.z, msg.mission_type)
        up.items.append(msg)
        up.tries = 0
        if len(up.items) < up.count:
            self._request_next(asyncio.get_running_loop().time())
            return
        self._upload = None
        result = self._validate(up.mission_type, up.items)
        if result == mavlink.MAV_MISSION_ACCEPTED:
            self._store(up.mission_type, up.items)
        self._mission_ack(up.peer, up.mission_type, result)

    def _validate(self, mission_type: int, items: list) -> int:
        if mission_type != mavlink.MAV_MISSION_TYPE_FENCE:
            return mavlink.MAV_MISSION_ACCEPTED
        run_command, run_count, run_left = None, 0, 0
        for item in items:
            if item.command not in _FENCE_COMMANDS:
                return mavlink.MAV_MISSION_UNSUPPORTED
            if item.command in _FENCE_VERTEX:
                if run_left == 0:  # first vertex of a polygon: param1 says how many follow
                    run_command, run_count = item.command, int(item.param1)
                    if run_count < 3:
                        return mavlink.MAV_MISSION_INVALID_PARAM1
                    run_left = run_count
                elif item.command != run_command or int(item.param1) != run_count:
                    return mavlink.MAV_MISSION_INVALID_PARAM1
                run_left -= 1
            elif run_left:
                return mavlink.MAV_MISSION_INVALID_PARAM1
        return mavlink.MAV_MISSION_INVALID_PARAM1 if run_left else mavlink.MAV_MISSION_ACCEPTED

    def _store(self, mission_type: int, items: list) -> None:
        self.items[mission_type] = list(items)
        self.parameters.set(_TOTAL_PARAMS[mission_type], self._item_count(mission_type))
        if mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
            self.mission_index = 1
        elif mission_type == mavlink.MAV_MISSION_TYPE_FENCE:
            # AC_PolyFence_loader indexes and loads the new fence a moment later
            self._fence_loaded_at = self._sim_now + _FENCE_LOAD_S if items else math.inf
            if items:
                self._send_text(mavlink.MAV_SEVERITY_INFO, "Fence Indexed OK")

    def _item_count(self, mission_type: int) -> int:
        count = len(self.items[mission_type])
        # ArduPilot's mission always holds home as item 0
        return max(1, count) if mission_type == mavlink.MAV_MISSION_TYPE_MISSION else count

    def _home_item(self) -> mavlink.MAVLink_mission_item_int_message:
        return mavlink.MAVLink_mission_item_int_message(
            0, 0, 0, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
            round(self.home[0] * 1e7), round(self.home[1] * 1e7), 0,
            mavlink.MAV_MISSION_TYPE_MISSION)

    def _on_request_list(self, msg) -> None:
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.mission_type not in _MISSION_TYPES:
            self._mission_ack(peer, msg.mission_type, mavlink.MAV_MISSION_UNSUPPORTED)
            return
        self._send(mavlink.MAVLink_mission_count_message(
            *peer, self._item_count(msg.mission_type), msg.mission_type))

    def _on_mission_request(self, msg) -> None:
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.mission_type not in _MISSION_TYPES or \
                not 0 <= msg.seq < self._item_count(msg.mission_type):
            self._mission_ack(peer, msg.mission_type, mavlink.MAV_MISSION_INVALID_SEQUENCE)
            return
        if msg.mission_type == mavlink.MAV_MISSION_TYPE_MISSION and msg.seq == 0:
            item = self._home_item()
        else:
            item = self.items[msg.mission_type][msg.seq]
        if msg.get_type() == "MISSION_REQUEST":  # legacy request gets a legacy float item
            self._send(mavlink.MAVLink_mission_item_message(
                *peer, item.seq, item.frame, item.command, 0, item.autocontinue, item.param1,
                item.param2, item.param3, item.param4, item.x * 1e-7, item.y * 1e-7, item.z,
                item.mission_type))
            return
        self._send(mavlink.MAVLink_mission_item_int_message(
            *peer, item.seq, item.frame, item.command, 0, item.autocontinue, item.param1,
            item.param2, item.param3, item.param4, item.x, item.y, item.z, item.mission_type))

    def _on_clear_all(self, msg) -> None:
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        types = _MISSION_TYPES if msg.mission_type == mavlink.MAV_MISSION_TYPE_ALL \
            else (msg.mission_type,)
        for mission_type in types:
            if mission_type in self.items:
                self._store(mission_type, [])
        self._mission_ack(peer, msg.mission_type, mavlink.MAV_MISSION_ACCEPTED)

    def _on_set_current(self, msg) -> None:
        self.mission_index = msg.seq
