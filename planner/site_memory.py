"""How much memory a site will take, estimated from its config before any big array exists.

Every table the planner, the policies and the simulated world build grows with the site: the
grid's cells ``n = H * W``, its water cells, each camera's disc (``D`` cells for a radius of
``r`` cells, about ``pi r^2``) and the fleet size ``N``. :func:`estimate_memory` adds them up,
table by table, from a few measures of the area (:class:`SiteMeasures`), and
:func:`planner.site.load_site` refuses a site whose estimate is over :func:`memory_limit`.

Parts (kept bytes; E = 1 episode in the field, int64 = 8 bytes):

* grid mask: ``2n`` (site and simulator masks) + ``56 n_water`` (water cell lists);
* move tables: ``64 n`` per distinct speed (``sim.grid.move_table_bytes``) + ``64 n N``
  (``sim.moves.MoveTables.stacked_bytes``);
* vision discs: ``8 n D(r)`` per distinct radius (``sim.grid.disc_table_bytes``) + the
  belief's stacked ``8 n D(r_max) N`` (``sim.belief.SharedBelief._agent_disc_table``);
* belief: ``8 (n + 1)`` (3 int16 models, coverage, water flags);
* policy features: DDDQL ``52 n`` (+ its summed-area triangles on grids up to 256 a side),
  other policies ``8 n``;
* water path table: ``2 (n_water + 1)^2`` when a policy reads sailing distances
  (``sim.water_paths.water_path_table_bytes``);
* simulated world: the trash push-back tables (``sim.grid.shore_tables_bytes``), which
  ``trashfleet sim`` builds; a real mission does not.

Tables are built one at a time, so the peak is the kept total plus the largest build scratch
(the belief's disc stack copies its tables twice; scipy's all-pairs result is float64 before
it becomes the float16 table).
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

from sim.grid import (
    DISC_BUILD_SCRATCH_PER_ENTRY,
    INDEX_BYTES,
    MOVE_BUILD_SCRATCH_PER_CELL,
    disc_size,
    disc_table_bytes,
    move_table_bytes,
    shore_tables_bytes,
)
from sim.moves import MoveTables
from sim.water_paths import water_path_table_bytes

if TYPE_CHECKING:
    from sim import Grid, WorldConfig

GIB = 1024**3
DEFAULT_MEMORY_LIMIT = 2 * GIB
"""Sites whose estimated peak is above this are refused (a laptop or a boat-side computer
must still run the planner next to the autopilot link and Zenoh)."""
MEMORY_LIMIT_ENV = "TRASHFLEET_SITE_MEMORY_LIMIT"
"""Environment variable overriding :data:`DEFAULT_MEMORY_LIMIT`: bytes, or a number with a
unit (``512MiB``, ``4GiB``, ``8GB``); ``0`` or ``off`` turns the check off."""

HISTORY = 3  # sim.belief.SharedBelief.HISTORY, kept here to avoid importing the belief
# policies.dddql.features per step: (E, 4, n) float32 planes, its summed-area table and the
# matrix product in between (float32 each, 16 n), 2 * mask as float32 (4 n)
DDDQL_FEATURE_BYTES_PER_CELL = 3 * 16 + 4
DDDQL_MATMUL_SIDE = 256  # policies.dddql.features.MATMUL_SIDE: triangles only up to this side
OTHER_POLICY_BYTES_PER_CELL = 8  # Greedy's uncovered-water and known-trash flags, per step
# shore_candidates width: 9 around a water cell, growing with how far inland a cell lies d
# as the stretch of coast within reach does, ~sqrt(d) (measured on rectangles with a pier:
# 33 for 5 cells inland, 38-40 for 10)
CANDIDATES_BASE, CANDIDATES_PER_SQRT_INLAND = 9, 10.0


@dataclass(frozen=True)
class SiteMeasures:
    """What a site's table sizes depend on, in metres (so they can be asked at any cell size).

    Attributes:
        bounds_utm: the area's (minx, miny, maxx, maxy) in UTM metres.
        water_m2: water area (area minus holes), m^2.
        shore_m: length of the water's edge, m (the push-back lookup has a row per shore cell).
        inland_m: radius of the largest circle of land inside the bounding box, m.
        camera_radius_m: per vehicle.
        cells_per_step: per vehicle.
        water_paths: a team's policy reads sailing distances (all-pairs water path table).
        dddql: a team runs a DDDQL network (its per-step feature planes).
        vehicle_index: per vehicle, its position in the site file's fleet list (for messages).
    """

    bounds_utm: tuple[float, float, float, float]
    water_m2: float
    shore_m: float
    inland_m: float
    camera_radius_m: tuple[float, ...]
    cells_per_step: tuple[int, ...]
    water_paths: bool = False
    dddql: bool = False
    vehicle_index: tuple[int, ...] = ()


@dataclass(frozen=True)
class MemoryEstimate:
    """Bytes per table: ``parts`` kept once built, ``scratch`` alive only while building.

    ``details`` says, per part, what it is made of (for messages).
    """

    parts: dict[str, int]
    scratch: dict[str, int] = field(default_factory=dict)
    details: dict[str, str] = field(default_factory=dict)
    cell_size_m: float = 0.0
    shape: tuple[int, int] = (0, 0)
    n_water: int = 0

    @property
    def total_bytes(self) -> int:
        """Every table kept at once (what a running mission holds)."""
        return sum(self.parts.values())

    @property
    def peak_bytes(self) -> int:
        """The kept total plus the largest build scratch (tables are built one at a time)."""
        return self.total_bytes + max(self.scratch.values(), default=0)

    def largest(self) -> str:
        """Name of the part that weighs most at its peak (kept + its own scratch)."""
        return max(self.parts, key=lambda k: self.parts[k] + self.scratch.get(k, 0))

    def summary(self) -> str:
        """One line per part, largest first: ``vision discs  1.2 GiB (+2.4 GiB while built)``."""
        rows = sorted(self.parts, key=lambda k: -(self.parts[k] + self.scratch.get(k, 0)))
        out = []
        for k in rows:
            extra = f" (+{format_bytes(self.scratch[k])} while built)" if self.scratch.get(k) else ""
            out.append(f"{k:<18} {format_bytes(self.parts[k]):>10}{extra}  {self.details.get(k, '')}")
        return "\n".join(out)


def estimate_memory(measures: SiteMeasures, cell_size_m: float) -> MemoryEstimate:
    """The memory a site takes at ``cell_size_m``, table by table; allocates nothing big."""
    from .site_grid import fused_radius_cells, grid_shape  # the loader's rules (no import cycle)

    h, w = grid_shape(measures.bounds_utm, cell_size_m)
    n = h * w
    n_water = min(n, max(1, round(measures.water_m2 / cell_size_m**2)))
    radii = [fused_radius_cells(r, cell_size_m) for r in measures.camera_radius_m]
    n_agents = len(radii)
    parts: dict[str, int] = {}
    scratch: dict[str, int] = {}
    details: dict[str, str] = {}

    parts["grid mask"] = 2 * n + 7 * INDEX_BYTES * n_water
    scratch["grid mask"] = 33 * n  # SiteGrid: np.indices and the cell centres (x, y)
    details["grid mask"] = f"{h:,} x {w:,} cells, about {n_water:,} water"

    speeds = sorted(set(measures.cells_per_step))
    parts["move tables"] = len(speeds) * move_table_bytes(n) + MoveTables.stacked_bytes(n, n_agents)
    scratch["move tables"] = MOVE_BUILD_SCRATCH_PER_CELL * n
    details["move tables"] = f"{len(speeds)} speed(s) + {n_agents} boats x {n:,} cells x 8 moves"

    parts["vision discs"], scratch["vision discs"], details["vision discs"] = _discs(n, radii)

    parts["belief"] = (HISTORY * 2 + 2) * (n + 1)
    scratch["belief"] = n + 1  # the per-update view counts

    if measures.dddql:
        triangles = 4 * ((h + 1) * h + w * (w + 1)) if max(h, w) <= DDDQL_MATMUL_SIDE else 0
        parts["policy features"] = DDDQL_FEATURE_BYTES_PER_CELL * n + triangles
    else:
        parts["policy features"] = OTHER_POLICY_BYTES_PER_CELL * n

    if measures.water_paths:
        parts["water path table"], scratch["water path table"] = water_path_table_bytes(n_water)
        details["water path table"] = f"for {n_water:,} water cells"

    n_shore = min(n - n_water, math.ceil(measures.shore_m / cell_size_m))
    inland = measures.inland_m / cell_size_m
    candidates = math.ceil(CANDIDATES_BASE + CANDIDATES_PER_SQRT_INLAND * math.sqrt(inland))
    parts["simulated world"], scratch["simulated world"] = shore_tables_bytes(n, n_shore, candidates)
    details["simulated world"] = (f"trash push-back tables: {n_shore:,} shore cells, "
                                  f"~{candidates} candidates per cell")
    return MemoryEstimate(parts, scratch, details, cell_size_m, (h, w), n_water)


def _discs(n: int, radii: list[float]) -> tuple[int, int, str]:
    """(kept, scratch, detail) of the grid's disc tables and the belief's stacked copy."""
    if not radii:
        return 0, 0, ""
    widest = max(disc_size(r) for r in radii)
    stacked = len(radii) * n * widest * INDEX_BYTES
    kept = sum(disc_table_bytes(n, r) for r in set(radii)) + stacked
    build_one = DISC_BUILD_SCRATCH_PER_ENTRY * n * widest
    # _agent_disc_table pads every table (a copy) and stacks them (another) before astype
    return kept, max(build_one, 2 * stacked), (
        f"{len(radii)} boats x {n:,} cells x {widest:,}-cell disc (radius {max(radii):g} cells)")


# -- the limit ---------------------------------------------------------------------------------
_UNITS = {"": 1, "b": 1, "kb": 10**3, "mb": 10**6, "gb": 10**9, "tb": 10**12,
          "kib": 2**10, "mib": 2**20, "gib": 2**30, "tib": 2**40}


def parse_bytes(text: str) -> int:
    """``'4GiB'``, ``'512 MB'``, ``'3e9'`` -> bytes; ``'0'``/``'off'`` -> 0 (no limit)."""
    raw = text.strip().lower().replace(" ", "")
    if raw in ("off", "none", "no"):
        return 0
    match = re.fullmatch(r"(\d+(?:\.\d*)?(?:e\d+)?)([a-z]*)", raw)
    if match is None or match.group(2) not in _UNITS:
        raise ValueError(f"expected a size such as 2GiB, 512MB or 3000000000, got {text!r}")
    return int(float(match.group(1)) * _UNITS[match.group(2)])


def memory_limit(override: int | str | None = None) -> int:
    """The limit in bytes (0 = none): ``override``, else $TRASHFLEET_SITE_MEMORY_LIMIT, else
    :data:`DEFAULT_MEMORY_LIMIT`."""
    if override is not None:
        return parse_bytes(override) if isinstance(override, str) else int(override)
    env = os.environ.get(MEMORY_LIMIT_ENV)
    if env:
        try:
            return parse_bytes(env)
        except ValueError as exc:
            raise ValueError(f"${MEMORY_LIMIT_ENV}: {exc}") from None
    return DEFAULT_MEMORY_LIMIT


def format_bytes(n: float) -> str:
    """``37.2 GiB``, ``512 MiB``, ``12 KiB``."""
    for unit, size in (("GiB", GIB), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= size:
            value = n / size
            return f"{value:.1f} {unit}" if value < 100 else f"{value:.0f} {unit}"
    return f"{int(n)} B"


# -- what to change ----------------------------------------------------------------------------
_NICE = (1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 8.0)


def _nice_values(low: float, high: float) -> list[float]:
    """Round numbers (1, 1.5, 2, 2.5, 3, 4, 5, 6, 8 x 10^k) in [low, high], ascending."""
    out = []
    for exp in range(-1, 4):
        out += [m * 10**exp for m in _NICE if low <= m * 10**exp <= high]
    return sorted(set(out))


def smallest_cell_size(measures: SiteMeasures, cell_size_m: float, limit: int,
                       largest: float = 500.0) -> float | None:
    """The smallest round cell size above ``cell_size_m`` whose estimate fits, or None."""
    for s in _nice_values(cell_size_m * 1.0001, largest):
        if estimate_memory(measures, s).peak_bytes <= limit:
            return s
    return None


def largest_camera_radius(measures: SiteMeasures, cell_size_m: float, limit: int) -> float | None:
    """The largest round camera radius (m) that, as a cap on every boat, makes the estimate
    fit at ``cell_size_m``; None when no radius of at least 0.1 m does."""
    top = max(measures.camera_radius_m, default=0.0)
    for cap in reversed(_nice_values(0.1, top * 0.9999)):
        capped = replace(measures, camera_radius_m=tuple(min(r, cap) for r in measures.camera_radius_m))
        if estimate_memory(capped, cell_size_m).peak_bytes <= limit:
            return cap
    return None


PER_EPISODE_PARTS = ("belief", "policy features")  # one per episode stepped together


def map_memory(grid: Grid, world: WorldConfig, n_envs: int = 1) -> MemoryEstimate:
    """What evaluating or training on a CSV map takes with ``n_envs`` episodes stepped
    together: the site estimate at one metre per cell (the tables are the same), its
    per-episode parts (belief, policy features) counted once per episode. DDDQL features are
    counted; the sailing-distance table is not (whether one is built depends on the policy)."""
    from scipy.ndimage import binary_dilation, distance_transform_edt

    from .site_grid import camera_reach_m

    mask = grid.mask
    h, w = mask.shape
    land = ~mask
    shore_cells = int((land & binary_dilation(mask)).sum())
    inland = float(distance_transform_edt(land).max()) if land.any() else 0.0
    measures = SiteMeasures(
        bounds_utm=(0.0, 0.0, float(w), float(h)), water_m2=float(mask.sum()),
        shore_m=float(shore_cells), inland_m=inland,
        camera_radius_m=(camera_reach_m(world.scout_radius, 1.0),) * world.n_scouts
        + (camera_reach_m(world.cleaner_radius, 1.0),) * world.n_cleaners,
        cells_per_step=(world.scout_speed,) * world.n_scouts
        + (world.cleaner_speed,) * world.n_cleaners,
        dddql=True)
    estimate = estimate_memory(measures, 1.0)
    parts = {k: v * (n_envs if k in PER_EPISODE_PARTS else 1) for k, v in estimate.parts.items()}
    details = {**estimate.details, **{k: f"x {n_envs} episodes" for k in PER_EPISODE_PARTS}}
    return replace(estimate, parts=parts, details=details)



def map_memory_problem(grid: Grid, world: WorldConfig, n_envs: int,
                       limit: int | None = None) -> str | None:
    """Why ``grid`` is too big to run ``n_envs`` episodes at once within the memory limit
    (:func:`memory_limit`), or None when it fits: checked before any table is built, so a
    huge map is an error instead of the machine running out of memory."""
    limit = memory_limit() if limit is None else limit
    estimate = map_memory(grid, world, n_envs)
    if not limit or estimate.peak_bytes <= limit:
        return None
    part = estimate.largest()
    size = estimate.parts[part] + estimate.scratch.get(part, 0)
    h, w = estimate.shape
    return (f"map {grid.name!r} ({h:,} x {w:,} cells, {n_envs} episodes at once) needs about "
            f"{format_bytes(estimate.peak_bytes)} ({part}: {format_bytes(size)}), over the "
            f"{format_bytes(limit)} limit (${MEMORY_LIMIT_ENV}): use a smaller map, fewer "
            "episodes at once, or raise the limit")
