"""A simple motorboat in WGS84: turn-rate and acceleration limited, heading to one target.

Enough of an ArduPilot Rover boat for a ground station to see the difference between "going",
"arrived", "holding" and "gliding": powered, it turns toward its target at a limited rate,
cruises, slows down to stop on it (reached once inside the acceptance radius) and holds there;
unpowered (HOLD, disarmed) it only glides on against quadratic water drag, as ArduPilot's SITL
motorboat does (from 3 m/s: ~6.5 m in 5 s, ~11.5 m in 20 s, ~14 m in 40 s, ~0.1 m/s by then).
A ``speed_cap`` lets the autopilot slow the boat down (fence avoidance). Positions are degrees;
motion is integrated on a local flat-earth tangent plane, which is exact enough over a harbour.

No I/O here; :mod:`sim.sitl.boat` wraps it in MAVLink.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from bridge.geo import EARTH_RADIUS_M, moved, offset_m

_MAX_SUBSTEP_S = 0.1  # long steps (high speed-up) are split so turning stays smooth
_GLIDE_STOP_M_S = 0.01  # below this a gliding boat is at rest

SpeedCap = Callable[[float, float, float], float]
"""(lat, lon, heading_deg) -> the highest speed the autopilot allows there, m/s."""


@dataclass(frozen=True)
class BoatParams:
    """Performance of the simulated boat (speed and acceptance radius are only where it
    starts: the autopilot changes them, e.g. from WP_SPEED and WP_RADIUS)."""

    cruise_speed_m_s: float = 2.0
    turn_rate_deg_s: float = 45.0
    accel_m_s2: float = 1.0  # ArduPilot's ATC_ACCEL_MAX; SITL's motorboat reaches it
    acceptance_radius_m: float = 2.0
    glide_drag_per_m: float = 0.23  # unpowered: dv/dt = -k v^2 (fitted to SITL's motorboat)


def point_in_polygon(lat: float, lon: float, polygon: Sequence[tuple[float, float]]) -> bool:
    """Even-odd ray casting on (lat, lon) vertices; fine for fences a few km across."""
    inside = False
    n = len(polygon)
    for i in range(n):
        (y1, x1), (y2, x2) = polygon[i], polygon[(i + 1) % n]
        if (y1 > lat) != (y2 > lat):
            x_cross = x1 + (lat - y1) * (x2 - x1) / (y2 - y1)
            if lon < x_cross:
                inside = not inside
    return inside


def ray_to_circle_m(north: float, east: float, heading_deg: float, radius_m: float) -> float:
    """Metres along ``heading_deg`` from (north, east) to where the ray leaves the circle of
    ``radius_m`` around (0, 0); 0 when already outside it."""
    h = math.radians(heading_deg)
    un, ue = math.cos(h), math.sin(h)
    b = north * un + east * ue
    c = north * north + east * east - radius_m * radius_m
    if c >= 0:
        return 0.0
    return -b + math.sqrt(b * b - c)


def ray_to_polygon_m(lat: float, lon: float, heading_deg: float,
                     polygon: Sequence[tuple[float, float]]) -> float:
    """Metres along ``heading_deg`` from (lat, lon) to the first edge of ``polygon`` it
    crosses (inf when it crosses none)."""
    return PolygonEdges([polygon]).ray_m(lat, lon, heading_deg)


Edge = tuple[float, float, float, float]
"""(lat1, lon1, lat2, lon2) of one polygon edge."""


class PolygonEdges:
    """The edges of several polygons, asked where a ray first crosses one of them.

    Fence avoidance asks at every physics substep (40 per boat per tick at a 200x speed-up,
    dozens of edges in a port): :meth:`near` keeps, once per tick, only the edges the boat
    can come within a given distance of, and the substeps ask those."""

    def __init__(self, polygons: Sequence[Sequence[tuple[float, float]]] = (),
                 edges: Sequence[Edge] | None = None) -> None:
        if edges is None:
            edges = [(*a, *b) for polygon in polygons
                     for a, b in zip(polygon, [*polygon[1:], *polygon[:1]], strict=True)]
        self.edges: tuple[Edge, ...] = tuple(edges)

    def near(self, lat: float, lon: float, reach_m: float) -> PolygonEdges:
        """The edges whose bounding box, widened by ``reach_m``, holds (lat, lon): every
        edge within ``reach_m`` of it is kept (the others are farther)."""
        dlat = math.degrees(reach_m / EARTH_RADIUS_M)
        dlon = dlat / max(math.cos(math.radians(lat)), 1e-9)
        return PolygonEdges(edges=[e for e in self.edges
                                   if min(e[0], e[2]) - dlat <= lat <= max(e[0], e[2]) + dlat
                                   and min(e[1], e[3]) - dlon <= lon <= max(e[1], e[3]) + dlon])

    def ray_m(self, lat: float, lon: float, heading_deg: float) -> float:
        """Metres along ``heading_deg`` from (lat, lon) to the first edge crossed (inf: none)."""
        h = math.radians(heading_deg)
        un, ue = math.cos(h), math.sin(h)
        nearest = math.inf
        for lat1, lon1, lat2, lon2 in self.edges:
            n1, e1 = offset_m(lat, lon, lat1, lon1)
            n2, e2 = offset_m(lat, lon, lat2, lon2)
            dn, de = n2 - n1, e2 - e1
            denominator = un * de - ue * dn
            if abs(denominator) < 1e-12:
                continue  # parallel to the edge
            t = (n1 * de - e1 * dn) / denominator  # along the ray
            s = (n1 * ue - e1 * un) / denominator  # along the edge, 0..1 inside it
            if t >= 0 and 0 <= s <= 1:
                nearest = min(nearest, t)
        return nearest


class BoatModel:
    """Kinematic boat: ``set_target`` then ``step(dt)``; it stops and holds when it arrives."""

    def __init__(self, lat: float, lon: float, heading_deg: float = 0.0,
                 params: BoatParams | None = None) -> None:
        self.params = params or BoatParams()
        self.lat = lat
        self.lon = lon
        self.heading_deg = heading_deg % 360.0
        self.speed_m_s = 0.0
        self.cruise_speed_m_s = self.params.cruise_speed_m_s
        self.acceptance_radius_m = self.params.acceptance_radius_m
        self.target: tuple[float, float] | None = None
        self.odometer_m = 0.0

    def set_target(self, lat: float, lon: float) -> None:
        """Head for (lat, lon)."""
        self.target = (lat, lon)

    def stop(self) -> None:
        """Drop the target: slow down and hold where the boat comes to rest."""
        self.target = None

    def distance_to(self, lat: float, lon: float) -> float:
        """Metres from the boat to (lat, lon)."""
        north, east = offset_m(self.lat, self.lon, lat, lon)
        return math.hypot(north, east)

    @property
    def velocity_ne(self) -> tuple[float, float]:
        """(north, east) velocity in m/s."""
        h = math.radians(self.heading_deg)
        return self.speed_m_s * math.cos(h), self.speed_m_s * math.sin(h)

    def step(self, dt: float, powered: bool = True, speed_cap: SpeedCap | None = None) -> bool:
        """Advance ``dt`` seconds; return True on the step the target is reached.

        ``powered=False`` (HOLD, disarmed) only lets the boat glide on against the drag.
        ``speed_cap`` bounds the powered speed where the autopilot wants it slower.
        """
        reached = False
        while dt > 1e-9:
            h = min(dt, _MAX_SUBSTEP_S)
            reached |= self._substep(h, powered, speed_cap)
            dt -= h
        return reached

    def _substep(self, dt: float, powered: bool, speed_cap: SpeedCap | None) -> bool:
        reached = False
        want_speed = 0.0
        if not powered:
            self._glide(dt)
        else:
            if self.target is not None:
                distance = self.distance_to(*self.target)
                if distance <= self.acceptance_radius_m:
                    self.target = None
                    reached = True
                else:
                    want_speed = self._steer(dt, distance)
            if speed_cap is not None:
                want_speed = min(want_speed, speed_cap(self.lat, self.lon, self.heading_deg))
            self._accelerate(dt, want_speed)
        north, east = self.velocity_ne
        self.lat, self.lon = moved(self.lat, self.lon, north * dt, east * dt)
        self.odometer_m += self.speed_m_s * dt
        return reached

    def _steer(self, dt: float, distance: float) -> float:
        assert self.target is not None  # only called while heading to a target
        north, east = offset_m(self.lat, self.lon, *self.target)
        bearing = math.degrees(math.atan2(east, north)) % 360.0
        error = (bearing - self.heading_deg + 180.0) % 360.0 - 180.0
        turn = max(-self.params.turn_rate_deg_s * dt, min(self.params.turn_rate_deg_s * dt, error))
        self.heading_deg = (self.heading_deg + turn) % 360.0
        # Slow for sharp turns and for the final approach, aiming to stop on the target: once
        # inside the radius the boat brakes and comes to rest about there (as a Rover boat
        # does, holding its destination).
        alignment = max(0.0, math.cos(math.radians(error)))
        stopping = math.sqrt(2 * self.params.accel_m_s2 * distance)
        return min(self.cruise_speed_m_s * max(alignment, 0.2), stopping)

    def _accelerate(self, dt: float, want: float) -> None:
        dv = self.params.accel_m_s2 * dt
        self.speed_m_s = max(0.0, min(self.speed_m_s + dv, max(want, self.speed_m_s - dv)))

    def _glide(self, dt: float) -> None:
        v = self.speed_m_s
        v = v / (1.0 + self.params.glide_drag_per_m * v * dt)  # exact for dv/dt = -k v^2
        self.speed_m_s = v if v >= _GLIDE_STOP_M_S else 0.0
