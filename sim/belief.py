"""The fleet's shared belief: trash model Y_hat (+ two steps of history), coverage, trails.

One object serves the training env (fed with ground-truth items) and the field planner
(fed with detections): inside the union of every vehicle's vision disc the model becomes the
count of the items reported there, outside it keeps its old values.

Arrays carry one extra sentinel column (index H*W) that disc padding writes into; it is
cleared after every update so it never leaks into results.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import Fleet
from .grid import Grid
from .nearest import flagged_distance, nearest_flagged
from .water_paths import flagged_path_distance, water_flagged_path_distance


@dataclass
class DiscUpdate:
    """What one update saw, per agent and disc cell (E, N, D), for rewards and statistics.

    ``disc`` is padded with the sentinel H*W; ``valid`` marks real disc cells.
    """

    disc: np.ndarray
    valid: np.ndarray
    eta: np.ndarray
    was_uncovered: np.ndarray
    model_before: np.ndarray | None  # None when the update was asked for no details
    model_after: np.ndarray | None

    def newly_covered(self) -> np.ndarray:
        """(E,) water cells covered for the first time by this update."""
        share = self.was_uncovered / np.maximum(self.eta, 1)  # only valid cells were uncovered
        return np.rint(share.reshape(len(share), -1).sum(axis=1)).astype(np.int64)


class SharedBelief:
    """Batched shared model for E episodes of an N-vehicle fleet."""

    HISTORY = 3  # Y_hat at t, t-1, t-2 for the observation

    def __init__(self, grid: Grid, fleet: Fleet, n_envs: int, trail_length: int = 10,
                 history: bool = True):
        self.grid, self.fleet, self.n_envs = grid, fleet, n_envs
        n = grid.n_cells
        # Without history (policies that never read t-1, t-2) no model copy is made per step.
        self.history = history
        self._models = np.zeros((self.HISTORY if history else 1, n_envs, n + 1), np.int16)
        self._head = 0
        self.coverage = np.zeros((n_envs, n + 1), bool)
        self.covered_count = np.zeros(n_envs, np.int64)
        self.trail = np.full((n_envs, fleet.n, trail_length), -1, np.int64)
        self._water = np.append(grid.mask_flat, False)
        self._disc_table = self._agent_disc_table()

    def _agent_disc_table(self) -> np.ndarray:
        tables = [self.grid.disc_table(r) for r in self.fleet.radius]
        width = max(t.shape[1] for t in tables)
        n = self.grid.n_cells
        padded = [np.pad(t, ((0, 0), (0, width - t.shape[1])), constant_values=n) for t in tables]
        return np.stack(padded).astype(np.intp)  # (N, H*W, D); intp: no index conversions

    # -- views -----------------------------------------------------------------------------
    @property
    def model(self) -> np.ndarray:
        """(E, H*W + 1) Y_hat now (the last column is the sentinel, always 0)."""
        return self._models[self._head]

    def model_at(self, lag: int) -> np.ndarray:
        """Y_hat ``lag`` steps ago (0, 1 or 2); equal to the oldest kept before that."""
        if lag and not self.history:
            raise ValueError("this belief keeps no model history (made with history=False)")
        return self._models[(self._head - lag) % self.HISTORY]

    @property
    def covered_fraction(self) -> np.ndarray:
        return self.covered_count / len(self.grid.water_flat)

    def known_trash_distance(self, cells: np.ndarray) -> np.ndarray:
        """d(p): (E, Q) distance from flat cells to the nearest cell with Y_hat > 0 (0 while
        nothing is known)."""
        return flagged_distance(self.model[:, :-1] > 0, cells, self.grid.shape[1])

    def nearest_known_trash(self, cells: np.ndarray) -> np.ndarray:
        """(E, Q) the flat cell with Y_hat > 0 nearest each flat cell (land-blind; the first
        in row-major order among equals), -1 while nothing is known."""
        return nearest_flagged(self.model[:, :-1] > 0, cells, self.grid.shape[1])[1]

    def known_trash_path_distance(self, cells: np.ndarray) -> np.ndarray:
        """(E, Q) sailing distance from flat water cells to the nearest known trash (0 while
        nothing is known, inf where none can be reached)."""
        return flagged_path_distance(*self.grid.water_paths, self.model > 0, cells)

    def unexplored_path_distance(self, cells: np.ndarray) -> np.ndarray:
        """(E, Q) sailing distance from flat water cells to the nearest uncovered water cell
        (0 on one, and where all water is covered; inf where none can be reached)."""
        uncovered = ~self.coverage.take(self.grid.water_flat, axis=1)
        return water_flagged_path_distance(*self.grid.water_paths, uncovered, cells)

    def discs(self, agent_cells: np.ndarray) -> np.ndarray:
        """(E, N) flat agent cells -> (E, N, D) flat disc cells, sentinel padded."""
        return self._disc_table[np.arange(self.fleet.n), agent_cells]

    # -- updates ---------------------------------------------------------------------------
    def reset(self, envs: np.ndarray) -> None:
        self._models[:, envs] = 0
        self.coverage[envs] = False
        self.covered_count[envs] = 0
        self.trail[envs] = -1

    def update(
        self, agent_cells: np.ndarray, item_cells: np.ndarray, envs: np.ndarray | None = None,
        present: np.ndarray | None = None, details: bool = True, cover: bool = True,
    ) -> DiscUpdate:
        """Fuse one step of observations into the model, coverage and trails.

        Args:
            agent_cells: (E', N) flat cells of the vehicles now.
            item_cells: (E', C) flat cells of reported items, -1 for none. Items outside every
                disc are ignored (a vehicle cannot report what it cannot see).
            envs: the E' episodes these rows belong to. None means all episodes, one step on:
                the history moves (t-1 <- t). Given, the episodes were just reset and the
                update is written in place (their history is all zero, as at reset).
            present: (E', N) bool, vehicles that see this step (default all); an absent one
                (lost link) covers nothing and its trail holds.
            details: also return the model before/after in every disc (rewards need them).
            cover: mark the discs covered (False: fuse the model and trails only, as the
                authors' code does at reset; ``WorldConfig.cover_at_reset``).
        """
        n = self.grid.n_cells
        step = envs is None
        envs = np.arange(self.n_envs) if step else np.asarray(envs)
        disc = self.discs(agent_cells)  # (E', N, D)
        if present is not None:
            disc = np.where(present[:, :, None], disc, n)
        # flat indices into the (E, H*W + 1) arrays: one cheap take/put instead of 3-D fancy
        where = (envs * (n + 1))[:, None, None] + disc
        local = where if step else (np.arange(len(envs)) * (n + 1))[:, None, None] + disc
        view = self._view_counts(local, len(envs))
        eta = view.take(local)
        coverage = self.coverage.reshape(-1)
        was_uncovered = ~coverage.take(where) & self._water[disc]
        model_before = self.model.reshape(-1).take(where) if details else None

        if step and self.history:
            new_head = (self._head + 1) % self.HISTORY
            np.copyto(self._models[new_head], self.model)
            self._head = new_head
        model = self.model.reshape(-1)
        model[where] = 0
        self._add_items(model, envs, view, item_cells)

        if cover:
            coverage[where[was_uncovered]] = True  # coverage counts water cells only
        after = model.take(where) if details else None
        update = DiscUpdate(disc, disc < n, eta, was_uncovered, model_before, after)
        if cover:
            self.covered_count[envs] += update.newly_covered()
        trail = self.trail if step else self.trail[envs]
        moved = np.concatenate([trail[:, :, 1:], agent_cells[:, :, None]], axis=2)
        moved = moved if present is None else np.where(present[:, :, None], moved, trail)
        if step:
            self.trail = moved
        else:
            self.trail[envs] = moved
        return update

    def _view_counts(self, local: np.ndarray, n_rows: int) -> np.ndarray:
        """Flat (E' * (H*W + 1),) int8: how many discs contain each cell (eta); sentinel 0."""
        n = self.grid.n_cells
        view = np.zeros(n_rows * (n + 1), np.int8)
        for a in range(local.shape[1]):
            view[local[:, a].ravel()] += 1  # a disc lists each cell once: += is exact (1-D: fast path)
        view[n :: n + 1] = 0
        return view

    def _add_items(
        self, model: np.ndarray, envs: np.ndarray, view: np.ndarray, item_cells: np.ndarray
    ) -> None:
        stride = self.grid.n_cells + 1
        # absent items (-1) land on their row's sentinel column, which no disc covers
        cells = np.where(item_cells >= 0, item_cells, stride - 1)
        local = (np.arange(len(envs)) * stride)[:, None] + cells
        visible = view.take(local) > 0
        np.add.at(model, ((envs * stride)[:, None] + cells)[visible], 1)
