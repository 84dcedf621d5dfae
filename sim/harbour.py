"""Seedable harbour maps: basins, piers and pontoons, narrow lanes, islands and rough shores.

``generate_harbour(seed, spec)`` draws one :class:`~sim.grid.Grid` from nothing but
``np.random.default_rng(seed)``: the same seed and spec give the same mask and launch cells on
any machine, and no global random state is read or changed. Each map is drawn in one of four
styles (``STYLES``), each with its own random proportions, then turned by one of the 8 symmetries
of the rectangle so that the open water can lie on any side:

* ``port``: a straight quay with rectangular basins (docks) cut into the land, some holding
  slips (rows of piers from the basin head, as in the paper's Scenario B), some narrowed at
  the mouth or joined to the next basin by a narrow lane through the mole; piers from the quay;
  often a breakwater with one entrance; rough natural coasts at the sides and sometimes a far
  coast that closes the bay.
* ``marina``: one or two enclosed basins with rows of pontoons (attached at one end or
  detached, some with finger berths), behind a breakwater with a gap or a narrow entrance
  channel, and a rough outer coast with islands and jetties.
* ``lake``: lakes from a smoothed random field, joined by narrow channels, with islands,
  jetties, pontoons and ragged shores.
* ``canal``: a meandering river with rough banks, a grid of straight canals 1 to 3 cells wide
  through the city on its banks, and docks off the canals.

Rules every map obeys (the tests check them):

* Every water cell is reachable from every other one by the simulator's speed-1 moves
  (``Grid.move_table(1)``): a move of one cell in any of the 8 directions is valid when its
  target is water, including a diagonal step between two land cells that touch at a corner
  (docs/world.md, "Moves and collisions"). So water that is not in the largest 8-connected
  water component is turned into land. (Scouts of speed 2 keep to one parity class of cells
  on every map; that is the world's rule, not the map's.)
* The water is between ``min_water_fraction`` and ``max_water_fraction`` of the map and
  between ``min_water_cells`` and ``max_water_cells`` cells (by default at most
  :data:`sim.water_paths.MAX_WATER_CELLS`, so policies that read sailing distances work).
* ``deploy_cells`` are ``n_deploy`` distinct shore cells close together (a launch area on one
  quay or beach); a shore cell is a water cell with land on at least one of its 4 sides (the
  map edge does not count: a boat is launched from land).

A draw that breaks a rule is thrown away and the map drawn again from the same generator, so
the redraw is as deterministic as the first draw.

The core does no I/O (tests/test_layering.py): this module reads and writes no files.
"""

from __future__ import annotations

from collections.abc import Callable
from itertools import pairwise
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator
from scipy.ndimage import (
    binary_dilation,
    binary_opening,
    distance_transform_edt,
    gaussian_filter,
    gaussian_filter1d,
    label,
    maximum_filter,
)

from .grid import Grid
from .water_paths import MAX_WATER_CELLS

Style = Literal["port", "marina", "lake", "canal"]
STYLES: tuple[Style, ...] = ("port", "marina", "lake", "canal")

# 8-connectivity: the simulator's speed-1 moves (8 directions, only the target is checked)
EIGHT = np.ones((3, 3), bool)

SIZE_LIMITS = (16, 512)
"""Smallest and largest side a spec may ask for: below 16 cells no style has room for its
features; above 512 a map outgrows every table the simulator keeps per cell."""


class HarbourSpec(BaseModel):
    """What kind of harbours to draw; every knob is validated.

    A size is a range ``(low, high)`` of cells, inclusive, or one int for an exact size. The
    feature knobs are multipliers of each style's usual amount: 0 turns the feature off, 2
    doubles it.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    height: tuple[int, int] = Field((30, 160), description="rows, (low, high) inclusive or one int")
    width: tuple[int, int] = Field((30, 160), description="columns, (low, high) inclusive or one int")
    max_aspect: float = Field(2.5, ge=1.0, description="longest side / shortest side, when the ranges allow")
    styles: tuple[Style, ...] = Field(STYLES, min_length=1, description="styles to draw from, uniformly")
    piers: float = Field(1.0, ge=0.0, le=5.0, description="piers, jetties and slips")
    pontoons: float = Field(1.0, ge=0.0, le=5.0, description="pontoon rows and strips")
    islands: float = Field(1.0, ge=0.0, le=5.0, description="islands in open water")
    lanes: float = Field(1.0, ge=0.0, le=5.0, description="narrow lanes 1 to 3 cells wide")
    roughness: float = Field(
        0.5, ge=0.0, le=1.0,
        description="natural shores: 0 smooth, 1 very ragged (each map draws 0.3 to 1.5 times "
                    "it; bigger maps get wider coves)")
    n_deploy: int = Field(16, ge=1, le=64, description="launch cells (at least the largest fleet)")
    min_water_fraction: float = Field(0.25, gt=0.0, lt=1.0)
    max_water_fraction: float = Field(0.85, gt=0.0, le=1.0)
    min_water_cells: int = Field(100, ge=1)
    max_water_cells: int = Field(MAX_WATER_CELLS, ge=1)
    max_attempts: int = Field(64, ge=1, description="draws before giving up on a spec")

    @field_validator("height", "width", mode="before")
    @classmethod
    def _exact_size(cls, value: object) -> object:
        return (value, value) if isinstance(value, int) else value

    @model_validator(mode="after")
    def _check(self) -> HarbourSpec:
        lo_limit, hi_limit = SIZE_LIMITS
        for name in ("height", "width"):
            lo, hi = getattr(self, name)
            if not lo_limit <= lo <= hi <= hi_limit:
                raise ValueError(f"{name} must be (low, high) with {lo_limit} <= low <= high <= "
                                 f"{hi_limit}, got {(lo, hi)}")
        if self.min_water_fraction >= self.max_water_fraction:
            raise ValueError("min_water_fraction must be below max_water_fraction")
        if self.min_water_cells > self.max_water_cells:
            raise ValueError("min_water_cells must not exceed max_water_cells")
        largest = self.height[1] * self.width[1] * self.max_water_fraction
        if self.min_water_cells > largest:
            raise ValueError(f"min_water_cells {self.min_water_cells} cannot fit: the largest map "
                             f"holds at most {int(largest)} water cells")
        return self


class HarbourError(RuntimeError):
    """No acceptable map was drawn within ``max_attempts`` (a spec too tight to satisfy)."""


def generate_harbour(seed: int, spec: HarbourSpec | None = None, name: str | None = None) -> Grid:
    """Draw one harbour map from ``seed``; the same seed and spec give the same grid.

    Args:
        seed: a non-negative int; the only source of randomness.
        spec: what to draw (default ``HarbourSpec()``: 30 to 160 cells a side, all styles).
        name: the grid's name (default ``harbour-<seed>``).
    """
    spec = spec or HarbourSpec()
    if seed < 0:
        raise ValueError(f"seed must be a non-negative int, got {seed}")
    rng = np.random.default_rng(seed)
    for _ in range(spec.max_attempts):
        water = keep_reachable_water(_draw(rng, spec))
        if not _acceptable(water, spec):
            continue
        deploy = _launch_cells(water, rng, spec.n_deploy)
        if deploy is not None:
            return Grid(mask=water, name=name or f"harbour-{seed}", deploy_cells=deploy)
    raise HarbourError(f"no acceptable harbour for seed {seed} in {spec.max_attempts} draws; "
                       f"loosen the spec's water bounds or sizes")


# -- held-out maps ----------------------------------------------------------------------------
TRAIN_SEEDS = range(1_000, 2**32)
"""Map seeds for training (with any spec). Seeds below 1,000 are reserved to evaluation."""

HELDOUT_SEEDS: tuple[int, ...] = tuple(range(12))
"""The held-out maps' seeds, disjoint from :data:`TRAIN_SEEDS`."""

HELDOUT_SIZES: tuple[tuple[int, int], ...] = (
    (30, 30), (40, 56), (62, 46), (56, 72), (72, 64), (90, 110),
    (100, 80), (120, 120), (128, 96), (150, 120), (120, 160), (160, 160),
)
"""(rows, cols) of held-out map i; its style is ``STYLES[i % 4]``, so each style is held out
three times, at sizes from the smallest to the largest."""


def heldout_spec(seed: int) -> HarbourSpec:
    """The spec of held-out seed ``seed``: its exact size and style, other knobs default."""
    return suite_slot_spec(HELDOUT_SEEDS.index(seed))


def suite_slot_spec(i: int) -> HarbourSpec:
    """Slot ``i`` of the held-out design: size ``HELDOUT_SIZES[i]``, style ``STYLES[i % 4]``.
    Other sets drawn to the same design (validation) use it with seeds of their own."""
    rows, cols = HELDOUT_SIZES[i]
    return HarbourSpec(height=rows, width=cols, styles=(STYLES[i % len(STYLES)],))


def heldout_harbours() -> list[Grid]:
    """The fixed held-out set: ``generate_harbour(s, heldout_spec(s))`` for each held-out seed."""
    return [generate_harbour(s, heldout_spec(s)) for s in HELDOUT_SEEDS]


def render_ascii(grid: Grid) -> str:
    """The map as text: ``#`` land, ``.`` water, ``D`` a launch cell (for a quick look)."""
    chars = np.where(grid.mask, ".", "#").astype("<U1")
    if len(grid.deploy_cells):
        chars[grid.deploy_cells[:, 0], grid.deploy_cells[:, 1]] = "D"
    return "\n".join("".join(row) for row in chars)


# -- rules every map obeys ----------------------------------------------------------------------
def keep_reachable_water(water: np.ndarray) -> np.ndarray:
    """(H, W) bool water -> the largest body of water the simulator's speed-1 moves connect
    (8-connected: corners count), everything else land; ties go to the first in row order."""
    labels, n = label(water, structure=EIGHT)
    if n <= 1:
        return water
    sizes = np.bincount(labels.ravel())[1:]
    return labels == int(np.argmax(sizes)) + 1


def shore_cells(water: np.ndarray) -> np.ndarray:
    """(H, W) bool: water cells with land on one of their 4 sides (the map edge is not land)."""
    land = np.pad(~water, 1, constant_values=False)
    beside = land[:-2, 1:-1] | land[2:, 1:-1] | land[1:-1, :-2] | land[1:-1, 2:]
    return water & beside


def _acceptable(water: np.ndarray, spec: HarbourSpec) -> bool:
    n = int(water.sum())
    fraction = n / water.size
    return (spec.min_water_cells <= n <= spec.max_water_cells
            and spec.min_water_fraction <= fraction <= spec.max_water_fraction)


def _launch_cells(water: np.ndarray, rng: np.random.Generator, n: int) -> np.ndarray | None:
    """``n`` shore cells nearest, by speed-1 moves over water, to one shore cell on the mainland.

    The area grows ring by ring over water from its centre, so the cells lie along one stretch
    of shore (both sides of a pier at most), like a launch ramp; None if the map has too few.
    """
    shore = shore_cells(water)
    if shore.sum() < n:
        return None
    centre = _pick(rng, _ramp_sites(water, shore))
    assert centre is not None  # shore has n >= 1 cells, and _ramp_sites keeps at least those
    reached = np.zeros_like(water)
    reached[centre] = True
    ring = reached.copy()
    taken: list[list[int]] = []  # [row, col] of each launch cell, in the order taken
    while ring.any() and len(taken) < n:
        cells = np.argwhere(ring & shore)
        # within a ring, nearest to the centre first (then row, col: a fixed order)
        order = np.lexsort((cells[:, 1], cells[:, 0], ((cells - centre) ** 2).sum(axis=1)))
        taken.extend(cells[order][: n - len(taken)].tolist())
        ring = binary_dilation(reached, structure=EIGHT) & water & ~reached
        reached |= ring
    return np.array(taken, np.int64) if len(taken) == n else None


def _ramp_sites(water: np.ndarray, shore: np.ndarray) -> np.ndarray:
    """Shore cells where a launch ramp may be centred, best kind first that any cell has.

    Best: beside a quay or a beach, that is land at least 3 cells thick (in a 3 x 3 block of
    land, so not a pier, a pontoon or a breakwater) that reaches the map edge (not an island),
    with water at least 3 cells from land close by (not deep in a slip). The conditions are
    dropped, last first, where no shore cell meets them all.
    """
    land = ~water
    labels, _ = label(land)
    border = np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]])
    mainland = np.isin(labels, border[border > 0])
    thick = np.pad(binary_opening(land, structure=EIGHT, border_value=1), 1,
                   constant_values=False)
    beside_thick = thick[:-2, 1:-1] | thick[2:, 1:-1] | thick[1:-1, :-2] | thick[1:-1, 2:]
    near_mainland = binary_dilation(mainland, structure=EIGHT)
    # distance to land or the map edge: a lane along the edge is no open water
    from_land = distance_transform_edt(np.pad(water, 1, constant_values=False))[1:-1, 1:-1]
    open_water = maximum_filter(from_land, size=7) >= 3
    for sites in (shore & beside_thick & near_mainland & open_water,
                  shore & beside_thick & near_mainland, shore & beside_thick):
        if sites.any():
            return sites
    return shore


# -- one draw -----------------------------------------------------------------------------------
def _draw(rng: np.random.Generator, spec: HarbourSpec) -> np.ndarray:
    """A size, a style and a symmetry: (H, W) bool water, not yet checked."""
    h, w = _draw_size(rng, spec)
    style = spec.styles[int(rng.integers(len(spec.styles)))]
    turn = int(rng.integers(8))  # quarter turns (turn % 4), then a mirror image if turn >= 4
    rows, cols = (w, h) if turn % 2 else (h, w)  # an odd number of quarter turns swaps the sides
    # bigger maps get bigger coves: the shore's wander grows with the map's side
    amplitude = 3.0 * spec.roughness * rng.uniform(0.3, 1.5) * (1.0 + min(h, w) / 80)
    water = _BUILDERS[style](rng, rows, cols, spec, amplitude)
    water = np.rot90(water, turn % 4)
    if turn >= 4:
        water = water[:, ::-1]
    return np.ascontiguousarray(water)


def _draw_size(rng: np.random.Generator, spec: HarbourSpec) -> tuple[int, int]:
    h = int(rng.integers(spec.height[0], spec.height[1] + 1))
    lo = max(spec.width[0], int(np.ceil(h / spec.max_aspect)))
    hi = min(spec.width[1], int(np.floor(h * spec.max_aspect)))
    if lo > hi:  # the ranges leave no width within the aspect limit: the ranges win
        lo, hi = spec.width
    return h, int(rng.integers(lo, hi + 1))


def _between(rng: np.random.Generator, lo: float, hi: float) -> int:
    """A uniform int in [lo, hi] (rounded in), or lo where the range is empty (small maps)."""
    lo_i, hi_i = int(np.ceil(lo)), int(np.floor(hi))
    return lo_i if hi_i <= lo_i else int(rng.integers(lo_i, hi_i + 1))


def _amount(rng: np.random.Generator, knob: float, usual: float) -> int:
    """How many of a feature: ``usual`` scaled by the spec's knob and a random 0.5 to 1.5."""
    return round(knob * usual * rng.uniform(0.5, 1.5))


def _chance(rng: np.random.Generator, knob: float, usual: float) -> bool:
    return bool(rng.random() < min(1.0, knob * usual))


# -- shapes -------------------------------------------------------------------------------------
def _noise(rng: np.random.Generator, shape: tuple[int, ...], sigma: float) -> np.ndarray:
    """A smooth random field of unit standard deviation, features about ``sigma`` cells."""
    field = gaussian_filter(rng.standard_normal(shape), sigma, mode="reflect")
    return field / max(float(field.std()), 1e-12)


def _noise1d(rng: np.random.Generator, n: int, sigma: float) -> np.ndarray:
    field = gaussian_filter1d(rng.standard_normal(n), sigma, mode="reflect")
    return field / max(float(field.std()), 1e-12)


def _roughen(water: np.ndarray, rng: np.random.Generator, amplitude: float,
             weight: np.ndarray | None = None) -> np.ndarray:
    """Move the shoreline in and out by up to about ``amplitude`` cells (times ``weight``).

    The signed distance to the shore (positive on water) plus a smooth random field, cut at
    zero: coves and headlands a few cells across (wider on bigger maps) with single-cell
    ragged edges on top. Where ``weight`` is 0 (quays, breakwaters) the shore stays put.
    """
    if amplitude <= 0 or water.all() or not water.any():
        return water
    signed = distance_transform_edt(water) - distance_transform_edt(~water)
    coves = 1.5 + min(water.shape) / 40  # about 2 cells across on a 30-cell map, 5 on 160
    field = 0.75 * _noise(rng, water.shape, coves) + 0.25 * _noise(rng, water.shape, 0.7)
    if weight is not None:
        field = field * weight
    return signed + amplitude * field > 0


def _segment(water: np.ndarray, start: tuple[float, float], end: tuple[float, float],
             width: int, value: bool) -> None:
    """Paint a straight strip ``width`` cells wide from ``start`` to ``end`` (in place).

    The centre line is sampled every half cell, so a one-cell strip is 8-connected: a lane
    the simulator's diagonal moves can sail, or a wall they cannot cross only where it is
    4-connected too (walls here are rectangles, not diagonal segments).
    """
    h, w = water.shape
    n = int(np.ceil(2 * max(abs(end[0] - start[0]), abs(end[1] - start[1])))) + 1
    rows = np.rint(np.linspace(start[0], end[0], n)).astype(np.int64)
    cols = np.rint(np.linspace(start[1], end[1], n)).astype(np.int64)
    low = -((width - 1) // 2)
    for dr in range(low, low + width):
        for dc in range(low, low + width):
            r, c = rows + dr, cols + dc
            inside = (r >= 0) & (r < h) & (c >= 0) & (c < w)
            water[r[inside], c[inside]] = value


def _window_is_water(water: np.ndarray, rows: int, c_lo: int, c_hi: int) -> np.ndarray:
    """(H, W) bool: the window [r, r + rows) x [c + c_lo, c + c_hi) is on the map and all water.

    One summed-area table answers every cell at once.
    """
    h, w = water.shape
    table = np.zeros((h + 1, w + 1), np.int64)
    table[1:, 1:] = water.cumsum(axis=0).cumsum(axis=1)
    r0 = np.arange(h)[:, None]
    c = np.arange(w)[None, :]
    r1, c0, c1 = r0 + rows, c + c_lo, c + c_hi
    inside = (r1 <= h) & (c0 >= 0) & (c1 <= w)
    r1, c0, c1 = np.minimum(r1, h), np.clip(c0, 0, w), np.clip(c1, 0, w)
    total = table[r1, c1] - table[r0, c1] - table[r1, c0] + table[r0, c0]
    return inside & (total == rows * (c_hi - c_lo))


def _shore_above(water: np.ndarray) -> np.ndarray:
    """(H, W) bool: water cells with land right above them (row - 1)."""
    out = np.zeros_like(water)
    out[1:] = water[1:] & ~water[:-1]
    return out


def _pick(rng: np.random.Generator, ok: np.ndarray) -> tuple[int, int] | None:
    cells = np.argwhere(ok)
    if len(cells) == 0:
        return None
    r, c = cells[rng.integers(len(cells))]
    return int(r), int(c)


# -- features, each added in place --------------------------------------------------------------
# A feature is drawn as if the shore were above it (land at row - 1, water below); turning the
# map by np.rot90 first (a view: writes go to the map) gives the other three directions.
ALL_SIDES = (0, 1, 2, 3)


def _add_piers(water: np.ndarray, rng: np.random.Generator, count: int,
               length: tuple[int, int], sides: tuple[int, ...] = ALL_SIDES) -> None:
    """Piers and jetties: strips 1 or 2 cells wide from a shore into open water, some with a
    T head; each keeps 3 cells of water on both sides when it is placed."""
    for _ in range(count):
        turned = np.rot90(water, sides[int(rng.integers(len(sides)))])
        n = _between(rng, *length)
        wide = 1 + int(rng.random() < 0.3)
        spot = _pick(rng, _shore_above(turned) & _window_is_water(turned, n + 2, -3, wide + 3))
        if spot is None:
            continue
        r, c = spot
        turned[r : r + n, c : c + wide] = False
        if n >= 4 and rng.random() < 0.3:
            turned[r + n - 1, c - 2 : c + wide + 2] = False


def _add_pontoons(water: np.ndarray, rng: np.random.Generator, count: int,
                  length: tuple[int, int], sides: tuple[int, ...] = ALL_SIDES) -> None:
    """Pontoons: strips 1 cell wide parallel to a shore 1 or 2 cells off it, either
    detached or attached at one end by a gangway."""
    for _ in range(count):
        turned = np.rot90(water, sides[int(rng.integers(len(sides)))])
        n = _between(rng, *length)
        gap = 1 + int(rng.random() < 0.5)
        spot = _pick(rng, _shore_above(turned) & _window_is_water(turned, gap + 3, -2, n + 2))
        if spot is None:
            continue
        r, c = spot
        turned[r + gap, c : c + n] = False
        if rng.random() < 0.5:
            turned[r : r + gap, c] = False  # the gangway, at the end that touches the shore


def _add_islands(water: np.ndarray, rng: np.random.Generator, count: int, radius: float) -> None:
    """Islands: ragged ellipses of land, each at least 2 cells of water from any shore or the
    map edge when it is placed (so one island alone never cuts the water in two)."""
    h, w = water.shape
    for _ in range(count):
        a, b = rng.uniform(1.0, max(radius, 1.0), size=2)
        angle = rng.uniform(0.0, np.pi)
        reach = int(np.ceil(max(a, b))) + 1
        depth = distance_transform_edt(water)
        depth[: reach + 2], depth[h - reach - 2 :] = 0, 0
        depth[:, : reach + 2], depth[:, w - reach - 2 :] = 0, 0
        spot = _pick(rng, depth > reach + 2)
        if spot is None:
            continue
        r, c = spot
        dr, dc = np.mgrid[-reach : reach + 1, -reach : reach + 1]
        u = dr * np.cos(angle) + dc * np.sin(angle)
        v = -dr * np.sin(angle) + dc * np.cos(angle)
        blob = (u / a) ** 2 + (v / b) ** 2 + 0.4 * rng.uniform(-1, 1, dr.shape) < 1
        blob[reach, reach] = True
        water[r - reach : r + reach + 1, c - reach : c + reach + 1] &= ~blob


def _pontoon_rows(water: np.ndarray, rng: np.random.Generator, top: int, bottom: int,
                  c0: int, c1: int, knob: float) -> None:
    """Rows of pontoons across the basin [top, bottom) x [c0, c1), parallel to its head.

    Each row is attached to the left or right wall or detached, some with finger berths on
    one side; the last row keeps 2 rows of water before ``bottom`` (the basin's way out).
    """
    spacing = _between(rng, 3, 6)
    layout = int(rng.integers(3))  # 0: all attached left, 1: alternate sides, 2: detached
    fingers = spacing >= 4 and rng.random() < 0.5
    row, k = top + _between(rng, 2, 4), 0
    while row <= bottom - 3 and c1 - c0 >= 8:
        if rng.random() < min(1.0, 0.85 * knob):
            free = _between(rng, 2, max(2.0, (c1 - c0) / 3))  # water at the open end(s)
            if layout == 2:
                a, b = c0 + _between(rng, 2, 3), c1 - free
            elif layout == 1 and k % 2:
                a, b = c0 + free, c1
            else:
                a, b = c0, c1 - free
            water[row, a:b] = False
            if fingers:
                water[row + 1, a + 1 : b - 1 : _between(rng, 2, 3)] = False
        row, k = row + spacing, k + 1


def _slips(water: np.ndarray, rng: np.random.Generator, top: int, bottom: int,
           c0: int, c1: int) -> None:
    """A comb of piers hanging from the basin head: slips 2 to 4 cells wide between them,
    with at least 2 rows of open water left before the basin mouth at ``bottom``."""
    length = _between(rng, 0.4 * (bottom - top), min(0.8 * (bottom - top), bottom - top - 2))
    if length < 2:
        return
    wide, slip = _between(rng, 1, 2), _between(rng, 2, 4)
    col = c0 + slip
    while col + wide <= c1 - slip:
        water[top : top + length, col : col + wide] = False
        col += wide + slip


def _connect_bodies(water: np.ndarray, rng: np.random.Generator, knob: float) -> None:
    """Join bodies of water to the largest by straight lanes 1 to 3 cells wide (in place).

    Each lane runs between the two nearest cells; a body left out (by chance, or with the
    lanes knob at 0) is dropped later by the reachability rule.
    """
    labels, n = label(water, structure=EIGHT)
    if n <= 1:
        return
    sizes = np.bincount(labels.ravel())[1:]
    main = int(np.argmax(sizes)) + 1
    dist, (near_r, near_c) = distance_transform_edt(labels != main, return_indices=True)
    for k in range(1, n + 1):
        if k == main or sizes[k - 1] < 12 or not _chance(rng, knob, 0.8):
            continue
        flat = int(np.argmin(np.where(labels == k, dist, np.inf)))
        r, c = divmod(flat, water.shape[1])
        _segment(water, (r, c), (near_r[r, c], near_c[r, c]), _between(rng, 1, 3), True)


# -- styles: (rng, rows, cols, spec, shore amplitude) -> water, open side at the bottom ---------
def _port(rng: np.random.Generator, h: int, w: int, spec: HarbourSpec, amp: float) -> np.ndarray:
    water = np.zeros((h, w), bool)
    quay = _between(rng, 0.3 * h, 0.5 * h)
    water[quay:] = True
    left = _between(rng, 1, w / 5) if rng.random() < 0.75 else 0
    right = _between(rng, 1, w / 5) if rng.random() < 0.75 else 0
    water[:, :left] = False
    water[:, w - right :] = False
    if rng.random() < 0.5:  # a far coast: the harbour is a bay, not open to the sea
        water[h - _between(rng, 0.1 * (h - quay), 0.3 * (h - quay)) :] = False
    # the quay stays straight; the coast grows ragged from 3 rows below it
    weight = np.clip((np.arange(h)[:, None] - quay - 2) / 4.0, 0.0, 1.0)
    water = _roughen(water, rng, amp, weight)

    basins: list[tuple[int, int, int]] = []  # (top row, first col, end col)
    col = left + _between(rng, 1, 4)
    while quay - 2 >= 5:
        span = min(_between(rng, 5, 16), w - right - 2 - col)
        if span < 5:
            break
        if rng.random() < 0.8:
            depth = _between(rng, (quay - 2) / 2, quay - 2)
            water[quay - depth : quay, col : col + span] = True
            basins.append((quay - depth, col, col + span))
        col += span + _between(rng, 2, 6)
    for top, c0, c1 in basins:
        kind = rng.random()
        if kind < min(0.45, 0.45 * spec.piers):
            _slips(water, rng, top, quay, c0, c1)
        elif kind < 0.45 + min(0.3, 0.3 * spec.pontoons):
            _pontoon_rows(water, rng, top, quay, c0, c1, spec.pontoons)
        elif c1 - c0 >= 7 and rng.random() < 0.5:  # mole heads narrow the mouth
            mouth = _between(rng, 3, c1 - c0 - 4)
            head = _between(rng, 1, c1 - c0 - mouth - 1)
            water[quay - 2 : quay, c0 : c0 + head] = False
            water[quay - 2 : quay, c0 + head + mouth : c1] = False
    for (top_a, _, end_a), (top_b, start_b, _) in pairwise(basins):
        if _chance(rng, spec.lanes, 0.4):  # a narrow lane through the mole between two basins
            wide = _between(rng, 1, 3)
            row = _between(rng, max(top_a, top_b) + 1, quay - 3 - wide)
            water[row : row + wide, end_a:start_b] = True

    open_rows = h - quay
    _add_piers(water, rng, _amount(rng, spec.piers, w / 25), (3, max(3, open_rows // 3)), (0,))
    if rng.random() < 0.65 and open_rows >= 12:
        row = quay + _between(rng, 0.45 * open_rows, 0.75 * open_rows)
        thick, gap = _between(rng, 1, 2), _between(rng, 4, 10)
        start = _between(rng, left + 2, w - right - gap - 2)
        water[row : row + thick, :] = False
        water[row : row + thick, start : start + gap] = True
    _add_islands(water, rng, _amount(rng, spec.islands, h * w / 8000), 1 + 0.05 * min(h, w))
    return water


def _marina(rng: np.random.Generator, h: int, w: int, spec: HarbourSpec, amp: float) -> np.ndarray:
    water = np.zeros((h, w), bool)
    channel = _chance(rng, spec.lanes, 0.35)  # a narrow entrance channel through a land band
    thick = _between(rng, 3, 6) if channel else _between(rng, 1, 2)
    sea = _between(rng, 0.15 * h, 0.3 * h)
    bottom = h - sea - thick  # the basin ends here, then the breakwater, then the sea
    top = _between(rng, 1, h / 5)
    c0 = _between(rng, 1, w / 5)
    c1 = w - _between(rng, 1, w / 5)
    water[top:bottom, c0:c1] = True
    water[bottom + thick :] = True
    for side in (slice(0, _between(rng, 1, w / 5)), slice(w - _between(rng, 1, w / 5), w)):
        if rng.random() < 0.6:  # a natural coast beside the sea
            water[bottom + thick :, side] = False
    # natural shores on the sea and, gently, on the basin's walls; the breakwater stays straight
    rows = np.arange(h)[:, None]
    weight = np.where(rows < bottom, 0.4, 1.0) * (np.abs(rows - bottom - thick / 2) > thick / 2 + 2)
    water = _roughen(water, rng, amp, weight)

    parts = [(c0, c1)]
    if c1 - c0 >= 30 and rng.random() < 0.4:  # two basins side by side, a mole between
        mole = _between(rng, 2, 5)
        split = _between(rng, c0 + 12, c1 - 12 - mole)
        water[:bottom, split : split + mole] = False
        parts = [(c0, split), (split + mole, c1)]
        if _chance(rng, spec.lanes, 0.5):
            wide = _between(rng, 1, 3)
            row = _between(rng, top + 2, bottom - 2 - wide)
            water[row : row + wide, split : split + mole] = True
    for a, b in parts:
        gap = _between(rng, 1, 3) if channel else _between(rng, 3, 7)
        start = _between(rng, a + 1, b - gap - 1)
        water[bottom : bottom + thick, start : start + gap] = True
        # berths in part of the basin: pontoon rows parallel to the head, or a comb from it
        end = top + _between(rng, 0.5 * (bottom - top), bottom - top)
        if rng.random() < 0.7:
            _pontoon_rows(water, rng, top, end, a, b, spec.pontoons)
        elif _chance(rng, spec.piers, 1.0):
            _slips(water, rng, top, end, a, b)

    _add_piers(water, rng, _amount(rng, spec.piers, w / 30), (2, max(2, sea // 2)))
    _add_islands(water, rng, _amount(rng, spec.islands, h * w / 6000), 1 + 0.04 * min(h, w))
    return water


def _lake(rng: np.random.Generator, h: int, w: int, spec: HarbourSpec, amp: float) -> np.ndarray:
    field = _noise(rng, (h, w), min(h, w) / rng.uniform(5.0, 9.0))
    # land towards the map edge, so that most lakes have a shore all round
    r = np.linspace(-1.0, 1.0, h)[:, None]
    c = np.linspace(-1.0, 1.0, w)[None, :]
    field -= rng.uniform(0.5, 2.5) * np.maximum(np.abs(r), np.abs(c)) ** 4
    share = min(rng.uniform(0.35, 0.65), 0.95 * spec.max_water_cells / (h * w))
    water = field > np.quantile(field, 1.0 - share)
    water = _roughen(water, rng, amp)
    _connect_bodies(water, rng, spec.lanes)
    _add_islands(water, rng, _amount(rng, spec.islands, 3 + h * w / 3000), 1 + 0.06 * min(h, w))
    _add_piers(water, rng, _amount(rng, spec.piers, 1 + h * w / 5000), (2, 6))
    _add_pontoons(water, rng, _amount(rng, spec.pontoons, h * w / 8000), (4, 12))
    return water


def _canal(rng: np.random.Generator, h: int, w: int, spec: HarbourSpec, amp: float) -> np.ndarray:
    # the river: a meandering band across the map, its width wandering too
    centre = h * rng.uniform(0.35, 0.65) + 0.12 * h * _noise1d(rng, w, w / 6)
    half = h * rng.uniform(0.06, 0.12) * (1.0 + 0.3 * _noise1d(rng, w, w / 8))
    half = np.maximum(half, 1.5)
    water = np.abs(np.arange(h)[:, None] - centre[None, :]) <= half[None, :]
    water = _roughen(water, rng, amp)

    # the city's canals: straight, 1 to 3 cells wide, crossing the blocks on both banks
    canals = np.zeros_like(water)
    for axis in (0, 1):
        n_lines = water.shape[1 - axis]
        along = water.shape[axis]
        pos = _between(rng, 3, 10)
        while pos < n_lines - 2:
            if _chance(rng, spec.lanes, 0.7):
                wide = _between(rng, 1, 3)
                start = _between(rng, 0, along / 3) if rng.random() < 0.5 else 0
                end = along - (_between(rng, 0, along / 3) if rng.random() < 0.5 else 0)
                if axis == 0:
                    canals[start:end, pos : pos + wide] = True
                else:
                    canals[pos : pos + wide, start:end] = True
            pos += _between(rng, 8, 16)
    water |= canals
    # docks off the canals: rectangles round a canal cell
    for _ in range(_amount(rng, 1.0, 1 + h * w / 2500)):
        spot = _pick(rng, canals & ~binary_dilation(water & ~canals, iterations=2))
        if spot is None:
            break
        r, c = spot
        dh, dw = _between(rng, 5, 14), _between(rng, 5, 14)
        r0, c0 = max(0, r - _between(rng, 0, dh)), max(0, c - _between(rng, 0, dw))
        water[r0 : r0 + dh, c0 : c0 + dw] = True
        if dh >= 8 and dw >= 8:
            _pontoon_rows(water, rng, r0, min(h, r0 + dh), c0, min(w, c0 + dw), spec.pontoons)
    _add_piers(water, rng, _amount(rng, spec.piers, w / 20), (2, 5))
    _add_pontoons(water, rng, _amount(rng, spec.pontoons, w / 40), (4, 10))
    _add_islands(water, rng, _amount(rng, spec.islands, 1), 1 + 0.04 * min(h, w))
    return water


_BUILDERS: dict[str, Callable[[np.random.Generator, int, int, HarbourSpec, float], np.ndarray]] = {
    "port": _port,
    "marina": _marina,
    "lake": _lake,
    "canal": _canal,
}
