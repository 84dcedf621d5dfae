"""A field site: its YAML config, the water area in GPS coordinates, and the grid planned on.

``load_site(path)`` reads ``field_configs/<site>.yaml`` (schema in :mod:`planner.site_schema`),
checks everything, and returns a complete :class:`Site` or raises one :class:`SiteConfigError`
listing every problem found (dotted field path, YAML line, what was expected). Nothing is ever
half-loaded.

The grid (:class:`SiteGrid`) is laid north-up in the UTM zone of the area's centroid:

* origin = the north-west corner of the area's bounding box in UTM metres;
* row 0 is the northmost row, col 0 the westmost; cell (r, c) spans
  ``x0 + c*s .. x0 + (c+1)*s`` east and ``y0 - (r+1)*s .. y0 - r*s`` north (``s`` = cell size);
* a cell is water when its centre is inside the area and outside every hole.

"North" is UTM grid north, which differs from true north by the meridian convergence (under 3
degrees inside a zone); cell edges are ``s`` UTM metres, i.e. ``s`` ground metres within the
UTM scale error (at most ~0.1 % inside a zone).

Vision radii are kept as floats in cells (``camera_radius_m / cell_size_m``, not rounded, only
cleaned to 9 decimals so that 0.3 / 0.1 is 3.0). The simulator's disc holds the offsets with
``dr^2 + dc^2 <= r^2``, so a radius that is a whole number of cells gives the paper's discs.
"""

from __future__ import annotations

import importlib.util
import json
import math
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, get_args

import numpy as np
import shapely
import yaml
from pydantic import BaseModel, ValidationError
from pyproj import Geod, Transformer
from shapely.geometry import MultiPolygon, Polygon, shape
from shapely.geometry.base import BaseGeometry
from shapely.ops import unary_union

from policies.registry import PolicyRef, parse_policy_ref
from sim.config import Fleet
from sim.grid import Grid
from sim.team import TEAM_LABELS, Team

from .site_memory import (
    MEMORY_LIMIT_ENV,
    MemoryEstimate,
    SiteMeasures,
    estimate_memory,
    format_bytes,
    largest_camera_radius,
    memory_limit,
    smallest_cell_size,
)
from .site_schema import (
    AreaConfig,
    DeployConfig,
    PolicyConfig,
    SiteConfig,
    ZenohConfig,
)

DEFAULT_SITE_FILE = "plymouth_sound.yaml"
DEFAULT_POLICY = "greedy"  # what a team runs when the site names no policy
DEFAULT_CELLS_PER_STEP = {Team.SCOUT.label: 2, Team.CLEANER.label: 1}  # the paper's speeds
MAX_GRID_CELLS = 1_000_000  # a bigger grid is almost surely a typo (cell size, swapped lon/lat)
MAX_SPAN_DEG = 3.0  # keeps the area well inside one UTM zone's validity

Loc = tuple[str | int, ...]
_GEOD = Geod(ellps="WGS84")


# -- errors ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Problem:
    """One thing wrong with a site file: where (field path, YAML line) and what."""

    loc: Loc
    message: str
    line: int | None = None

    @property
    def path(self) -> str:
        """Dotted field path, list indices in brackets: ``fleet[1].sysid``."""
        out = ""
        for part in self.loc:
            out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
        return out or "<file>"

    def __str__(self) -> str:
        where = self.path + (f" (line {self.line})" if self.line else "")
        return f"{where}: {self.message}"


class SiteConfigError(ValueError):
    """A site file that cannot be used; ``problems`` lists every issue found."""

    def __init__(self, source: str | Path, problems: list[Problem]):
        self.source = str(source)
        # file order reads best; problems without a line (file-level) go last
        self.problems = sorted(problems, key=lambda p: (p.line is None, p.line or 0))
        n = len(self.problems)
        lines = "\n".join(f"  - {p}" for p in self.problems)
        super().__init__(
            f"site config {self.source} is not valid ({n} problem{'s' * (n != 1)}):\n{lines}"
        )


class _Report:
    """Collects problems, filling in YAML line numbers from the composed node tree."""

    def __init__(self, root: yaml.Node | None):
        self.root = root
        self.problems: list[Problem] = []

    def add(self, loc: Loc, message: str) -> None:
        self.problems.append(Problem(tuple(loc), message, _line_of(self.root, loc)))

    def __bool__(self) -> bool:
        return bool(self.problems)

    def mark(self) -> int:
        """A position to ask :meth:`added_since` about (checks must not depend on others)."""
        return len(self.problems)

    def added_since(self, mark: int) -> bool:
        return len(self.problems) > mark


# -- YAML with line numbers --------------------------------------------------------------------
def _line_of(root: yaml.Node | None, loc: Loc) -> int | None:
    """1-based line of the deepest node along ``loc`` (a missing key gives its parent's line).

    Parts that do not match the tree (pydantic's union/validator tags) are skipped.
    """
    if root is None:
        return None
    node, line = root, root.start_mark.line + 1
    for part in loc:
        if isinstance(node, yaml.MappingNode) and isinstance(part, str):
            for key, value in node.value:
                if isinstance(key, yaml.ScalarNode) and key.value == part:
                    node, line = value, key.start_mark.line + 1
                    break
        elif isinstance(node, yaml.SequenceNode) and isinstance(part, int) \
                and 0 <= part < len(node.value):
            node = node.value[part]
            line = node.start_mark.line + 1
    return line


def _duplicate_keys(node: yaml.Node, loc: Loc, report: _Report) -> None:
    """YAML silently keeps the last of two equal keys; a site file must not say two things."""
    if isinstance(node, yaml.MappingNode):
        seen: dict[str, int] = {}
        for key, value in node.value:
            name = key.value if isinstance(key, yaml.ScalarNode) else None
            if name is not None and name in seen:
                report.problems.append(
                    Problem(
                        (*loc, name),
                        f"key appears twice (lines {seen[name]} and {key.start_mark.line + 1}); "
                        "expected each key once",
                        key.start_mark.line + 1,
                    )
                )
            elif name is not None:
                seen[name] = key.start_mark.line + 1
            _duplicate_keys(value, (*loc, name) if name is not None else loc, report)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _duplicate_keys(item, (*loc, i), report)


def _parse_yaml(text: str, source: str) -> tuple[Any, yaml.Node | None]:
    """Data and node tree of a YAML document, or SiteConfigError for syntax/duplicate keys."""
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = mark.line + 1 if mark is not None else None
        reason = getattr(exc, "problem", None) or str(exc)
        raise SiteConfigError(source, [Problem((), f"not valid YAML: {reason}", line)]) from None
    report = _Report(root)
    if root is not None:
        _duplicate_keys(root, (), report)
    if not isinstance(data, dict):
        report.add((), f"expected a mapping of site fields, got {type(data).__name__}")
    if report:
        raise SiteConfigError(source, report.problems)
    return data, root


# -- pydantic errors -> problems ---------------------------------------------------------------
def _model_at(loc: Loc) -> type[BaseModel] | None:
    """The schema model that a field path points into (for listing the allowed keys)."""
    model: type[BaseModel] | None = SiteConfig
    for part in loc:
        if isinstance(part, int) or model is None:
            continue
        info = model.model_fields.get(part)
        model = _find_model(info.annotation) if info is not None else None
    return model


def _find_model(annotation: Any) -> type[BaseModel] | None:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in get_args(annotation):
        found = _find_model(arg)
        if found is not None:
            return found
    return None


def _pydantic_problem(err: dict[str, Any], report: _Report) -> None:
    loc = tuple(err["loc"])
    kind, msg = err["type"], err["msg"]
    if kind == "missing":
        message = "required field is missing"
    elif kind == "extra_forbidden":
        model = _model_at(loc[:-1])
        allowed = ", ".join(model.model_fields) if model else "?"
        message = f"unknown field (expected one of: {allowed})"
    else:
        message = msg.removeprefix("Value error, ")
        if "got" not in message:
            message += f", got {_short(err.get('input'))}"
    report.add(loc, message)


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


# -- geometry sources --------------------------------------------------------------------------
@dataclass
class _Shapes:
    """The area and its holes in lon/lat, each hole with the field it came from."""

    area: BaseGeometry | None = None
    holes: list[tuple[Loc, str, BaseGeometry]] = field(default_factory=list)


def _ring_polygon(ring: list[list[float]]) -> Polygon:
    return Polygon([(lon, lat) for lon, lat in ring])


def _check_valid(geom: BaseGeometry, loc: Loc, what: str, report: _Report) -> bool:
    if geom.is_valid and not geom.is_empty and geom.area > 0:
        return True
    reason = shapely.is_valid_reason(geom) if not geom.is_valid else "it has no area"
    report.add(loc, f"{what} is not a valid polygon ({reason}); expected a simple, "
                    "non-self-intersecting ring of [lon, lat] points")
    return False


def _load_shapes(area: AreaConfig, base_dir: Path, report: _Report) -> _Shapes:
    if area.polygon is not None:
        shapes = _Shapes(area=_ring_polygon(area.polygon))
        if not _check_valid(shapes.area, ("area", "polygon"), "the area", report):
            shapes.area = None
    elif area.geojson is not None:
        shapes = _load_geojson(base_dir / area.geojson, ("area", "geojson"), report)
    else:
        shapes = _load_plan(base_dir / area.qgc_plan, ("area", "qgc_plan"), report)
    for i, ring in enumerate(area.holes):
        shapes.holes.append((("area", "holes", i), f"hole {i}", _ring_polygon(ring)))
    return shapes


def _read_json(file: Path, loc: Loc, report: _Report) -> Any:
    try:
        return json.loads(file.read_text())
    except FileNotFoundError:
        report.add(loc, f"file {file} does not exist (paths are relative to the YAML file)")
    except (OSError, ValueError) as exc:
        report.add(loc, f"cannot read {file} as JSON: {exc}")
    return None


def _load_geojson(file: Path, loc: Loc, report: _Report) -> _Shapes:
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
        features = obj.get("features") if isinstance(obj.get("features"), list) else []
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


def _geojson_part(g: Any, i: int, file: Path, loc: Loc, report: _Report) -> BaseGeometry | None:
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
    return geom if _check_valid(geom, loc, f"{file.name}: feature {i}", report) else None


def _load_plan(file: Path, loc: Loc, report: _Report) -> _Shapes:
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


def _plan_shapes(items: list, file: Path, loc: Loc, report: _Report) -> _Shapes:
    shapes, areas, mark = _Shapes(), [], report.mark()
    for where, inclusion, geom in items:
        what = f"{file.name}: {where}"
        if geom is None:
            report.add(loc, f"{what} is malformed; expected [[lat, lon], ...] points "
                            "(or a circle with center [lat, lon] and radius in metres)")
        elif _check_valid(geom, loc, what, report):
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


# -- UTM and the grid --------------------------------------------------------------------------
def utm_epsg(lon: float, lat: float) -> int:
    """EPSG code of the standard WGS84 UTM zone holding (lon, lat): 326zz north, 327zz south."""
    zone = min(60, max(1, int((lon + 180.0) // 6.0) + 1))
    return (32600 if lat >= 0 else 32700) + zone


def _map_coords(geom: BaseGeometry, transformer: Transformer) -> BaseGeometry:
    def apply(coords: np.ndarray) -> np.ndarray:
        x, y = transformer.transform(coords[:, 0], coords[:, 1])
        return np.column_stack([x, y])

    return shapely.transform(geom, apply)


def _scalar_or_array(values: np.ndarray, scalar: bool) -> Any:
    return values.item() if scalar else values


class AreaFence:
    """Where a vehicle may be sent: inside the water area and outside every hole.

    The MAVLink bridge asks ``contains(lat, lon)`` before sending a target; the same
    geometry built the grid mask, so every water cell centre is inside the fence.
    """

    def __init__(self, water_utm: BaseGeometry, to_utm: Transformer,
                 inclusion: list[list[tuple[float, float]]],
                 exclusion: list[list[tuple[float, float]]]):
        self._water = water_utm
        self._to_utm = to_utm
        self._shrunk: dict[float, BaseGeometry] = {}
        self.inclusion_rings = inclusion
        """Outer rings as [(lat, lon), ...], one per area polygon (for fence upload)."""
        self.exclusion_rings = exclusion
        """Hole rings as [(lat, lon), ...] (for fence upload as exclusion polygons)."""
        shapely.prepare(self._water)

    def contains(self, lat: Any, lon: Any, margin_m: float = 0.0) -> Any:
        """True where (lat, lon) is water at least ``margin_m`` from any edge; vectorised."""
        lat_a, lon_a = np.broadcast_arrays(np.asarray(lat, float), np.asarray(lon, float))
        x, y = self._to_utm.transform(lon_a, lat_a)
        inside = shapely.contains_xy(self._geometry(margin_m), x, y)
        return bool(inside) if np.ndim(inside) == 0 else np.asarray(inside, bool)

    def _geometry(self, margin_m: float) -> BaseGeometry:
        if margin_m <= 0:
            return self._water
        if margin_m not in self._shrunk:
            shrunk = self._water.buffer(-margin_m)
            shapely.prepare(shrunk)
            self._shrunk[margin_m] = shrunk
        return self._shrunk[margin_m]


def metres_to_cells(metres: float, cell_size_m: float) -> float:
    """A distance in cells: not rounded, only cleaned to 9 decimals (0.3 / 0.1 is 3.0)."""
    return round(float(metres) / float(cell_size_m), 9)


def grid_shape(bounds_utm: tuple[float, float, float, float], cell_size_m: float) -> tuple[int, int]:
    """(H, W) cells covering a UTM bounding box (at least 2 x 2, as sim.grid.Grid needs)."""
    minx, miny, maxx, maxy = bounds_utm
    h = max(2, math.ceil((maxy - miny) / cell_size_m - 1e-9))
    w = max(2, math.ceil((maxx - minx) / cell_size_m - 1e-9))
    return h, w


class SiteGrid:
    """The planning grid of a water area, and the mapping cell <-> lat/lon.

    Scalar arguments give scalar results; array arguments (broadcast together) give arrays.
    """

    def __init__(self, area_lonlat: BaseGeometry, holes_lonlat: list[BaseGeometry],
                 cell_size_m: float, name: str = "site"):
        self.name = name
        self.cell_size_m = float(cell_size_m)
        centroid = area_lonlat.centroid
        self.epsg = utm_epsg(centroid.x, centroid.y)
        self._to_utm = Transformer.from_crs("EPSG:4326", f"EPSG:{self.epsg}", always_xy=True)
        self._to_lonlat = Transformer.from_crs(f"EPSG:{self.epsg}", "EPSG:4326", always_xy=True)
        self.area_lonlat = area_lonlat
        self.holes_lonlat = list(holes_lonlat)
        self.area_utm = _map_coords(area_lonlat, self._to_utm)
        self.holes_utm = [_map_coords(h, self._to_utm) for h in self.holes_lonlat]
        self.water_utm = self.area_utm.difference(unary_union(self.holes_utm)) \
            if self.holes_utm else self.area_utm
        minx, _, _, maxy = self.area_utm.bounds
        self.origin_utm = (float(minx), float(maxy))
        self.shape = grid_shape(self.area_utm.bounds, self.cell_size_m)
        rows, cols = np.indices(self.shape)
        x, y = self.cell_to_utm(rows, cols)
        mask = shapely.contains_xy(self.water_utm, x, y)
        mask.setflags(write=False)
        self.mask: np.ndarray = mask

    # -- description ---------------------------------------------------------------------------
    @property
    def utm_zone(self) -> str:
        """Zone label such as ``'30N'``."""
        return f"{self.epsg % 100}{'N' if self.epsg < 32700 else 'S'}"

    @property
    def n_holes(self) -> int:
        """Holes of any origin: extra hole rings plus interiors of the area polygons."""
        return len(self.fence.exclusion_rings)

    @property
    def water_share(self) -> float:
        return float(self.mask.mean())

    @cached_property
    def fence(self) -> AreaFence:
        """The area as a fence with ``contains(lat, lon)`` (see :class:`AreaFence`)."""
        return AreaFence(self.water_utm, self._to_utm, _rings(self.area_lonlat, interiors=False),
                         _rings(self.area_lonlat, interiors=True)
                         + [r for h in self.holes_lonlat for r in _rings(h, interiors=False)])

    def metres_to_cells(self, metres: float) -> float:
        """A distance in cells (float, see the module doc on rounding)."""
        return metres_to_cells(metres, self.cell_size_m)

    # -- UTM <-> cell ----------------------------------------------------------------------------
    def cell_to_utm(self, row: Any, col: Any) -> tuple[Any, Any]:
        """UTM (easting, northing) of cell centres."""
        x0, y0 = self.origin_utm
        s = self.cell_size_m
        x = x0 + (np.asarray(col, float) + 0.5) * s
        y = y0 - (np.asarray(row, float) + 0.5) * s
        return x, y

    def utm_to_cell(self, x: Any, y: Any) -> tuple[np.ndarray, np.ndarray]:
        """(rows, cols) of the cells holding UTM points; -1 for both where off the grid."""
        x0, y0 = self.origin_utm
        h, w = self.shape
        fc = (np.asarray(x, float) - x0) / self.cell_size_m
        fr = (y0 - np.asarray(y, float)) / self.cell_size_m
        # the east/south bounding-box edge (an area vertex may lie on it) is the last cell's
        col = np.floor(np.where((fc >= w) & (fc <= w + 1e-9), w - 0.5, fc)).astype(np.int64)
        row = np.floor(np.where((fr >= h) & (fr <= h + 1e-9), h - 0.5, fr)).astype(np.int64)
        off = (row < 0) | (row >= h) | (col < 0) | (col >= w)
        return np.where(off, -1, row), np.where(off, -1, col)

    # -- lat/lon <-> cell --------------------------------------------------------------------------
    def cell_to_latlon(self, row: Any, col: Any) -> tuple[Any, Any]:
        """(lat, lon) of cell centres; exact inverse of :meth:`latlon_to_cell` for centres."""
        scalar = np.ndim(row) == 0 and np.ndim(col) == 0
        x, y = self.cell_to_utm(row, col)
        lon, lat = self._to_lonlat.transform(x, y)
        return _scalar_or_array(np.asarray(lat), scalar), _scalar_or_array(np.asarray(lon), scalar)

    def latlon_to_cell(self, lat: Any, lon: Any) -> Any:
        """The cell holding each point (its centre is the nearest cell centre).

        Scalars: ``(row, col)`` ints, or ``None`` off the grid. Arrays: ``(rows, cols)`` int
        arrays with -1 where off the grid. Land cells are returned too; check ``mask``.
        """
        scalar = np.ndim(lat) == 0 and np.ndim(lon) == 0
        x, y = self._to_utm.transform(np.asarray(lon, float), np.asarray(lat, float))
        row, col = self.utm_to_cell(x, y)
        if not scalar:
            return row, col
        return None if row.item() < 0 else (int(row.item()), int(col.item()))

    def nearest_water_cell(self, lat: float, lon: float) -> tuple[int, int]:
        """The water cell whose centre is nearest to (lat, lon) (to snap a boat's fix)."""
        x, y = self._to_utm.transform(float(lon), float(lat))
        wx, wy = self._water_centres
        i = int(np.argmin((wx - x) ** 2 + (wy - y) ** 2))
        r, c = self._water_cells[i]
        return int(r), int(c)

    @cached_property
    def _water_cells(self) -> np.ndarray:
        return np.argwhere(self.mask)

    @cached_property
    def _water_centres(self) -> tuple[np.ndarray, np.ndarray]:
        return self.cell_to_utm(self._water_cells[:, 0], self._water_cells[:, 1])

    def grid(self, deploy_cells: np.ndarray | None = None) -> Grid:
        """The simulator's :class:`sim.grid.Grid` for this mask."""
        deploy = np.zeros((0, 2), np.int64) if deploy_cells is None else deploy_cells
        return Grid(mask=self.mask, name=self.name, deploy_cells=deploy)


def _rings(geom: BaseGeometry, interiors: bool) -> list[list[tuple[float, float]]]:
    """Exterior (or interior) rings of a lon/lat (multi)polygon as [(lat, lon), ...], open."""
    polys = list(geom.geoms) if isinstance(geom, MultiPolygon) else [geom]
    rings = [r for p in polys for r in (p.interiors if interiors else [p.exterior])]
    return [[(lat, lon) for lon, lat in list(r.coords)[:-1]] for r in rings]


# -- the site ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Vehicle:
    """One boat of the fleet, in agent order (``index`` = its agent id in the simulator)."""

    index: int
    id: str
    team: str
    mavlink: str
    sysid: int
    speed_mps: float
    camera_radius_m: float
    cells_per_step: int
    radius_cells: float

    @property
    def team_code(self) -> Team:
        return Team.from_label(self.team)


@dataclass(frozen=True, eq=False)
class Site:
    """A loaded, fully checked site. Use :func:`load_site` to make one."""

    path: Path
    config: SiteConfig
    geo: SiteGrid
    vehicles: tuple[Vehicle, ...]
    deploy_cells: np.ndarray
    policy: dict[str, PolicyRef]
    warnings: tuple[str, ...] = ()
    signing_keys: dict[int, bytes] = field(default_factory=dict)  # MAVLink 2 keys by sysid

    @property
    def name(self) -> str:
        return self.config.name

    @property
    def cell_size_m(self) -> float:
        return self.geo.cell_size_m

    @cached_property
    def grid(self) -> Grid:
        """The simulator grid (mask, name, deployment cells), as the training env uses."""
        return self.geo.grid(self.deploy_cells)

    def fleet(self) -> Fleet:
        """The simulator fleet, scouts first; ``vehicle_ids[i]`` names agent ``i``."""
        return Fleet(
            team=np.array([v.team_code for v in self.vehicles], dtype=np.int64),
            speed=np.array([v.cells_per_step for v in self.vehicles], dtype=np.int64),
            radius=np.array([v.radius_cells for v in self.vehicles], dtype=float),
        )

    @property
    def vehicle_ids(self) -> tuple[str, ...]:
        return tuple(v.id for v in self.vehicles)

    def vehicle(self, vehicle_id: str) -> Vehicle:
        """The vehicle with this id (KeyError naming the known ids otherwise)."""
        for v in self.vehicles:
            if v.id == vehicle_id:
                return v
        raise KeyError(f"no vehicle {vehicle_id!r} at site {self.name}; known: {self.vehicle_ids}")

    @property
    def fence(self) -> AreaFence:
        """The water area as a fence: ``fence.contains(lat, lon)`` is the one "is on water"
        test (the bridge's ``Bridge(area=site.fence)`` too), and its rings are uploaded."""
        return self.geo.fence

    # -- mission, bus ------------------------------------------------------------------------------
    @property
    def mission_steps(self) -> int:
        return self.config.mission.steps

    @property
    def step_seconds(self) -> float:
        return self.config.mission.step_seconds

    @property
    def step_timeout_s(self) -> float:
        """Configured timeout, or twice the step when unset."""
        return self.config.mission.step_timeout_s or 2.0 * self.step_seconds

    @property
    def return_home(self) -> bool:
        return self.config.mission.return_home

    @property
    def require_signing(self) -> bool:
        """Whether the bridge drops unsigned frames from the fleet (keys given and required)."""
        signing = self.config.mavlink_signing
        return bool(self.signing_keys) and (signing is None or signing.require)

    @property
    def zenoh(self) -> ZenohConfig:
        return self.config.zenoh

    @property
    def key_prefix(self) -> str:
        """Zenoh key prefix, ``trashfleet/<name>`` unless the file sets one."""
        return self.config.zenoh.prefix_for(self.name)


def load_site(path: str | Path, memory_limit_bytes: int | str | None = None) -> Site:
    """Read, validate and build a site; raises :class:`SiteConfigError` listing all problems.

    A site whose estimated memory (:func:`estimate_site_memory`, checked before the grid is
    built) is over ``memory_limit_bytes`` is refused; None means $TRASHFLEET_SITE_MEMORY_LIMIT
    or 2 GiB (:func:`planner.site_memory.memory_limit`), 0 means no limit.
    """
    path = Path(path)
    try:
        limit = memory_limit(memory_limit_bytes)
    except ValueError as exc:
        raise SiteConfigError(path, [Problem((), str(exc))]) from None
    try:
        text = path.read_text()
    except OSError as exc:
        raise SiteConfigError(path, [Problem((), f"cannot read the file: {exc}")]) from None
    data, root = _parse_yaml(text, str(path))
    report = _Report(root)
    try:
        config = SiteConfig.model_validate(data)
    except ValidationError as exc:
        for err in exc.errors():
            _pydantic_problem(err, report)
        raise SiteConfigError(path, report.problems) from None
    site = _build(path, config, report, limit)
    if report or site is None:
        raise SiteConfigError(path, report.problems)
    return site


def _build(path: Path, config: SiteConfig, report: _Report, limit: int) -> Site | None:
    _check_fleet_ids(config, report)
    geo = _build_grid(config, path.parent, report, limit)
    deploy = _deploy_cells(config.deploy, geo, len(config.fleet), report) if geo else None
    if report or geo is None or deploy is None:
        return None
    keys = _signing_keys(config, path.parent, report)
    if report:
        return None
    vehicles = _vehicles(config, geo)
    return Site(
        path=path,
        config=config,
        geo=geo,
        vehicles=vehicles,
        deploy_cells=deploy,
        policy=_policies(config.policy, path.parent),
        warnings=tuple(_speed_warnings(vehicles, config)),
        signing_keys=keys,
    )


def _signing_keys(config: SiteConfig, base_dir: Path, report: _Report) -> dict[int, bytes]:
    """Each boat's MAVLink signing key by system id (empty: no signing), read and checked
    now so that a bad key file is a site error with its line, not a failure at sea."""
    from bridge.signing import load_signing_key

    signing = config.mavlink_signing
    fleet_file = signing.key_file if signing is not None else None
    kind = signing.key_kind if signing is not None else "auto"
    keys: dict[int, bytes] = {}
    read: dict[str, bytes | None] = {}  # a file shared by several boats is read (and reported) once
    for i, v in enumerate(config.fleet):
        file, loc = ((v.signing_key_file, ("fleet", i, "signing_key_file"))
                     if v.signing_key_file is not None
                     else (fleet_file, ("mavlink_signing", "key_file")))
        if file is None:
            if signing is not None:
                report.add(("fleet", i), f"boat {v.id!r} has no signing key: give "
                           "mavlink_signing.key_file (the fleet's) or this boat's "
                           "signing_key_file")
            continue
        if file not in read:
            try:
                read[file] = load_signing_key(base_dir / file, kind)
            except (OSError, ValueError) as exc:
                read[file] = None
                report.add(loc, f"cannot use {file!r} as a MAVLink signing key: "
                           f"{getattr(exc, 'strerror', None) or exc}")
        if read[file] is not None:
            keys[v.sysid] = read[file]
    return keys


def _check_fleet_ids(config: SiteConfig, report: _Report) -> None:
    for key in ("id", "sysid"):
        first: dict[Any, int] = {}
        for i, v in enumerate(config.fleet):
            value = getattr(v, key)
            if value in first:
                report.add(("fleet", i, key), f"{value!r} is already used by fleet[{first[value]}]; "
                                              f"expected a unique {key} per vehicle")
            first.setdefault(value, i)


def _build_grid(config: SiteConfig, base_dir: Path, report: _Report,
                limit: int = 0) -> SiteGrid | None:
    shapes = _checked_shapes(config, base_dir, report)
    if shapes is None:
        return None
    area, holes = shapes
    return _grid_or_report(area, holes, config, report, _measures(area, holes, config, base_dir),
                           limit)


def _checked_shapes(config: SiteConfig, base_dir: Path,
                    report: _Report) -> tuple[BaseGeometry, list[BaseGeometry]] | None:
    """The area and its valid holes in lon/lat, or None (with the problems reported)."""
    mark = report.mark()
    shapes = _load_shapes(config.area, base_dir, report)
    if shapes.area is None:
        return None
    minx, miny, maxx, maxy = shapes.area.bounds
    if maxx - minx > MAX_SPAN_DEG or maxy - miny > MAX_SPAN_DEG:
        report.add(("area",), f"the area spans {maxx - minx:.2f} x {maxy - miny:.2f} degrees; "
                              f"expected at most {MAX_SPAN_DEG} (lon/lat swapped?)")
        return None
    holes = [h for h in (_checked_hole(h, shapes.area, report) for h in shapes.holes) if h]
    if report.added_since(mark):
        return None
    return shapes.area, holes


def _checked_hole(hole: tuple[Loc, str, BaseGeometry], area: BaseGeometry,
                  report: _Report) -> BaseGeometry | None:
    loc, what, geom = hole
    if not _check_valid(geom, loc, what, report):
        return None
    if geom.intersection(area).area <= 0.0:
        report.add(loc, f"{what} lies outside the water area; expected a hole (pier, pontoon) "
                        "that overlaps the area")
        return None
    return geom


def _grid_or_report(area: BaseGeometry, holes: list[BaseGeometry], config: SiteConfig,
                    report: _Report, measures: SiteMeasures, limit: int = 0) -> SiteGrid | None:
    # size checks before allocating the mask, the tables or anything else that grows
    h, w = grid_shape(measures.bounds_utm, config.cell_size_m)
    if h * w > MAX_GRID_CELLS:
        report.add(("cell_size_m",), f"the grid would be {h} x {w} cells; expected at most "
                                     f"{MAX_GRID_CELLS} (a larger cell_size_m or a smaller area)")
        return None
    if limit and not _memory_fits(measures, config, limit, report):
        return None
    geo = SiteGrid(area, holes, config.cell_size_m, name=config.name)
    if not geo.mask.any():
        report.add(("area",), f"no cell centre lies on water (area {geo.water_utm.area:.0f} m2, "
                              f"cells {config.cell_size_m} m); expected at least one water cell")
        return None
    return geo


# -- memory ------------------------------------------------------------------------------------
def estimate_site_memory(config: SiteConfig, base_dir: str | Path = ".") -> MemoryEstimate:
    """The memory a site will take, table by table (see :mod:`planner.site_memory`), from its
    config alone: no grid, mask or table is built. ``base_dir`` resolves the area's files and
    checkpoints (the YAML file's folder). Raises :class:`SiteConfigError` if the area cannot
    be read."""
    base_dir = Path(base_dir)
    report = _Report(None)
    shapes = _checked_shapes(config, base_dir, report)
    if shapes is None:
        raise SiteConfigError(base_dir, report.problems)
    return estimate_memory(_measures(*shapes, config, base_dir), config.cell_size_m)


def _measures(area: BaseGeometry, holes: list[BaseGeometry], config: SiteConfig,
              base_dir: Path) -> SiteMeasures:
    """The few numbers the estimate needs, from polygons only (cheap at any cell size)."""
    c = area.centroid
    to_utm = Transformer.from_crs("EPSG:4326", f"EPSG:{utm_epsg(c.x, c.y)}", always_xy=True)
    area_utm = _map_coords(area, to_utm)
    water = area_utm.difference(unary_union([_map_coords(h, to_utm) for h in holes])) \
        if holes else area_utm
    box = shapely.box(*area_utm.bounds)
    land = box.difference(water)
    inland = 0.0
    if land.area > 0:  # within a cell size is plenty for an estimate
        circle = shapely.maximum_inscribed_circle(land, tolerance=config.cell_size_m)
        inland = float(circle.length)  # the circle is returned as centre -> edge line
    fleet = sorted(enumerate(config.fleet), key=lambda iv: Team.from_label(iv[1].team))
    return SiteMeasures(
        bounds_utm=tuple(area_utm.bounds),
        water_m2=float(water.area),
        shore_m=float(water.length),
        inland_m=inland,
        camera_radius_m=tuple(v.camera_radius_m for _, v in fleet),
        cells_per_step=tuple(v.cells_per_step or DEFAULT_CELLS_PER_STEP[v.team] for _, v in fleet),
        water_paths=any(_reads_sailing_distances(ref, base_dir) for ref in _policy_refs(config)),
        dddql=any(ref.learned for ref in _policy_refs(config)),
        vehicle_index=tuple(i for i, _ in fleet),
    )


def _policy_refs(config: SiteConfig) -> list[PolicyRef]:
    return [parse_policy_ref(ref) for ref in (config.policy.scout, config.policy.cleaner)
            if ref is not None]


def _reads_sailing_distances(ref: PolicyRef, base_dir: Path) -> bool:
    """Whether a team's DDDQL network was trained with sailing-distance hints (they need the
    all-pairs water path table), from the checkpoint's JSON sidecar; an unreadable sidecar
    counts as yes, so that the estimate errs on the safe side."""
    sidecar = ref.resolved(base_dir).sidecar()
    if sidecar is None:
        return False
    try:
        scalar_set = json.loads(sidecar.read_text())["network"]["scalar_set"]
    except (OSError, ValueError, KeyError, TypeError):
        return True
    from policies.dddql.features import SET_HINTS

    return any(h.endswith("-sailing") for h in SET_HINTS.get(scalar_set, ("?-sailing",)))


def _memory_fits(measures: SiteMeasures, config: SiteConfig, limit: int,
                 report: _Report) -> bool:
    """Report (and return False) a site whose estimated peak is over ``limit``, naming the
    largest table and what to change."""
    estimate = estimate_memory(measures, config.cell_size_m)
    if estimate.peak_bytes <= limit:
        return True
    part = estimate.largest()
    size = estimate.parts[part] + estimate.scratch.get(part, 0)
    fixes = []
    cell = smallest_cell_size(measures, config.cell_size_m, limit)
    if cell is not None:
        fixes.append(f"cell_size_m >= {cell:g} (now {config.cell_size_m:g})")
    loc: Loc = ("cell_size_m",)
    if part == "vision discs":
        widest = max(range(len(measures.camera_radius_m)), key=lambda i: measures.camera_radius_m[i])
        loc = ("fleet", measures.vehicle_index[widest], "camera_radius_m")
        cap = largest_camera_radius(measures, config.cell_size_m, limit)
        if cap is not None:
            fixes.insert(0, f"camera_radius_m <= {cap:g} (now up to "
                            f"{measures.camera_radius_m[widest]:g})")
    fixes.append("a smaller area")
    report.add(loc, f"the site needs about {format_bytes(estimate.peak_bytes)} "
                    f"({part}: {format_bytes(size)}, {estimate.details.get(part, '')}), over the "
                    f"{format_bytes(limit)} limit (${MEMORY_LIMIT_ENV}): use {', or '.join(fixes)}")
    return False


def _deploy_cells(deploy: DeployConfig, geo: SiteGrid, n_vehicles: int,
                  report: _Report) -> np.ndarray | None:
    if deploy.polygon is not None:
        cells = _deploy_from_polygon(deploy.polygon, geo, report)
        loc: Loc = ("deploy", "polygon")
    else:
        cells = _deploy_from_points(deploy, geo, report)
        loc = ("deploy", "points")
    if cells is None:
        return None
    if len(cells) < n_vehicles:
        report.add(loc, f"the deployment zone holds {len(cells)} distinct water cell(s); "
                        f"expected at least one per vehicle ({n_vehicles})")
        return None
    return cells


def _deploy_from_polygon(ring: list[list[float]], geo: SiteGrid,
                         report: _Report) -> np.ndarray | None:
    zone = _ring_polygon(ring)
    if not _check_valid(zone, ("deploy", "polygon"), "the deployment zone", report):
        return None
    zone_utm = _map_coords(zone, geo._to_utm)
    rows, cols = np.indices(geo.shape)
    x, y = geo.cell_to_utm(rows, cols)
    inside = shapely.contains_xy(zone_utm, x, y)
    if inside.any() and not (inside & geo.mask).any():
        report.add(("deploy", "polygon"), "the deployment zone covers only land cells; "
                                          "expected water cells (move it onto the water)")
        return None
    return np.argwhere(inside & geo.mask).astype(np.int64)


def _deploy_from_points(deploy: DeployConfig, geo: SiteGrid,
                        report: _Report) -> np.ndarray | None:
    cells: list[tuple[int, int]] = []
    mark = report.mark()
    for i, p in enumerate(deploy.points or []):
        cell = geo.latlon_to_cell(p.lat, p.lon)
        loc = ("deploy", "points", i)
        if cell is None:
            report.add(loc, f"({p.lat}, {p.lon}) is off the grid; expected a point on the water")
        elif not geo.mask[cell]:
            report.add(loc, f"({p.lat}, {p.lon}) falls in land cell {cell}; expected a water cell")
        elif cell not in cells:
            cells.append(cell)
    if report.added_since(mark):
        return None
    return np.array(sorted(cells), dtype=np.int64).reshape(-1, 2)


def _vehicles(config: SiteConfig, geo: SiteGrid) -> tuple[Vehicle, ...]:
    ordered = sorted(config.fleet, key=lambda v: Team.from_label(v.team))  # stable: scouts first
    return tuple(
        Vehicle(
            index=i,
            id=v.id,
            team=v.team,
            mavlink=v.mavlink,
            sysid=v.sysid,
            speed_mps=v.speed_mps,
            camera_radius_m=v.camera_radius_m,
            cells_per_step=v.cells_per_step or DEFAULT_CELLS_PER_STEP[v.team],
            radius_cells=geo.metres_to_cells(v.camera_radius_m),
        )
        for i, v in enumerate(ordered)
    )


def _speed_warnings(vehicles: tuple[Vehicle, ...], config: SiteConfig) -> list[str]:
    """A boat that cannot finish a diagonal move in one step makes every step time out."""
    out = []
    for v in vehicles:
        need = v.cells_per_step * config.cell_size_m * math.sqrt(2.0) / config.mission.step_seconds
        if v.speed_mps < need:
            out.append(
                f"vehicle {v.id}: {v.speed_mps} m/s is below the {need:.2f} m/s a diagonal move "
                f"of {v.cells_per_step} cell(s) needs in {config.mission.step_seconds} s"
            )
    return out


def _policies(policy: PolicyConfig, base_dir: Path) -> dict[str, PolicyRef]:
    """Each team's policy, checkpoint paths resolved against the YAML's folder (a file's
    existence is checked by whoever loads it); a team the site leaves unset runs
    :data:`DEFAULT_POLICY`."""
    refs = {team: getattr(policy, team) or DEFAULT_POLICY for team in TEAM_LABELS}
    return {team: parse_policy_ref(ref).resolved(base_dir) for team, ref in refs.items()}


# -- shipped sites -----------------------------------------------------------------------------
def field_configs_dir() -> Path:
    """The folder of shipped sites, in a source checkout or an installed package."""
    checkout = Path(__file__).resolve().parent.parent / "field_configs"
    if checkout.is_dir():
        return checkout
    spec = importlib.util.find_spec("field_configs")
    for location in (spec.submodule_search_locations or []) if spec else []:
        if Path(location).is_dir():
            return Path(location)
    raise FileNotFoundError(
        "cannot find the shipped field_configs/ folder (neither next to the planner package "
        "nor installed as the 'field_configs' package)"
    )


def default_site_path() -> Path:
    """Path of the default site shipped with the package."""
    return field_configs_dir() / DEFAULT_SITE_FILE


def shipped_sites() -> list[Path]:
    """All shipped site files, sorted by name."""
    return sorted(field_configs_dir().glob("*.yaml"))
