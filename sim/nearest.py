"""Nearest flagged cell per episode (land-blind Euclidean), batched over episodes.

Used for d(p), the distance to the nearest known trash (rewards, Greedy, PSO), and for the
nearest uncovered cell (PSO). Works on the flagged cells only, so its cost follows how many
cells are flagged, not the grid size.
"""

from __future__ import annotations

import numpy as np


def flagged_cells(flags: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(E, n) bool -> (E, L) flat indices of the flagged cells, -1 padded, and (E,) counts."""
    if flags.shape[0] == 1:  # one episode (a field decision): no padding to work out
        cells = np.flatnonzero(flags[0])[None]
        return cells, np.array([cells.shape[1]])
    env, cell = np.nonzero(flags)
    n_envs = flags.shape[0]
    counts = np.bincount(env, minlength=n_envs)
    width = int(counts.max()) if counts.size else 0
    out = np.full((n_envs, width), -1, np.int64)
    if width:
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        out[env, np.arange(env.size) - starts[env]] = cell
    return out, counts


def _squared_distances(
    flags: np.ndarray, query: np.ndarray, width: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(E, Q, L) squared distances from the query cells to the flagged ones (int64 max where
    a padding slot), with the (E, L) flagged cells and (E,) counts."""
    cells, counts = flagged_cells(flags)
    qr, qc = np.divmod(query, width)
    fr, fc = np.divmod(cells, width)
    d2 = (qr[:, :, None] - fr[:, None, :]) ** 2 + (qc[:, :, None] - fc[:, None, :]) ** 2
    if (counts < cells.shape[1]).any():  # padding slots exist only where episodes differ
        d2 = np.where(cells[:, None, :] >= 0, d2, np.iinfo(np.int64).max)
    return d2, cells, counts


def nearest_flagged(
    flags: np.ndarray, query: np.ndarray, width: int
) -> tuple[np.ndarray, np.ndarray]:
    """Distance from each query cell to the nearest flagged cell of its episode.

    Args:
        flags: (E, n) bool over flat cells (n >= H*W; extra columns are ignored sentinels).
        query: (E, Q) flat cells (any int >= 0).
        width: the grid's W, to turn flat indices into (row, col).

    Returns:
        (E, Q) float distance (0 where the episode flags nothing) and (E, Q) nearest flat cell
        (-1 where nothing is flagged).
    """
    n_envs, n_query = query.shape
    d2, cells, counts = _squared_distances(flags, query, width)
    if cells.shape[1] == 0:
        return np.zeros((n_envs, n_query)), np.full((n_envs, n_query), -1, np.int64)
    best = d2.argmin(axis=2)
    nearest = cells[np.arange(n_envs)[:, None], best]
    dist = np.sqrt(np.take_along_axis(d2, best[..., None], axis=2)[..., 0].astype(float))
    none = counts == 0
    dist[none] = 0.0
    nearest[none] = -1
    return dist, nearest


def flagged_distance(flags: np.ndarray, query: np.ndarray, width: int) -> np.ndarray:
    """The distances of :func:`nearest_flagged` alone, at a fraction of its cost."""
    n_envs, n_query = query.shape
    d2, cells, counts = _squared_distances(flags, query, width)
    if cells.shape[1] == 0:
        return np.zeros((n_envs, n_query))
    dist = np.sqrt(d2.min(axis=2).astype(float))
    dist[counts == 0] = 0.0
    return dist
