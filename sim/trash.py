"""Floating trash: generation around one source, wind + fluctuation drift, shore push-back.

Items are continuous (row, col) points; an item belongs to cell (rint(row), rint(col)).
Every random number an episode's trash needs is drawn at reset from that episode's own
generator (its start, unless given: the authors' episodes of :mod:`sim.initial_conditions`),
so a policy can never change the world by drawing random numbers itself.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .config import WorldConfig
from .grid import SHORE_LOOKUP_SIDE, Grid
from .initial_conditions import InitialConditions

# How far inside a water cell a pushed-back item lands (the cell edge is at 0.5).
SHORE_INSET = 0.49


def keep_on_water(points: np.ndarray, grid: Grid) -> np.ndarray:
    """Clip points to the map and put those on land just inside the nearest water cell.

    The item goes to the edge of that cell that faces where it was (similar triangles on the
    vector from the water cell's centre to the point), so it stays on its side of the shore.

    Args:
        points: (..., 2) float (row, col); modified copy returned.
    """
    h, w = grid.shape
    out = np.clip(points, 0.0, [h - 1, w - 1])
    cells = np.rint(out).astype(np.int64)
    flat = cells[..., 0] * w + cells[..., 1]
    on_land = ~grid.mask_flat[flat]
    if not on_land.any():
        return out
    out[on_land] = _push_back(out[on_land], flat[on_land], grid)
    return out


NARROW = 8  # candidate columns tried first in the exact search; covers most shore cells


def _push_back(points: np.ndarray, cells: np.ndarray, grid: Grid) -> np.ndarray:
    """(M, 2) points on land in flat cells (M,) -> just inside the nearest water cell."""
    rows, cols, _ = _push_back_rc(points[:, 0].copy(), points[:, 1].copy(), cells, grid)
    return np.stack([rows, cols], axis=1)


def _push_back_rc(
    rows: np.ndarray, cols: np.ndarray, cells: np.ndarray, grid: Grid
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Push points on land (1-D rows and cols, modified) to the side of the nearest water
    cell that faces them; returns rows, cols and that cell (the inset keeps them inside it)."""
    side = SHORE_LOOKUP_SIDE
    centre_r, centre_c = grid.cell_coords[:, 0].take(cells), grid.cell_coords[:, 1].take(cells)
    # a point of cell (r, c) has rint = (r, c), so its offset lies in [0, side]
    sub_r = np.minimum(((rows - centre_r + 0.5) * side).astype(np.int64), side - 1)
    sub_c = np.minimum(((cols - centre_c + 0.5) * side).astype(np.int64), side - 1)
    row_of, table = grid.shore_lookup
    nearest = table.ravel().take(row_of.take(cells) * (side * side) + sub_r * side + sub_c)
    nearest = nearest.astype(np.int64)
    unsure = nearest < 0
    if unsure.any():
        points = np.stack([rows[unsure], cols[unsure]], axis=1)
        nearest[unsure] = _nearest_water(points, cells[unsure], grid)
    centre_r, centre_c = grid.cell_coords[:, 0].take(nearest), grid.cell_coords[:, 1].take(nearest)
    rows -= centre_r
    cols -= centre_c
    scale = SHORE_INSET / np.maximum(np.abs(rows), np.abs(cols))
    rows *= scale
    cols *= scale
    return rows + centre_r, cols + centre_c, nearest


def _nearest_water(points: np.ndarray, cells: np.ndarray, grid: Grid) -> np.ndarray:
    """Exact search over each cell's shore candidates: flat cell of the nearest water centre."""
    out = np.empty(len(points), np.int64)
    narrow = grid.shore_candidate_count[cells] <= NARROW
    for group, width in ((narrow, NARROW), (~narrow, None)):
        if group.any():
            cand = grid.shore_candidate_coords[cells[group], :width]  # (M, C, 2)
            p = points[group]
            dr, dc = cand[..., 0] - p[:, None, 0], cand[..., 1] - p[:, None, 1]
            pick = (dr * dr + dc * dc).argmin(axis=1)
            out[group] = grid.shore_candidates[cells[group], pick]
    return out


def draw_trash(
    rng: np.random.Generator, grid: Grid, config: WorldConfig
) -> tuple[np.ndarray, np.ndarray, tuple[float, float]]:
    """One episode's source cell, (K, 2) item points as drawn and wind (docs/world.md)."""
    source = grid.water_cells[rng.integers(len(grid.water_cells))]
    k = int(np.rint(rng.normal(config.trash_mean, config.trash_std)))
    k = config.trash_fallback if k <= 0 else k
    items = rng.normal(source, np.sqrt(config.source_variance), size=(k, 2))
    wind = (rng.uniform(*config.wind_row), rng.uniform(*config.wind_col))
    return source, items, wind


class TrashField:
    """Trash of E episodes at once, padded to a shared item capacity.

    Attributes:
        pos: (E, C, 2) float item positions.
        alive: (E, C) bool, False for collected items and padding.
        total: (E,) int K, items generated this episode.
    """

    def __init__(self, grid: Grid, config: WorldConfig, n_envs: int, capacity: int = 0):
        self.grid, self.config, self.n_envs = grid, config, n_envs
        self.pos = np.zeros((n_envs, capacity, 2))
        self.alive = np.zeros((n_envs, capacity), bool)
        self.total = np.zeros(n_envs, np.int64)
        self.wind = np.zeros((n_envs, 2))
        self.source = np.zeros((n_envs, 2), np.int64)
        self.fluct = np.zeros((n_envs, config.episode_length, capacity, 2), np.float32)
        self.cell = np.full((n_envs, capacity), -1, np.int64)  # flat cell per item, -1 dead
        self.remaining = np.zeros(n_envs, np.int64)  # alive items per episode
        self._upper = np.array([grid.shape[0] - 1, grid.shape[1] - 1], float)
        self._wind_tiled = np.zeros((n_envs, 2 * capacity))  # wind per item slot, as pos
        self._upper_tiled = np.tile(self._upper, capacity)

    @property
    def capacity(self) -> int:
        return self.pos.shape[1]

    def reset(
        self,
        envs: np.ndarray,
        rngs: list[np.random.Generator],
        initial: Sequence[InitialConditions] | None = None,
    ) -> None:
        """New trash for the given episodes, each from its own generator.

        Args:
            envs: the episodes (rows) to reset.
            rngs: one generator per episode; it draws the source, items and wind (unless
                ``initial`` gives them) and then every step's fluctuation.
            initial: per episode, the source, items and wind to start from instead.
        """
        cfg, grid = self.config, self.grid
        drawn = []
        for i, rng in enumerate(rngs):
            source, items, wind = (draw_trash(rng, grid, cfg) if initial is None else
                                   (initial[i].source, initial[i].items, initial[i].wind))
            noise = rng.uniform(-cfg.fluctuation, cfg.fluctuation, (cfg.episode_length, len(items), 2))
            drawn.append((source, items, wind, noise))
        self._ensure_capacity(max((len(d[1]) for d in drawn), default=0))
        for e, (source, items, wind, noise) in zip(envs, drawn, strict=True):
            k = len(items)
            self.source[e], self.wind[e], self.total[e], self.remaining[e] = source, wind, k, k
            self.alive[e] = False
            self.alive[e, :k] = True
            self.pos[e] = 0.0
            self.pos[e, :k] = keep_on_water(items, grid)
            self.fluct[e] = 0.0
            self.fluct[e, :, :k] = noise
        self.cell[envs] = self._cells_of(self.pos[envs], self.alive[envs])
        self._wind_tiled = np.tile(self.wind, (1, self.capacity))

    def _ensure_capacity(self, k: int) -> None:
        if k <= self.capacity:
            return
        extra = k - self.capacity  # grow to exactly what is needed: every slot is stepped
        self.pos = np.pad(self.pos, ((0, 0), (0, extra), (0, 0)))
        self.alive = np.pad(self.alive, ((0, 0), (0, extra)))
        self.fluct = np.pad(self.fluct, ((0, 0), (0, 0), (0, extra), (0, 0)))
        self.cell = np.pad(self.cell, ((0, 0), (0, extra)), constant_values=-1)
        self._upper_tiled = np.tile(self._upper, self.capacity)

    def _cells_of(self, pos: np.ndarray, alive: np.ndarray) -> np.ndarray:
        rc = np.rint(pos).astype(np.int64)
        return np.where(alive, rc[..., 0] * self.grid.shape[1] + rc[..., 1], -1)

    def cells(self) -> np.ndarray:
        """(E, C) flat cell of every item, -1 for dead items (read-only view)."""
        return self.cell

    def collect(self, cleaner_cells: np.ndarray) -> np.ndarray:
        """Remove every item in each cleaner's cell; (E, Nc) cells -> (E, Nc) counts."""
        counts = np.zeros(cleaner_cells.shape, np.int64)
        gone = np.zeros(self.alive.shape, bool)
        for c in range(cleaner_cells.shape[1]):  # cleaners never share a cell: no double count
            hit = self.cell == cleaner_cells[:, c : c + 1]  # dead items have cell -1
            counts[:, c] = np.count_nonzero(hit, axis=1)
            gone |= hit
        self.alive &= ~gone
        self.cell[gone] = -1
        self.remaining -= counts.sum(axis=1)
        return counts

    def drift(self, step: np.ndarray) -> None:
        """Move items by wind + this step's fluctuation and keep them on water.

        Args:
            step: (E,) index of the step being taken (0 for the first move after reset).
        """
        t = np.minimum(step, self.fluct.shape[1] - 1)
        # (E, 2C) views: adding per-axis terms to an inner axis of 2 would be a slow broadcast
        pos = self.pos.reshape(self.n_envs, -1)
        pos += self._wind_tiled
        same_step = t.size and (t == t[0]).all()  # lock-step batches read a view, not a gather
        fluct = self.fluct[:, t[0]] if same_step else self.fluct[np.arange(self.n_envs), t]
        pos += fluct.reshape(self.n_envs, -1)
        np.clip(pos, 0.0, self._upper_tiled, out=pos)
        cell = self._cells_of(self.pos, self.alive).ravel()  # dead: -1, masked out by alive
        stranded = np.flatnonzero(self.alive.ravel() & ~self.grid.mask_flat[cell])
        if len(stranded):  # already clipped and known to be on land: push back directly
            coords = self.pos.reshape(-1)  # row of item i at 2i, column at 2i + 1
            at_row = 2 * stranded
            rows, cols, cell[stranded] = _push_back_rc(
                coords.take(at_row), coords.take(at_row + 1), cell.take(stranded), self.grid)
            coords[at_row], coords[at_row + 1] = rows, cols
        self.cell = cell.reshape(self.alive.shape)

    def counts(self) -> np.ndarray:
        """(E, H*W) ground-truth Y, items per cell."""
        n = self.grid.n_cells
        cells = self.cells()
        env = np.broadcast_to(np.arange(self.n_envs)[:, None], cells.shape)
        keep = cells >= 0
        flat = env[keep] * n + cells[keep]
        return np.bincount(flat, minlength=self.n_envs * n).reshape(self.n_envs, n)

