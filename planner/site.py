"""A field site: its YAML config, the water area in GPS coordinates, and the grid planned on.

``load_site(path)`` reads ``field_configs/<site>.yaml`` (schema in :mod:`planner.site_schema`),
checks everything, and returns a complete :class:`Site` or raises one :class:`SiteConfigError`
listing every problem found (dotted field path, YAML line, what was expected). Nothing is ever
half-loaded. The parts live beside it: :mod:`planner.site_problems` (problems, YAML lines),
:mod:`planner.site_shapes` (polygon, GeoJSON and QGC plan sources), :mod:`planner.site_grid`
(UTM, the grid and the fence), :mod:`planner.site_memory` (the memory estimate).

The grid (:class:`SiteGrid`) is laid north-up in the UTM zone of the area's centroid:

* origin = the north-west corner of the area's bounding box in UTM metres;
* row 0 is the northmost row, col 0 the westmost; cell (r, c) spans
  ``x0 + c*s .. x0 + (c+1)*s`` east and ``y0 - (r+1)*s .. y0 - r*s`` north (``s`` = cell size);
* a cell is water when its centre is inside the area and outside every hole.

"North" is UTM grid north, which differs from true north by the meridian convergence (under 3
degrees inside a zone); cell edges are ``s`` UTM metres, i.e. ``s`` ground metres within the
UTM scale error (at most ~0.1 % inside a zone).

Vision radii are kept as floats in cells (not rounded, only cleaned to 9 decimals so that
0.3 / 0.1 is 3.0): a camera's frames are fused over the disc of cells it sees whole from
anywhere near its node, ``camera_radius_m / cell_size_m`` less the arrival radius (0.35 cells)
and half a cell's diagonal (:func:`planner.site_grid.fused_radius_cells`). The simulator's
disc holds the offsets with ``dr^2 + dc^2 <= r^2``: the paper's 4-cell disc needs a camera
that reaches 5.06 cells (51 m on 10 m cells), its 1-cell disc 2.06 cells (21 m).
"""
from __future__ import annotations

import importlib.util
import json
import math
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from pydantic import ValidationError
from pyproj import Transformer
from shapely.geometry.base import BaseGeometry
from shapely.ops import unary_union

from policies.registry import PolicyRef, parse_policy_ref
from sim.config import Fleet
from sim.grid import Grid
from sim.team import TEAM_LABELS, Team, TeamName

from .site_grid import (
    AreaFence,
    SiteGrid,
    fused_radius_cells,
    grid_shape,
    map_coords,
    metres_to_cells,
    utm_epsg,
)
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
from .site_problems import (
    Loc,
    Problem,
    ProblemReport,
    SiteConfigError,
    parse_yaml,
    pydantic_problem,
)
from .site_schema import (
    DeployConfig,
    PolicyConfig,
    SiteConfig,
    ZenohConfig,
)
from .site_shapes import check_valid, load_shapes, ring_polygon

DEFAULT_SITE_FILE = "plymouth_sound.yaml"
DEFAULT_POLICY = "dddql:generalist"  # what a team runs when the site names no policy
DEFAULT_CELLS_PER_STEP = {Team.SCOUT.label: 2, Team.CLEANER.label: 1}  # the paper's speeds
MAX_GRID_CELLS = 1_000_000  # a bigger grid is almost surely a typo (cell size, swapped lon/lat)
MAX_SPAN_DEG = 3.0  # keeps the area well inside one UTM zone's validity

__all__ = ["AreaFence", "Problem", "Site", "SiteConfigError", "SiteGrid", "Vehicle", "load_site",
           "metres_to_cells", "utm_epsg"]


# -- the site ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Vehicle:
    """One boat of the fleet, in agent order (``index`` = its agent id in the simulator)."""

    index: int
    id: str
    team: TeamName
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
        """The simulator grid (mask, name, deployment cells, the moves of this fleet's speeds
        that the water's shape closes), as the training env uses."""
        return self.geo.grid(self.deploy_cells, speeds=[v.cells_per_step for v in self.vehicles])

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
    def forward(self) -> tuple[str, ...]:
        """Ground stations the bridge shares the boats with (the site's ``forward:``)."""
        return tuple(self.config.forward)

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
    data, root = parse_yaml(text, str(path))
    report = ProblemReport(root)
    try:
        config = SiteConfig.model_validate(data)
    except ValidationError as exc:
        for err in exc.errors():
            pydantic_problem(err, report)
        raise SiteConfigError(path, report.problems) from None
    site = _build(path, config, report, limit)
    if report or site is None:
        raise SiteConfigError(path, report.problems)
    return site


def _build(path: Path, config: SiteConfig, report: ProblemReport, limit: int) -> Site | None:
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


def _signing_keys(config: SiteConfig, base_dir: Path, report: ProblemReport) -> dict[int, bytes]:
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
        if (key := read[file]) is not None:
            keys[v.sysid] = key
    return keys


def _check_fleet_ids(config: SiteConfig, report: ProblemReport) -> None:
    for key in ("id", "sysid"):
        first: dict[Any, int] = {}
        for i, v in enumerate(config.fleet):
            value = getattr(v, key)
            if value in first:
                report.add(("fleet", i, key), f"{value!r} is already used by fleet[{first[value]}]; "
                                              f"expected a unique {key} per vehicle")
            first.setdefault(value, i)


def _build_grid(config: SiteConfig, base_dir: Path, report: ProblemReport,
                limit: int = 0) -> SiteGrid | None:
    shapes = _checked_shapes(config, base_dir, report)
    if shapes is None:
        return None
    area, holes = shapes
    return _grid_or_report(area, holes, config, report, _measures(area, holes, config, base_dir),
                           limit)


def _checked_shapes(config: SiteConfig, base_dir: Path,
                    report: ProblemReport) -> tuple[BaseGeometry, list[BaseGeometry]] | None:
    """The area and its valid holes in lon/lat, or None (with the problems reported)."""
    mark = report.mark()
    shapes = load_shapes(config.area, base_dir, report)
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
                  report: ProblemReport) -> BaseGeometry | None:
    loc, what, geom = hole
    if not check_valid(geom, loc, what, report):
        return None
    if geom.intersection(area).area <= 0.0:
        report.add(loc, f"{what} lies outside the water area; expected a hole (pier, pontoon) "
                        "that overlaps the area")
        return None
    return geom


def _grid_or_report(area: BaseGeometry, holes: list[BaseGeometry], config: SiteConfig,
                    report: ProblemReport, measures: SiteMeasures, limit: int = 0) -> SiteGrid | None:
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
    report = ProblemReport(None)
    shapes = _checked_shapes(config, base_dir, report)
    if shapes is None:
        raise SiteConfigError(base_dir, report.problems)
    return estimate_memory(_measures(*shapes, config, base_dir), config.cell_size_m)


def _measures(area: BaseGeometry, holes: list[BaseGeometry], config: SiteConfig,
              base_dir: Path) -> SiteMeasures:
    """The few numbers the estimate needs, from polygons only (cheap at any cell size)."""
    c = area.centroid
    to_utm = Transformer.from_crs("EPSG:4326", f"EPSG:{utm_epsg(c.x, c.y)}", always_xy=True)
    area_utm = map_coords(area, to_utm)
    water = area_utm.difference(unary_union([map_coords(h, to_utm) for h in holes])) \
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
                 report: ProblemReport) -> bool:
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
                  report: ProblemReport) -> np.ndarray | None:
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
                         report: ProblemReport) -> np.ndarray | None:
    zone = ring_polygon(ring)
    if not check_valid(zone, ("deploy", "polygon"), "the deployment zone", report):
        return None
    zone_utm = map_coords(zone, geo._to_utm)
    rows, cols = np.indices(geo.shape)
    x, y = geo.cell_to_utm(rows, cols)
    inside = shapely.contains_xy(zone_utm, x, y)
    if inside.any() and not (inside & geo.mask).any():
        report.add(("deploy", "polygon"), "the deployment zone covers only land cells; "
                                          "expected water cells (move it onto the water)")
        return None
    return np.argwhere(inside & geo.mask).astype(np.int64)


def _deploy_from_points(deploy: DeployConfig, geo: SiteGrid,
                        report: ProblemReport) -> np.ndarray | None:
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
            radius_cells=fused_radius_cells(v.camera_radius_m, geo.cell_size_m),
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
