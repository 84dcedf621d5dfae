"""The grid a site is planned on: laid north-up in the UTM zone of the area (see
:mod:`planner.site` for the conventions), with the fence that is the one "is on water" test."""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import cached_property
from typing import Any

import numpy as np
import shapely
from pyproj import Transformer
from shapely.geometry import MultiPolygon
from shapely.geometry.base import BaseGeometry
from shapely.ops import unary_union

from sim.grid import Grid


def utm_epsg(lon: float, lat: float) -> int:
    """EPSG code of the standard WGS84 UTM zone holding (lon, lat): 326zz north, 327zz south."""
    zone = min(60, max(1, int((lon + 180.0) // 6.0) + 1))
    return (32600 if lat >= 0 else 32700) + zone


def map_coords(geom: BaseGeometry, transformer: Transformer) -> BaseGeometry:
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


ARRIVAL_CELLS = 0.35
"""How far from its node's centre a boat that has arrived may be, in cells (the mission's
arrival radius: ``MissionOptions.arrive_fraction``)."""
HALF_DIAGONAL_CELLS = math.sqrt(0.5)  # from a cell's centre to its corners


def fused_radius_cells(camera_radius_m: float, cell_size_m: float) -> float:
    """The vision radius the planner fuses a camera's frames over, in cells: the largest disc
    (offsets with dr^2 + dc^2 <= r^2) each of whose cells the camera sees whole from anywhere
    within ARRIVAL_CELLS of the node's centre, i.e. the camera's reach less the boat's offset
    and half a cell's diagonal (0 at least: the boat's own node).

    Why not the reach itself: the shared model takes a fused cell as seen, so a cell the camera
    sees only in part would be marked seen and empty while items lie in its far corners (on
    Plymouth, a 40 m camera fused over 4-cell discs lost ~20 PTC points to such cells)."""
    reach = metres_to_cells(camera_radius_m, cell_size_m)
    return max(0.0, round(reach - ARRIVAL_CELLS - HALF_DIAGONAL_CELLS, 9))


def camera_reach_m(radius_cells: float, cell_size_m: float) -> float:
    """The camera reach (m) whose fused disc (:func:`fused_radius_cells`) has this radius."""
    return (float(radius_cells) + ARRIVAL_CELLS + HALF_DIAGONAL_CELLS) * float(cell_size_m)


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
        self.area_utm = map_coords(area_lonlat, self._to_utm)
        self.holes_utm = [map_coords(h, self._to_utm) for h in self.holes_lonlat]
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

    def grid(self, deploy_cells: np.ndarray | None = None, speeds: Sequence[int] = (1, 2)) -> Grid:
        """The simulator's :class:`sim.grid.Grid` for this mask, without the moves of these
        speeds (cells per step) that :meth:`closed_moves` finds."""
        deploy = np.zeros((0, 2), np.int64) if deploy_cells is None else deploy_cells
        by_mask = Grid(mask=self.mask, name=self.name, deploy_cells=deploy)
        return Grid(mask=self.mask, name=self.name, deploy_cells=deploy,
                    closed_moves=self.closed_moves(by_mask, speeds))

    def closed_moves(self, grid: Grid, speeds: Sequence[int]) -> np.ndarray:
        """(K, 3) (flat cell, speed, action): the moves ``grid``'s mask allows whose straight
        track from centre to centre leaves the water, across a pontoon thinner than a cell or
        a corner of the shore. A boat sent on one is stopped by its fence (or hits the pontoon
        where the fence is off); the mask alone cannot tell, as it sees only cell centres."""
        w = self.shape[1]
        shapely.prepare(self.water_utm)
        closed = [np.zeros((0, 3), np.int64)]
        for speed in sorted(set(speeds)):
            table = grid.move_table(speed)
            cells, actions = np.nonzero(table >= 0)
            start = np.stack(self.cell_to_utm(*np.divmod(cells, w)), axis=-1)
            end = np.stack(self.cell_to_utm(*np.divmod(table[cells, actions], w)), axis=-1)
            leaves = ~shapely.contains(self.water_utm, shapely.linestrings(np.stack([start, end], axis=1)))
            closed.append(np.stack([cells[leaves], np.full(int(leaves.sum()), speed),
                                    actions[leaves]], axis=1).astype(np.int64))
        return np.concatenate(closed)


def _rings(geom: BaseGeometry, interiors: bool) -> list[list[tuple[float, float]]]:
    """Exterior (or interior) rings of a lon/lat (multi)polygon as [(lat, lon), ...], open."""
    polys = list(geom.geoms) if isinstance(geom, MultiPolygon) else [geom]
    rings = [r for p in polys for r in (p.interiors if interiors else [p.exterior])]
    return [[(lat, lon) for lon, lat in list(r.coords)[:-1]] for r in rings]
