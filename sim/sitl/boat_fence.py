"""The fence of :class:`~sim.sitl.boat.SitlBoat`, as ArduPilot's AC_Fence and Rover keep it.

FENCE_TYPE's circle of FENCE_RADIUS around home and the uploaded polygons and circles (which
count a moment after their upload), DO_FENCE_ENABLE and FENCE_ENABLE, breaches and the
FENCE_ACTION a new one takes, and AC_Avoid slowing the boat to stop FENCE_MARGIN short of the
fence. What a ground station sees of it (SYS_STATUS's geofence bits, FENCE_STATUS) is made in
:mod:`sim.sitl.boat_telemetry`; the fence items come by :mod:`sim.sitl.boat_mission`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .autopilot_params import ParamTable
from .boat_model import (
    BoatModel,
    PolygonEdges,
    SpeedCap,
    offset_m,
    point_in_polygon,
    ray_to_circle_m,
)
from .boat_modes import _AUTOPILOT_MODES

_FENCE_VERTEX = (mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                 mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION)
_FENCE_CIRCLES = (mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
                  mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION)
_FENCE_COMMANDS = set(_FENCE_VERTEX) | set(_FENCE_CIRCLES) | {
    mavlink.MAV_CMD_NAV_FENCE_RETURN_POINT}

# Figures of ArduPilot Rover 4.7 SITL's fence (motorboat), measured with the parity probe.
_FENCE_LOAD_S = 0.3  # an uploaded polygon fence counts (AC_Fence::present) this much later
_FENCE_GIVE_UP_M = 100.0  # further outside than this a breach means HOLD (Rover fence.cpp)
_FENCE_RECOVERY_S = 10.0  # breaches ignored after a mode change during a breach
_FENCE_BACKUP_M = 20.0  # a circle breach re-triggers this much further out
_AVOID_GAIN_PER_S = 0.2  # avoidance: speed <= gain * distance to the fence less its margin
_ALL_FENCES = 0x0F
FENCE_ALT_MAX, FENCE_CIRCLE, FENCE_POLYGON, FENCE_ALT_MIN = 1, 2, 4, 8
_FENCE_NAMES = ((FENCE_ALT_MAX, "Max Alt"), (FENCE_CIRCLE, "Circle"), (FENCE_POLYGON, "Polygon"),
                (FENCE_ALT_MIN, "Min Alt"))


def fence_names(fences: int) -> str:
    """AC_Fence's words for a FENCE_TYPE bitmask: "Circle fence", "Circle and Polygon fences"."""
    names = [name for bit, name in _FENCE_NAMES if fences & bit]
    if not names:
        return ""
    text = names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]
    return f"{text} fence{'s' if len(names) > 1 else ''}"


class _FenceBehaviour:
    """The boat's fence (AC_Fence) and fence avoidance (AC_Avoid), and Rover's breach action.

    Its state is the boat's ``_fence_*`` attributes (set up by ``SitlBoat.__init__``); it reads
    the parameters, the motion model, home, the uploaded fence items and whether the boat has a
    fix, is armed and in which mode; a breach sends FENCE_STATUS and changes mode or disarms
    through :class:`~sim.sitl.boat_commands._Commands`.
    """

    parameters: ParamTable
    model: BoatModel
    items: dict[int, list]
    home: tuple[float, float]
    gps_fix: bool
    armed: bool
    mode: str
    _sim_now: float
    _fence_enabled: int  # AC_Fence::_enabled_fences
    _fence_breaches: int
    _fence_breach_count: int
    _fence_breach_ms: int
    _fence_loaded_at: float
    _fence_recovery_until: float
    _circle_backup_m: float
    _avoid_limiting: bool
    _fence_geometry: tuple[list, tuple[list, list], PolygonEdges] | None  # (of which items, ...)
    _edges_near: PolygonEdges  # the fence edges this tick's substeps ask (see avoidance_cap)
    _send: Callable[[mavlink.MAVLink_message], None]
    _fence_status: Callable[[], mavlink.MAVLink_message | None]
    _mode_allowed: Callable[[str], bool]
    _change_mode: Callable[[str], None]
    _disarm: Callable[[], None]
    if TYPE_CHECKING:
        @property
        def position(self) -> tuple[float, float]: ...

    @property
    def fence_enabled(self) -> bool:
        """Whether some fence is enforced now (enabled and present, as AC_Fence reports it)."""
        return bool(self._fence_effective())

    @property
    def fence_breaches(self) -> int:
        """The FENCE_TYPE bits breached now."""
        return self._fence_breaches

    @property
    def fence_polygons(self) -> tuple[list[list[tuple[float, float]]], list[list[tuple]]]:
        """(inclusion, exclusion) polygons from the uploaded fence items."""
        return self._fence_shapes()[0]

    def _fence_shapes(self) -> tuple[tuple[list, list], PolygonEdges]:
        """The polygons and all their edges, read again only after a new fence upload (an
        upload stores a new list of items)."""
        items = self.items[mavlink.MAV_MISSION_TYPE_FENCE]
        if self._fence_geometry is None or self._fence_geometry[0] is not items:
            polygons = self._polygons_of_items()
            self._fence_geometry = (items, polygons, PolygonEdges(polygons[0] + polygons[1]))
        return self._fence_geometry[1], self._fence_geometry[2]

    def _polygons_of_items(self) -> tuple[list[list[tuple[float, float]]], list[list[tuple]]]:
        inclusions: list[list[tuple[float, float]]] = []
        exclusions: list[list[tuple[float, float]]] = []
        run: list[tuple[float, float]] = []
        for item in self.items[mavlink.MAV_MISSION_TYPE_FENCE]:
            if item.command in _FENCE_VERTEX:
                run.append((item.x * 1e-7, item.y * 1e-7))
                if len(run) >= int(item.param1):
                    (inclusions if item.command == _FENCE_VERTEX[0] else exclusions).append(run)
                    run = []
        return inclusions, exclusions

    @property
    def fence_circles(self) -> tuple[list[tuple[float, float, float]], list[tuple]]:
        """(inclusion, exclusion) circles from the uploaded fence items: (lat, lon, radius)."""
        circles: tuple[list, list] = ([], [])
        for item in self.items[mavlink.MAV_MISSION_TYPE_FENCE]:
            if item.command in _FENCE_CIRCLES:
                circles[item.command == _FENCE_CIRCLES[1]].append(
                    (item.x * 1e-7, item.y * 1e-7, float(item.param1)))
        return circles

    def _fence_mask_from_param(self) -> int:
        # FENCE_ENABLE 1 enables every configured fence but the floor (AC_Fence::update)
        if self.parameters["FENCE_ENABLE"] >= 1:
            return int(self.parameters["FENCE_TYPE"]) & ~FENCE_ALT_MIN
        return 0

    def _fence_present(self) -> int:
        """AC_Fence::present: configured types that exist (polygons once uploaded, loaded)."""
        mask = FENCE_CIRCLE | FENCE_ALT_MIN | FENCE_ALT_MAX
        if self.items[mavlink.MAV_MISSION_TYPE_FENCE] and self._sim_now >= self._fence_loaded_at:
            mask |= FENCE_POLYGON
        return int(self.parameters["FENCE_TYPE"]) & mask

    def _fence_effective(self) -> int:
        return self._fence_enabled & self._fence_present()

    def _fence_enable(self, action: int, types: float) -> int:
        fences = int(types) or _ALL_FENCES
        configured = int(self.parameters["FENCE_TYPE"]) & fences
        if action == 0:
            self._fence_enabled &= ~configured
            self._fence_breaches &= ~configured
            return mavlink.MAV_RESULT_ACCEPTED
        if action == 1:
            if not self._fence_present() & fences:
                return mavlink.MAV_RESULT_FAILED  # e.g. polygons only, just uploaded
            self._fence_enabled |= configured
            return mavlink.MAV_RESULT_ACCEPTED
        if action == 2:  # disable the floor only: we have no altitude fences to speak of
            self._fence_enabled &= ~FENCE_ALT_MIN
            return mavlink.MAV_RESULT_ACCEPTED
        return mavlink.MAV_RESULT_FAILED

    def _check_fence(self, sim_now: float) -> None:
        """AC_Fence::check and Rover's fence_check: record breaches, act on new ones."""
        fences = self._fence_effective()
        self._fence_breaches &= fences  # a fence no longer enforced is no longer breached
        if not fences or not self.gps_fix:
            return
        breached, distance = self._fence_breached(fences)
        new = breached & ~self._fence_breaches
        if self._fence_breaches & FENCE_CIRCLE and breached & FENCE_CIRCLE and \
                self.model.distance_to(*self.home) >= self._circle_backup_m:
            new |= FENCE_CIRCLE  # the backup fence further out
        if new & FENCE_CIRCLE:
            self._circle_backup_m = self.model.distance_to(*self.home) + _FENCE_BACKUP_M
        if new and not self._fence_breaches:
            self._fence_breach_ms = int(sim_now * 1000)
        self._fence_breach_count += new.bit_count()
        self._fence_breaches = breached
        if new and sim_now >= self._fence_recovery_until:
            self._send(self._fence_status())
            if self.armed:
                self._fence_action(distance)

    def _fence_breached(self, fences: int) -> tuple[int, float]:
        """(breached types, metres outside the furthest breached one)."""
        breached, outside = 0, -math.inf
        if fences & FENCE_CIRCLE:
            beyond = self.model.distance_to(*self.home) - self.parameters["FENCE_RADIUS"]
            if beyond >= 0:
                breached, outside = breached | FENCE_CIRCLE, max(outside, beyond)
        if fences & FENCE_POLYGON:
            polygon_beyond = self._polygon_breach_m()  # None: inside (own name: beyond is a float)
            if polygon_beyond is not None:
                breached, outside = breached | FENCE_POLYGON, max(outside, polygon_beyond)
        return breached, outside

    def _polygon_breach_m(self) -> float | None:
        """Metres outside the uploaded polygons and circles (None: inside them)."""
        lat, lon = self.position
        inclusions, exclusions = self.fence_polygons
        circles_in, circles_out = self.fence_circles
        inside = ([point_in_polygon(lat, lon, p) for p in inclusions]
                  + [self.model.distance_to(c[0], c[1]) <= c[2] for c in circles_in])
        if inside and not any(inside):
            return min([self._metres_to_edge(p) for p in inclusions]
                       + [self.model.distance_to(c[0], c[1]) - c[2] for c in circles_in])
        if any(point_in_polygon(lat, lon, p) for p in exclusions) or \
                any(self.model.distance_to(c[0], c[1]) < c[2] for c in circles_out):
            return 0.0
        return None

    def _metres_to_edge(self, polygon: list[tuple[float, float]]) -> float:
        points = [offset_m(*self.position, *vertex) for vertex in polygon]
        nearest = math.inf
        for (n1, e1), (n2, e2) in zip(points, points[1:] + points[:1], strict=True):
            dn, de = n2 - n1, e2 - e1
            t = max(0.0, min(1.0, -(n1 * dn + e1 * de) / max(dn * dn + de * de, 1e-12)))
            nearest = min(nearest, math.hypot(n1 + t * dn, e1 + t * de))
        return nearest

    def _fence_action(self, outside_m: float) -> None:
        """Rover's fence_check: FENCE_ACTION, or HOLD when far outside."""
        action = int(self.parameters["FENCE_ACTION"])
        if action == 0:
            return
        if outside_m > _FENCE_GIVE_UP_M:
            self._fence_mode("HOLD")
            return
        if action == 5:
            self._disarm()
            return
        choices = {1: ("RTL", "HOLD"), 2: ("HOLD",), 3: ("SMART_RTL", "RTL", "HOLD"),
                   4: ("SMART_RTL", "HOLD"), 6: ("LOITER", "HOLD")}
        for name in choices.get(action, ("HOLD",)):
            if self._fence_mode(name):
                return

    def _fence_mode(self, name: str) -> bool:
        if not self._mode_allowed(name):
            return False
        self._change_mode(name)
        return True

    def _avoidance_on(self) -> bool | int:
        # truthy when on; the AVOID_ENABLE bit test can give a falsy 0 rather than False
        return (int(self.parameters["AVOID_ENABLE"]) & 1 and self.mode in _AUTOPILOT_MODES
                and self.gps_fix and bool(self._fence_effective() & (FENCE_CIRCLE | FENCE_POLYGON)))

    def avoidance_cap_for(self, dt: float) -> SpeedCap:
        """The avoidance cap for the next ``dt`` seconds. Its substeps ask only the polygon
        edges the boat can come within reach of in that time: from farther ones the cap
        would be above the cruise speed (gain x room > cruise), so they cannot slow it."""
        speed = max(self.model.speed_m_s, self.model.cruise_speed_m_s)
        reach = (self.model.cruise_speed_m_s / _AVOID_GAIN_PER_S + abs(self.parameters["FENCE_MARGIN"])
                 + speed * dt + 1.0)
        self._edges_near = self._fence_shapes()[1].near(*self.position, reach)
        return self._avoidance_cap

    def _avoidance_cap(self, lat: float, lon: float, heading_deg: float) -> float:
        """AC_Avoid for the fence, as SITL shows it: the speed falls with the distance left to
        the fence less FENCE_MARGIN, so the boat stops that margin short of it."""
        margin = self.parameters["FENCE_MARGIN"]
        fences = self._fence_effective()
        room = math.inf
        if fences & FENCE_CIRCLE:
            north, east = offset_m(*self.home, lat, lon)
            radius = self.parameters["FENCE_RADIUS"] - margin
            if math.hypot(north, east) < radius:
                room = min(room, ray_to_circle_m(north, east, heading_deg, radius))
            elif self._fence_breaches & FENCE_CIRCLE == 0 and \
                    north * math.cos(math.radians(heading_deg)) + \
                    east * math.sin(math.radians(heading_deg)) > 0:
                room = 0.0  # inside the margin, heading out
        if fences & FENCE_POLYGON and not self._fence_breaches & FENCE_POLYGON:
            room = min(room, self._polygon_room(lat, lon, heading_deg) - margin)
        if room == math.inf:
            return math.inf
        cap = _AVOID_GAIN_PER_S * max(0.0, room)
        if cap < self.model.cruise_speed_m_s:
            self._avoid_limiting = True
        return cap

    def _polygon_room(self, lat: float, lon: float, heading_deg: float) -> float:
        return self._edges_near.ray_m(lat, lon, heading_deg)
