"""Shortest sailing distances between water cells, and the distance to the nearest flagged
cell by them.

The reward's d(p) is land-blind (docs/world.md): across a pier the nearest item as the crow flies
can be a long way round. A policy that wants the way a cleaner must actually sail reads these
instead: the length of the shortest path of speed-1 moves over water (1 per straight step,
sqrt(2) per diagonal one), for all pairs of water cells at once.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from .nearest import flagged_cells

MAX_WATER_CELLS = 16_000  # all pairs in float16: 512 MB at this size


def water_path_table(
    move_table: np.ndarray, water_flat: np.ndarray, index: np.ndarray, step_lengths: np.ndarray
) -> np.ndarray:
    """(n_water + 1, n_water + 1) float16 path lengths between water cells (inf where
    unconnected); the last row and column are the "nowhere" slot of :func:`water_index`
    (land, padding), inf to and from everything.

    Args:
        move_table: (n_cells, 8) speed-1 targets, -1 where a move is invalid.
        water_flat: (n_water,) flat indices of the water cells, ascending.
        index: :func:`water_index` of those cells.
        step_lengths: (8,) length of each move (1 or sqrt(2)).
    """
    n_water = len(water_flat)
    if n_water > MAX_WATER_CELLS:
        raise ValueError(f"water path distances are kept for all pairs of water cells: "
                         f"{n_water} water cells is more than the {MAX_WATER_CELLS} supported")
    targets = move_table[water_flat]
    source, action = np.nonzero(targets >= 0)
    graph = csr_matrix((step_lengths[action], (source, index[targets[source, action]])),
                       shape=(n_water, n_water))
    table = np.full((n_water + 1, n_water + 1), np.inf, np.float16)
    table[:n_water, :n_water] = dijkstra(graph, directed=True)
    return table


def water_path_table_bytes(n_water: int) -> tuple[int, int]:
    """(kept, build scratch) bytes of :func:`water_path_table` for ``n_water`` water cells:
    the (n_water + 1)^2 float16 table, and scipy's (n_water, n_water) float64 result that it
    is copied from (alive together while the table is filled)."""
    kept = (n_water + 1) ** 2 * np.dtype(np.float16).itemsize
    return kept, n_water**2 * np.dtype(np.float64).itemsize


def water_index(n_cells: int, water_flat: np.ndarray) -> np.ndarray:
    """(n_cells + 1,) position of each flat cell among the water cells; land and the
    sentinel column the belief arrays carry get n_water, the table's "nowhere" slot."""
    index = np.full(n_cells + 1, len(water_flat), np.int64)
    index[water_flat] = np.arange(len(water_flat))
    return index


def flagged_path_distance(
    table: np.ndarray, index: np.ndarray, flags: np.ndarray, query: np.ndarray
) -> np.ndarray:
    """(E, Q) path length from each query cell to the nearest flagged water cell of its
    episode; 0 where the episode flags nothing, inf where no flagged cell can be reached
    (cut off, or on land).

    Args:
        table, index: :func:`water_path_table` and :func:`water_index` of the grid.
        flags: (E, n) bool over flat cells (columns past the grid are ignored).
        query: (E, Q) flat water cells.
    """
    cells, counts = flagged_cells(flags[:, : len(index) - 1])
    # padding -1 reads index[-1], the sentinel column: the nowhere slot
    return _nearest(table, index[cells], counts, index[query])


def water_flagged_path_distance(
    table: np.ndarray, index: np.ndarray, water_flags: np.ndarray, query: np.ndarray
) -> np.ndarray:
    """:func:`flagged_path_distance` for flags given over the water cells (E, n_water), in
    the order of ``Grid.water_flat``, and suited to many flagged cells (e.g. all uncovered
    water): each query reads its whole table row, with the unflagged cells hidden."""
    # hidden entries get all bits set, above inf in the uint16 order (see _nearest): one
    # contiguous OR and minimum over each row, cheaper than gathering hundreds of columns
    hidden = np.zeros((len(water_flags), table.shape[1]), np.uint16)  # the nowhere slot: hidden
    hidden[:, :-1] = water_flags
    hidden -= 1
    lengths = table.view(np.uint16).take(index[query], axis=0)  # (E, Q, n_water + 1)
    lengths |= hidden[:, None, :]
    least = lengths.min(axis=2)
    nearest = least.view(np.float16).astype(np.float32)
    nearest[least == np.iinfo(np.uint16).max] = 0.0  # the episode flags nothing
    return nearest


def _nearest(table: np.ndarray, columns: np.ndarray, counts: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """(E, Q) least table[row, column] over each episode's columns (padded with the
    table's "nowhere" slot, which never wins)."""
    if columns.shape[1] == 0:
        return np.zeros(rows.shape, np.float32)
    # lengths are >= 0 or inf, and such float16 values order as their bits do: the minimum
    # over the uint16 view is exact and about twice as fast as numpy's float16 one
    bits = table.view(np.uint16).reshape(-1)
    lengths = bits.take(rows[:, :, None] * table.shape[1] + columns[:, None, :])
    nearest = lengths.min(axis=2).view(np.float16).astype(np.float32)
    nearest[counts == 0] = 0.0
    return nearest
