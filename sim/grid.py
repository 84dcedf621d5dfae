"""The water grid: navigable mask, move tables, vision discs and map loading.

Cells are (row, col); a cell's flat index is ``row * W + col``. Every table here is
computed once per grid so that the batched env only gathers from it in the hot path.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
from scipy.ndimage import distance_transform_edt

from .water_paths import water_index, water_path_table

# Action k points at angle k*pi/4 with 0 = +row, 2 = +col, 4 = -row, 6 = -col.
N_ACTIONS = 8
ACTION_DELTAS = np.array(
    [(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)], dtype=np.int64
)
STAY = -1  # the internal "no move" chosen when an agent has no valid move


class MapError(ValueError):
    """A map file or mask that cannot be used as a grid."""


@dataclass(frozen=True, eq=False)
class Grid:
    """A navigable 0/1 mask with the lookup tables the simulator and policies share.

    Attributes:
        mask: (H, W) bool, True where a vehicle may sail.
        name: a label for reports.
        deploy_cells: (n, 2) int start cells; at reset agents get a random subset/permutation.
        closed_moves: (K, 3) int (flat cell, speed, action): moves the mask allows that the
            water's true shape does not (a pier thinner than a cell between two water cells,
            a corner of land a diagonal cuts); no move table offers them.
    """

    mask: np.ndarray
    name: str = "grid"
    deploy_cells: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    closed_moves: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.int64))

    def __post_init__(self) -> None:
        mask = np.asarray(self.mask).astype(bool)
        if mask.ndim != 2 or mask.shape[0] < 2 or mask.shape[1] < 2:
            raise MapError(f"map must be a 2-D array of at least 2x2 cells, got shape {mask.shape}")
        if not mask.any():
            raise MapError(f"map '{self.name}' has no water cells (expected some cells = 1)")
        mask.setflags(write=False)
        object.__setattr__(self, "mask", mask)
        deploy = np.asarray(self.deploy_cells, dtype=np.int64).reshape(-1, 2)
        for r, c in deploy:
            if not (0 <= r < mask.shape[0] and 0 <= c < mask.shape[1]) or not mask[r, c]:
                raise MapError(f"deployment cell ({r}, {c}) of '{self.name}' is not a water cell")
        object.__setattr__(self, "deploy_cells", deploy)
        closed = np.asarray(self.closed_moves, dtype=np.int64).reshape(-1, 3)
        bad = (closed[:, 0] < 0) | (closed[:, 0] >= mask.size) | (closed[:, 1] < 1) \
            | (closed[:, 2] < 0) | (closed[:, 2] >= N_ACTIONS)
        if bad.any():
            raise MapError(f"closed move {closed[bad][0].tolist()} of '{self.name}': expected "
                           f"(flat cell < {mask.size}, speed >= 1, action < {N_ACTIONS})")
        closed.setflags(write=False)
        object.__setattr__(self, "closed_moves", closed)

    # -- shape -----------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        return self.mask.shape  # type: ignore[return-value]

    @property
    def n_cells(self) -> int:
        return self.mask.size

    @cached_property
    def water_flat(self) -> np.ndarray:
        """Flat indices of the water cells."""
        return np.flatnonzero(self.mask)

    @cached_property
    def water_cells(self) -> np.ndarray:
        """(n_water, 2) (row, col) of the water cells."""
        return np.argwhere(self.mask)

    @cached_property
    def mask_flat(self) -> np.ndarray:
        return self.mask.ravel()

    def cell_of(self, flat: np.ndarray) -> np.ndarray:
        """(…,) flat indices -> (…, 2) (row, col)."""
        flat = np.asarray(flat)
        return np.stack(np.divmod(flat, self.shape[1]), axis=-1)

    def flat_of(self, cells: np.ndarray) -> np.ndarray:
        """(…, 2) (row, col) -> (…,) flat indices."""
        cells = np.asarray(cells)
        return cells[..., 0] * self.shape[1] + cells[..., 1]

    # -- moves -----------------------------------------------------------------------------
    def move_table(self, speed: int, hop_over_land: bool = False) -> np.ndarray:
        """(n_cells, 8) flat target of each action, or -1 where the move is invalid.

        A move of ``speed`` cells is valid when every cell it passes over and its target are
        water and on the map (a scout cannot hop over a strip of land) and it is not one of
        ``closed_moves``; with ``hop_over_land`` (the authors' code) only the target must be
        water and on the map.
        """
        cache = self.__dict__.setdefault("_move_cache", {})
        key = (speed, hop_over_land and speed > 1)
        if key not in cache:
            table = _build_move_table(self.mask, speed, hop_over_land)
            closed = self.closed_moves[self.closed_moves[:, 1] == speed]
            table[closed[:, 0], closed[:, 2]] = -1
            cache[key] = table
        return cache[key]

    # -- vision ------------------------------------------------------------------------------
    def disc_offsets(self, radius: float) -> np.ndarray:
        """(D, 2) offsets of the inclusive Euclidean disc dr^2 + dc^2 <= r^2."""
        r = int(np.floor(radius))
        d = np.arange(-r, r + 1)
        dr, dc = np.meshgrid(d, d, indexing="ij")
        keep = dr**2 + dc**2 <= radius**2
        return np.stack([dr[keep], dc[keep]], axis=1)

    def disc_table(self, radius: float) -> np.ndarray:
        """(n_cells, D) flat indices of each cell's disc, padded with ``n_cells`` (a sentinel).

        Discs see through land and include land cells; only off-map cells are padding.
        """
        cache = self.__dict__.setdefault("_disc_cache", {})
        key = float(radius)
        if key not in cache:
            cache[key] = _build_disc_table(self.shape, self.disc_offsets(radius))
        return cache[key]

    # -- trash push-back -----------------------------------------------------------------------
    @cached_property
    def shore_candidates(self) -> np.ndarray:
        """(n_cells, C) flat water cells that may be nearest to a point in each cell (pad -1).

        For a point inside land cell L the nearest water centre is within d(L) + sqrt(2) of L's
        centre, d(L) being L's own nearest-water distance; so these candidates make the search
        exact while staying tiny.
        """
        return _build_shore_candidates(self.mask, self.water_cells)

    @cached_property
    def shore_candidate_coords(self) -> np.ndarray:
        """(n_cells, C, 2) float (row, col) of ``shore_candidates``; padding lies far off-map."""
        cand = self.shore_candidates
        rc = np.stack(np.divmod(np.maximum(cand, 0), self.shape[1]), axis=-1).astype(float)
        rc[cand < 0] = 1e6
        return rc

    @cached_property
    def shore_candidate_count(self) -> np.ndarray:
        """(n_cells,) how many candidates each cell has (most shore cells have a handful)."""
        return (self.shore_candidates >= 0).sum(axis=1)

    @cached_property
    def cell_coords(self) -> np.ndarray:
        """(n_cells, 2) float (row, col) of every flat cell's centre (Fortran order: the rows
        and the columns are each one contiguous column to gather from)."""
        rc = np.stack(np.divmod(np.arange(self.n_cells), self.shape[1]), axis=-1).astype(float)
        return np.asfortranarray(rc)

    @cached_property
    def shore_lookup(self) -> tuple[np.ndarray, np.ndarray]:
        """(row of each flat cell in the table, (rows, S * S) table of nearest water cells).

        A shore cell's square [r-0.5, r+0.5] x [c-0.5, c+0.5] is cut into S x S sub-squares
        (column i * S + j); where one water centre is strictly nearest at all four corners it
        is nearest on the whole sub-square (Voronoi regions are convex), so a push-back there
        is one lookup. Sub-squares on a Voronoi edge hold -1, as does row 0, which every cell
        without a table shares (water, and land far from the shore that only reset reaches);
        those are searched exactly.
        """
        return _build_shore_lookup(self)

    @cached_property
    def distance_to_water(self) -> np.ndarray:
        """(H, W) Euclidean distance from each cell centre to the nearest water centre."""
        return distance_transform_edt(~self.mask)

    @cached_property
    def water_paths(self) -> tuple[np.ndarray, np.ndarray]:
        """Sailing distances: the (n_water, n_water) float16 shortest speed-1 path lengths
        over water and the (H*W + 1,) water index of each flat cell (-1 for land and the
        belief's sentinel column); see :mod:`sim.water_paths`."""
        step_lengths = np.hypot(*ACTION_DELTAS.T.astype(float))
        index = water_index(self.n_cells, self.water_flat)
        return water_path_table(self.move_table(1), self.water_flat, index, step_lengths), index


# -- sizes (for estimating a site's memory before any table is built) -------------------------
INDEX_BYTES = np.dtype(np.int64).itemsize  # move and disc tables hold int64 flat indices
# _build_move_table's scratch beside the table: rows, cols, r, c (int64) and a few bool masks
MOVE_BUILD_SCRATCH_PER_CELL = 4 * INDEX_BYTES + 4
# _build_disc_table's scratch beside the table, per (cell, disc offset): r, c, r*w + c (int64)
# and the inside mask, all alive when np.where makes the table
DISC_BUILD_SCRATCH_PER_ENTRY = 3 * INDEX_BYTES + 1


def move_table_bytes(n_cells: int) -> int:
    """Bytes of one :meth:`Grid.move_table` (one per distinct speed, kept by the grid)."""
    return n_cells * N_ACTIONS * INDEX_BYTES


def disc_size(radius: float) -> int:
    """How many offsets :meth:`Grid.disc_offsets` has for ``radius``, counted per row in O(r)
    instead of building the (2r + 1)^2 square (a 1000-cell radius would take 64 MB)."""
    r = int(np.floor(radius))
    dr = np.arange(-r, r + 1)
    half = np.floor(np.sqrt(np.maximum(radius**2 - dr**2, 0.0))).astype(np.int64)
    # sqrt may round a perfect square down or up by one ulp: settle each row on integers
    half += ((half + 1) ** 2 + dr**2 <= radius**2).astype(np.int64)
    half -= (half**2 + dr**2 > radius**2).astype(np.int64)
    return int((2 * half + 1).sum())


def disc_table_bytes(n_cells: int, radius: float) -> int:
    """Bytes of one :meth:`Grid.disc_table` (one per distinct radius, kept by the grid)."""
    return n_cells * disc_size(radius) * INDEX_BYTES


def _build_move_table(mask: np.ndarray, speed: int, hop_over_land: bool = False) -> np.ndarray:
    h, w = mask.shape
    rows, cols = np.divmod(np.arange(h * w), w)
    table = np.full((h * w, N_ACTIONS), -1, dtype=np.int64)
    for a, (dr, dc) in enumerate(ACTION_DELTAS):
        ok = mask.ravel().copy()
        for step in (speed,) if hop_over_land else range(1, speed + 1):
            r, c = rows + dr * step, cols + dc * step
            inside = (r >= 0) & (r < h) & (c >= 0) & (c < w)
            ok &= inside
            ok[inside] &= mask[r[inside], c[inside]]
        r, c = rows + dr * speed, cols + dc * speed
        table[ok, a] = r[ok] * w + c[ok]
    return table


def _build_disc_table(shape: tuple[int, int], offsets: np.ndarray) -> np.ndarray:
    h, w = shape
    rows, cols = np.divmod(np.arange(h * w), w)
    r = rows[:, None] + offsets[None, :, 0]
    c = cols[:, None] + offsets[None, :, 1]
    inside = (r >= 0) & (r < h) & (c >= 0) & (c < w)
    return np.where(inside, r * w + c, h * w)


def _build_shore_candidates(mask: np.ndarray, water_cells: np.ndarray) -> np.ndarray:
    from scipy.spatial import cKDTree

    h, w = mask.shape
    cells = np.argwhere(np.ones_like(mask, dtype=bool)).astype(float)
    tree = cKDTree(water_cells.astype(float))
    nearest, _ = tree.query(cells)
    # Every point of a cell's square is within nearest + sqrt(2)/2 of that nearest centre, so
    # only water centres whose distance to the square is below that bound can ever win.
    bound = nearest + np.sqrt(0.5) + 1e-9
    groups = tree.query_ball_point(cells, bound + np.sqrt(0.5))
    water_flat = water_cells[:, 0] * w + water_cells[:, 1]
    kept = []
    for i, g in enumerate(groups):
        g = np.sort(np.asarray(g, dtype=np.int64))
        gap = np.maximum(np.abs(water_cells[g] - cells[i]) - 0.5, 0.0)
        kept.append(water_flat[g[np.hypot(gap[:, 0], gap[:, 1]) <= bound[i]]])
    out = np.full((h * w, max(len(k) for k in kept)), -1, dtype=np.int64)
    for i, k in enumerate(kept):
        out[i, : len(k)] = k
    return out


SHORE_LOOKUP_SIDE = 32  # sub-squares per cell side: ~95% of stranded points need no search
SHORE_LOOKUP_REACH = 1.5  # land cells next to water get a table: a drift step strands items there
# A corner counts as strictly nearest only with this margin (distance), so a point a
# rounding error outside its sub-square still has the same nearest centre.
SHORE_LOOKUP_MARGIN = 1e-6
# _build_shore_candidates keeps Python lists for every cell until the table is filled: a
# list and an array per cell (~150 B) plus ~24 B per candidate (measured: 156 MiB at
# 165,242 cells of 38 candidates)
SHORE_CANDIDATE_SCRATCH = (150, 24)


def shore_tables_bytes(n_cells: int, n_shore: int, candidates: int,
                       side: int = SHORE_LOOKUP_SIDE) -> tuple[int, int]:
    """(kept, largest build scratch) bytes of the push-back tables a drifting-trash world
    builds on first use: ``distance_to_water``, ``cell_coords``, ``shore_lookup``,
    ``shore_candidates`` with its coordinates and counts.

    Args:
        n_cells: H * W.
        n_shore: land cells within SHORE_LOOKUP_REACH of water (the lookup's rows).
        candidates: width of ``shore_candidates`` (the most candidates of any cell; it grows
            with how far inland a cell of the grid lies).
    """
    float_bytes = np.dtype(float).itemsize
    kept = n_cells * float_bytes * (1 + 2)  # distance_to_water, cell_coords
    kept += n_cells * INDEX_BYTES + (n_shore + 1) * side * side * 4  # shore_lookup
    kept += n_cells * (candidates * (INDEX_BYTES + 2 * float_bytes) + INDEX_BYTES)
    corners = n_shore * (side + 1) ** 2
    lookup_scratch = corners * (2 * float_bytes + 2 * float_bytes + 2 * INDEX_BYTES + INDEX_BYTES)
    per_cell, per_candidate = SHORE_CANDIDATE_SCRATCH
    candidate_scratch = n_cells * (per_cell + per_candidate * candidates)
    return kept, max(lookup_scratch, candidate_scratch)


def _build_shore_lookup(grid: Grid, side: int = SHORE_LOOKUP_SIDE) -> tuple[np.ndarray, np.ndarray]:
    from scipy.spatial import cKDTree

    distance = grid.distance_to_water.ravel()
    shore = np.flatnonzero((distance > 0) & (distance <= SHORE_LOOKUP_REACH))
    row_of = np.zeros(grid.n_cells, np.int64)
    row_of[shore] = np.arange(1, len(shore) + 1)
    table = np.full((len(shore) + 1, side * side), -1, dtype=np.int32)
    if len(shore) == 0 or len(grid.water_flat) < 2:
        return row_of, table
    ticks = np.linspace(-0.5, 0.5, side + 1)
    corner = np.stack(np.meshgrid(ticks, ticks, indexing="ij"), axis=-1).reshape(-1, 2)
    pts = (grid.cell_coords[shore][:, None, :] + corner[None]).reshape(-1, 2)
    dist, idx = cKDTree(grid.water_cells.astype(float)).query(pts, k=2)
    strict = dist[:, 1] - dist[:, 0] > SHORE_LOOKUP_MARGIN
    winner = np.where(strict, idx[:, 0], -1).reshape(len(shore), side + 1, side + 1)
    top_left = winner[:, :-1, :-1]
    same = (top_left >= 0) & (top_left == winner[:, 1:, :-1])
    same &= (top_left == winner[:, :-1, 1:]) & (top_left == winner[:, 1:, 1:])
    table[1:] = np.where(same, grid.water_flat[np.maximum(top_left, 0)], -1).reshape(len(shore), -1)
    return row_of, table


def load_grid(path: str | Path, name: str | None = None) -> Grid:
    """Load a 0/1 CSV map (1 = water); reads a YAML sidecar of the same stem if present
    (:func:`save_grid` writes both).

    The sidecar may hold ``name``, ``deploy`` (a list of [row, col]) and ``closed_moves`` (a
    list of [flat cell, speed, action], see :class:`Grid`).
    """
    path = Path(path)
    if not path.is_file():
        raise MapError(f"map file {path} does not exist (expected a 0/1 CSV, 1 = water)")
    try:
        with warnings.catch_warnings():  # an empty file is our error below, not a warning
            warnings.simplefilter("ignore", UserWarning)
            raw = np.loadtxt(path, delimiter=",", ndmin=2)
    except ValueError as exc:
        raise MapError(f"map file {path} is not a comma-separated grid of 0/1: {exc}") from None
    if raw.size == 0:
        raise MapError(f"map file {path} is empty (expected rows of comma-separated 0/1)")
    bad = ~np.isin(raw, (0, 1))
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise MapError(f"map file {path}: cell (row {r}, col {c}) is {float(raw[r, c]):g}; "
                       "expected 0 (land) or 1 (water)")
    sidecar_name, deploy, closed = _read_sidecar(path.with_suffix(".yaml"))
    label = name or sidecar_name or path.stem
    return Grid(mask=raw.astype(bool), name=label, deploy_cells=deploy, closed_moves=closed)


def _read_sidecar(sidecar: Path) -> tuple[str | None, np.ndarray, np.ndarray]:
    """(name or None, deployment cells, closed moves) from a map's YAML sidecar, if any."""
    deploy, closed = np.zeros((0, 2), np.int64), np.zeros((0, 3), np.int64)
    if not sidecar.is_file():
        return None, deploy, closed
    import yaml

    try:
        meta = yaml.safe_load(sidecar.read_text()) or {}
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        reason = " ".join(str(exc).split())  # yaml's message spans lines: keep the error one
        raise MapError(f"map sidecar {sidecar} is not readable YAML: {reason}") from None
    if not isinstance(meta, dict):
        raise MapError(f"map sidecar {sidecar}: expected a mapping (name, deploy), "
                       f"got {type(meta).__name__}")
    deploy = _integer_rows(meta, "deploy", deploy, sidecar, "[row, col] cells")
    closed = _integer_rows(meta, "closed_moves", closed, sidecar, "[flat cell, speed, action]")
    return (str(meta["name"]) if "name" in meta else None), deploy, closed


def _integer_rows(meta: dict, key: str, default: np.ndarray, sidecar: Path, rows: str) -> np.ndarray:
    """``meta[key]`` as an (n, width) int64 array like ``default``; MapError naming the file and
    the key for anything else (a fraction too: it would silently name another cell)."""
    value = meta.get(key, default)
    try:
        as_float = np.asarray(value, dtype=float)
        if not np.all(np.isfinite(as_float)) or np.any(as_float != np.round(as_float)) \
                or np.any(np.abs(as_float) > 2**62):
            raise ValueError("not whole numbers")
        return as_float.astype(np.int64).reshape(-1, default.shape[1])
    except (TypeError, ValueError, OverflowError):
        raise MapError(f"map sidecar {sidecar}: {key} must be a list of {rows}, "
                       f"got {value!r:.80}") from None


def save_grid(grid: Grid, path: str | Path, **meta: object) -> Path:
    """Write ``grid`` as the map format :func:`load_grid` reads: a 0/1 CSV at ``path`` and a
    YAML sidecar of the same stem holding its name, deployment cells and ``meta`` (e.g. where
    it came from). Returns the CSV path; ``load_grid`` of it gives the same grid back."""
    import yaml

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, grid.mask.astype(np.int8), fmt="%d", delimiter=",")
    sidecar = {"name": grid.name, "map": path.name, "rows": int(grid.shape[0]),
               "cols": int(grid.shape[1]), "water_cells": int(grid.mask.sum()),
               "deploy": grid.deploy_cells.astype(int).tolist(), **meta}
    if len(grid.closed_moves):
        sidecar["closed_moves"] = grid.closed_moves.astype(int).tolist()
    path.with_suffix(".yaml").write_text(yaml.safe_dump(sidecar, sort_keys=False))
    return path

