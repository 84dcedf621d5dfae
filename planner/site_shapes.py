"""The water area's geometry sources: an inline polygon, a GeoJSON file or a QGroundControl
``.plan``, read into lon/lat shapes with every problem reported against the site file."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from pyproj import Geod
from shapely.geometry import Polygon, shape
from shapely.geometry.base import BaseGeometry
from shapely.ops import unary_union

from .site_problems import Loc, ProblemReport
from .site_schema import (
    AreaConfig,
)

_GEOD = Geod(ellps="WGS84")


@dataclass
class _Shapes:
    """The area and its holes in lon/lat, each hole with the field it came from."""

    area: BaseGeometry | None = None
    holes: list[tuple[Loc, str, BaseGeometry]] = field(default_factory=list)


def ring_polygon(ring: list[list[float]]) -> Polygon:
    return Polygon([(lon, lat) for lon, lat in ring])


def check_valid(geom: BaseGeometry, loc: Loc, what: str, report: ProblemReport) -> bool:
    if geom.is_valid and not geom.is_empty and geom.area > 0:
        return True
    reason = shapely.is_valid_reason(geom) if not geom.is_valid else "it has no area"
    report.add(loc, f"{what} is not a valid polygon ({reason}); expected a simple, "
                    "non-self-intersecting ring of [lon, lat] points")
    return False


def load_shapes(area: AreaConfig, base_dir: Path, report: ProblemReport) -> _Shapes:
    if area.polygon is not None:
        shapes = _Shapes(area=ring_polygon(area.polygon))
        if not check_valid(shapes.area, ("area", "polygon"), "the area", report):
            shapes.area = None
    elif area.geojson is not None:
        shapes = _load_geojson(base_dir / area.geojson, ("area", "geojson"), report)
    else:
        assert area.qgc_plan is not None  # AreaConfig validates that exactly one source is given
        shapes = _load_plan(base_dir / area.qgc_plan, ("area", "qgc_plan"), report)
    for i, ring in enumerate(area.holes):
        shapes.holes.append((("area", "holes", i), f"hole {i}", ring_polygon(ring)))
    return shapes


def _read_json(file: Path, loc: Loc, report: ProblemReport) -> Any:
    try:
        return json.loads(file.read_text())
    except FileNotFoundError:
        report.add(loc, f"file {file} does not exist (paths are relative to the YAML file)")
    except (OSError, ValueError) as exc:
        report.add(loc, f"cannot read {file} as JSON: {exc}")
    return None


def _load_geojson(file: Path, loc: Loc, report: ProblemReport) -> _Shapes:
    """Polygon/MultiPolygon geometry, Feature or FeatureCollection; interiors are holes."""
    obj = _read_json(file, loc, report)
    if obj is None:
        return _Shapes()
    if not isinstance(obj, dict) or "type" not in obj:
        report.add(loc, f"{file.name}: expected a GeoJSON object with a 'type'")
        return _Shapes()
    crs = obj.get("crs")  # legacy (pre-RFC 7946) member; absent means WGS84 lon/lat
    crs = (crs.get("properties") or {}).get("name", "CRS84") if isinstance(crs, dict) else "CRS84"
    if not any(tag in str(crs) for tag in ("CRS84", "4326")):
        report.add(loc, f"{file.name}: crs {crs!r}; expected WGS84 lon/lat (RFC 7946 GeoJSON)")
        return _Shapes()
    if obj["type"] == "FeatureCollection":
        features = found if isinstance(found := obj.get("features"), list) else []
        geoms = [f.get("geometry") if isinstance(f, dict) else None for f in features]
    elif obj["type"] == "Feature":
        geoms = [obj.get("geometry")]
    else:
        geoms = [obj]
    parts = [_geojson_part(g, i, file, loc, report) for i, g in enumerate(geoms)]
    if not geoms:
        report.add(loc, f"{file.name}: no features; expected Polygon or MultiPolygon features")
    if not geoms or any(p is None for p in parts):
        return _Shapes()
    return _Shapes(area=unary_union(parts))


def _geojson_part(g: Any, i: int, file: Path, loc: Loc, report: ProblemReport) -> BaseGeometry | None:
    kind = g.get("type") if isinstance(g, dict) else None
    if kind not in ("Polygon", "MultiPolygon"):
        report.add(loc, f"{file.name}: feature {i} is {kind or 'empty'}; "
                        "expected a Polygon or MultiPolygon")
        return None
    try:
        geom = shape(g)
    except (ValueError, TypeError, AttributeError, IndexError) as exc:
        report.add(loc, f"{file.name}: feature {i} has malformed coordinates ({exc})")
        return None
    if geom.is_empty:
        report.add(loc, f"{file.name}: feature {i} has no coordinates; expected a polygon ring")
        return None
    minx, miny, maxx, maxy = geom.bounds
    if not (-180 <= minx <= maxx <= 180 and -90 <= miny <= maxy <= 90):
        report.add(loc, f"{file.name}: feature {i} coordinates are outside lon -180..180 / "
                        "lat -90..90; expected WGS84 [lon, lat]")
        return None
    return geom if check_valid(geom, loc, f"{file.name}: feature {i}", report) else None


def _load_plan(file: Path, loc: Loc, report: ProblemReport) -> _Shapes:
    """QGroundControl ``.plan``: inclusion fences are the area, exclusion fences the holes.

    The plan format stores points as ``[lat, lon]`` (latitude first, unlike GeoJSON); circles
    are ``{"center": [lat, lon], "radius": metres}``. geoFence version 2 has ``polygons`` and
    ``circles`` lists with an ``inclusion`` flag; version 1 had one inclusion ``polygon``.
    """
    obj = _read_json(file, loc, report)
    if obj is None:
        return _Shapes()
    fence = obj.get("geoFence") if isinstance(obj, dict) else None
    if not isinstance(obj, dict) or obj.get("fileType") != "Plan" or not isinstance(fence, dict):
        report.add(loc, f"{file.name}: expected a QGroundControl plan (fileType 'Plan') "
                        "with a geoFence section")
        return _Shapes()
    items: list[tuple[str, bool, BaseGeometry | None]] = []
    if "polygon" in fence:  # geoFence version 1
        items.append(("geoFence.polygon", True, _plan_polygon(fence["polygon"])))
    for i, item in enumerate(fence.get("polygons", [])):
        items.append(_plan_item(item, f"geoFence.polygons[{i}]", "polygon"))
    for i, item in enumerate(fence.get("circles", [])):
        items.append(_plan_item(item, f"geoFence.circles[{i}]", "circle"))
    return _plan_shapes(items, file, loc, report)


def _plan_item(item: Any, where: str, kind: str) -> tuple[str, bool, BaseGeometry | None]:
    if not isinstance(item, dict):
        return where, True, None
    inclusion = bool(item.get("inclusion", True))
    build = _plan_polygon if kind == "polygon" else _plan_circle
    return where, inclusion, build(item.get(kind))


def _plan_shapes(items: list, file: Path, loc: Loc, report: ProblemReport) -> _Shapes:
    shapes, areas, mark = _Shapes(), [], report.mark()
    for where, inclusion, geom in items:
        what = f"{file.name}: {where}"
        if geom is None:
            report.add(loc, f"{what} is malformed; expected [[lat, lon], ...] points "
                            "(or a circle with center [lat, lon] and radius in metres)")
        elif check_valid(geom, loc, what, report):
            if inclusion:
                areas.append(geom)
            else:
                shapes.holes.append((loc, f"{what} (exclusion)", geom))
    if not areas and not report.added_since(mark):
        report.add(loc, f"{file.name}: the geofence has no inclusion polygon or circle; "
                        "expected at least one (inclusion: true) to define the water area")
    shapes.area = unary_union(areas) if areas and not report.added_since(mark) else None
    return shapes


def _plan_polygon(points: Any) -> Polygon | None:
    try:
        pts = [(float(lon), float(lat)) for lat, lon in points]
    except (TypeError, ValueError):
        return None
    ok = len(pts) >= 3 and all(-180 <= x <= 180 and -90 <= y <= 90 for x, y in pts)
    return Polygon(pts) if ok else None


def _plan_circle(circle: Any, n: int = 64) -> Polygon | None:
    try:
        lat, lon = (float(v) for v in circle["center"])
        radius = float(circle["radius"])
    except (TypeError, ValueError, KeyError):
        return None
    if not (radius > 0 and -90 <= lat <= 90 and -180 <= lon <= 180):
        return None
    az = np.linspace(0.0, 360.0, n, endpoint=False)
    lons, lats, _ = _GEOD.fwd(np.full(n, lon), np.full(n, lat), az, np.full(n, radius))
    return Polygon(zip(lons, lats, strict=True))
