"""Small-distance geodesy on WGS84 points: the one earth radius and tangent plane the bridge
and the simulated autopilots use (a harbour is a few km across, where a sphere and a local
flat plane are exact to well under a metre). Grid cells are placed on the earth by the site's
UTM projection instead (:class:`planner.site.SiteGrid`)."""

from __future__ import annotations

import math

EARTH_RADIUS_M = 6_371_008.8
"""The mean earth radius (IUGG), metres."""


def distance_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    """Great-circle (haversine) distance in metres between two WGS84 points."""
    p1, p2 = math.radians(lat1), math.radians(lat2)
    dp, dl = p2 - p1, math.radians(lon2 - lon1)
    h = math.sin(dp / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2 * EARTH_RADIUS_M * math.asin(min(1.0, math.sqrt(h)))


def offset_m(lat: float, lon: float, to_lat: float, to_lon: float) -> tuple[float, float]:
    """(north, east) metres from (lat, lon) to (to_lat, to_lon) on the local tangent plane."""
    north = math.radians(to_lat - lat) * EARTH_RADIUS_M
    east = math.radians(to_lon - lon) * EARTH_RADIUS_M * math.cos(math.radians(lat))
    return north, east


def moved(lat: float, lon: float, north_m: float, east_m: float) -> tuple[float, float]:
    """The point ``north_m``/``east_m`` metres away from (lat, lon) on the tangent plane."""
    dlat = math.degrees(north_m / EARTH_RADIUS_M)
    dlon = math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(lat))))
    return lat + dlat, lon + dlon
