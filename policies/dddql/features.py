"""Egocentric multi-scale views of the 6-channel observation, for a network of any grid size.

Each agent sees its observation through a 15 x 15 window centred on its own cell at three
scales (1, 3 and 9 cells per window cell: about +-7, +-22 and +-67 cells around it). A window
cell holds the average of the observation over its box (off the map counts as 0, i.e. land),
so nothing is lost near the agent and the far field is summarised. The same features work on
a 62 x 46 paper map and on a 100 x 120 field site.

Box averages come from summed-area tables of the shared channels (built once per episode and
step) and, for the sparse per-agent channels (trail, other vehicles), straight from their point
lists. Features are stored as uint8 of sqrt(average) (sqrt keeps small far-field averages
distinguishable after quantisation); the network reads value / 255.

Scalars come in sets (SET_HINTS): ``base`` (4: time left, covered share, known items, peak
count), ``move-hints`` (13: those plus d(p), the distance to the nearest known trash that the
reward charges, now and its change under each of the 8 moves), ``path-hints`` (13: the same
on the sailing distance over water, which does not point across a pier) and ``explore-hints``
(22: path hints, then the same for the nearest uncovered water). The hints exist because a
few items 20 cells away are faint in the 9 x 9-averaged far view, and cleaners that lose them
wander; the exploration ones because Scenario B's worst episodes end with the trash still in
the last uncovered tenth of the water.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from sim import CLEANER, FleetState, Grid
from sim.moves import other_agents
from sim.observation import CLEANER_MARK, SCOUT_MARK, trail_values

WINDOW = 15
SCALES = (1, 3, 9)
N_BASE_CHANNELS = 6
N_CHANNELS = N_BASE_CHANNELS * len(SCALES)
N_SCALARS = 4  # the base set
# a hint distance -> the SharedBelief method measuring it at flat water cells
HINT_DISTANCES = {
    "trash": "known_trash_distance",  # land-blind, as the reward's d(p)
    "trash-sailing": "known_trash_path_distance",
    "unexplored-sailing": "unexplored_path_distance",
}
# a scalar set -> the distances whose 9 hints follow the base scalars
SET_HINTS = {"base": (), "move-hints": ("trash",), "path-hints": ("trash-sailing",),
             "explore-hints": ("trash-sailing", "unexplored-sailing")}
SCALAR_SETS = {name: N_SCALARS + 9 * len(hints) for name, hints in SET_HINTS.items()}
MATMUL_SIDE = 256  # summed-area tables by matrix products up to this grid side
DISTANCE_SCALE = 50.0  # d(p) now is given as min(d / 50, 1): about the far view's reach


@dataclass
class Features:
    """views: (E, N, 18, 15, 15) uint8; scalars: (E, N, 4 or 13) float32; valid: (E, N, 8) bool
    (None where the caller did not ask for it: a decision masks through the shared routine)."""

    views: np.ndarray
    scalars: np.ndarray
    valid: np.ndarray | None


# (S, W + 1) window-cell box edges relative to the centre, per scale: the boxes of a scale tile
# a row of the window, so box j spans [edge j, edge j + 1)
_EDGES = np.stack([(np.arange(WINDOW + 1) - WINDOW // 2) * s - s // 2 for s in SCALES])
_AREA32 = np.array([s * s for s in SCALES], np.float32)[:, None, None, None]  # (S, 1, 1, 1)


@dataclass
class Bounds:
    """Every agent's window-cell box edges along rows and columns, each (E, N, S, WINDOW + 1)
    and clipped to the grid (computed once per build, used by every channel)."""

    rows: np.ndarray
    cols: np.ndarray

    @classmethod
    def of(cls, state: FleetState) -> Bounds:
        h, w = state.grid.shape
        rows, cols = np.divmod(state.positions, w)
        return cls(_box_edges(rows, h), _box_edges(cols, w))


def _box_edges(centre: np.ndarray, size: int) -> np.ndarray:
    """(E, N) centre coordinate -> (E, N, S, WINDOW + 1) box edges along one axis, clipped."""
    # minimum/maximum: np.clip's wrapper costs more than the work on arrays this small
    return np.minimum(np.maximum(centre[..., None, None] + _EDGES, 0), size)


def _summed_area(planes: np.ndarray) -> np.ndarray:
    """(E, P, H, W) integer-valued float32 planes -> (E, P, H + 1, W + 1) summed-area tables
    (entry [y, x] sums rows < y and columns < x). On grids up to MATMUL_SIDE a side, two
    products with 0/1 triangles beat two cumsums along strided axes 2x; the sums are
    integers below 2^24, so both ways are exact and give the same table."""
    h, w = planes.shape[2:]
    if max(h, w) > MATMUL_SIDE:
        table = np.zeros((*planes.shape[:2], h + 1, w + 1), np.float32)
        np.cumsum(planes, axis=2, out=table[:, :, 1:, 1:])
        np.cumsum(table[:, :, 1:, 1:], axis=3, out=table[:, :, 1:, 1:])
        return table
    rows_before, columns_before = _prefix_triangles(h, w)
    return rows_before @ planes @ columns_before


@lru_cache(maxsize=8)
def _prefix_triangles(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """(H + 1, H) [y, r] = r < y and (W, W + 1) [c, x] = c < x, as float32."""
    return (np.tril(np.ones((h + 1, h), np.float32), -1),
            np.triu(np.ones((w, w + 1), np.float32), 1))


def _shared_views(state: FleetState, bounds: Bounds) -> np.ndarray:
    """(E, N, 3 scales, 6 channels, W, W) with the box averages of channels 0-3 filled in
    (channels 4 and 5, the sparse per-agent ones, are left for the caller)."""
    h, w = state.grid.shape
    n_envs, n_agents = bounds.rows.shape[:2]
    # Integer-valued planes keep the float32 tables exact; the per-plane scale comes after.
    planes, scale_of = _integer_planes(state)
    flat = _summed_area(planes).reshape(-1)
    # flat index of (env, plane, row, col) = ((env*4 + plane)*(h+1) + row)*(w+1) + col
    plane = ((np.arange(n_envs)[:, None] * 4 + np.arange(4)) * (h + 1) * (w + 1))
    plane = plane[:, None, None, :, None, None]  # (E, 1, 1, 4, 1, 1)
    # the table at every pair of box edges (W + 1)^2, then each box from its four corners
    at_edges = flat.take(plane + bounds.rows[:, :, :, None, :, None] * (w + 1)
                         + bounds.cols[:, :, :, None, None, :])
    total = at_edges[..., 1:, 1:] - at_edges[..., :-1, 1:]
    total -= at_edges[..., 1:, :-1]
    total += at_edges[..., :-1, :-1]
    views = np.empty((n_envs, n_agents, len(SCALES), N_BASE_CHANNELS, WINDOW, WINDOW), np.float32)
    views[:, :, :, :4] = total * (scale_of[:, None, None, :, None, None] / _AREA32)
    return views


def _integer_planes(state: FleetState) -> tuple[np.ndarray, np.ndarray]:
    """(E, 4, H, W) integer planes whose scaling by (E, 4) gives channels 0-3."""
    belief, grid = state.belief, state.grid
    n = grid.n_cells
    planes = np.empty((belief.n_envs, 4, n), np.float32)
    np.subtract(_twice_mask(grid), belief.coverage[:, :n], out=planes[:, 0])  # 2*(M - 0.5U)
    scale = np.empty((belief.n_envs, 4), np.float32)
    scale[:, 0] = 0.5
    for lag in range(3):
        model = belief.model_at(lag)[:, :n]
        planes[:, 1 + lag] = model
        scale[:, 1 + lag] = 1.0 / (model.max(axis=1) + 1e-5)
    return planes.reshape(belief.n_envs, 4, *grid.shape), scale


@lru_cache(maxsize=8)
def _twice_mask(grid: Grid) -> np.ndarray:
    """(H*W,) float32 2*M of a grid."""
    return 2 * grid.mask_flat.astype(np.float32)


def _point_views(bounds: Bounds, pr: np.ndarray, pc: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Box averages of sparse points: points (E, N, K, P) of K channels around each agent
    -> (E, N, 3, K, W, W)."""
    rows, cols = bounds.rows[:, :, :, None, None, :], bounds.cols[:, :, :, None, None, :]
    r0, r1, c0, c1 = rows[..., :-1], rows[..., 1:], cols[..., :-1], cols[..., 1:]
    pr, pc = pr[:, :, None, :, :, None], pc[:, :, None, :, :, None]  # (E, N, 1, K, P, 1)
    in_row = (pr >= r0) & (pr < r1)  # (E, N, S, K, P, W)
    in_col = (pc >= c0) & (pc < c1)
    weighted = np.multiply(in_row, values[:, :, None, :, :, None], dtype=np.float32)
    return np.matmul(weighted.swapaxes(-1, -2), in_col.astype(np.float32)) / _AREA32


@lru_cache(maxsize=8)
def _newer_slots(length: int) -> np.ndarray:
    """(L, L) bool: [k, j] is True where trail slot j is newer than slot k."""
    return np.triu(np.ones((length, length), bool), 1)


def _trail_points(state: FleetState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each agent's trail as points with channel-4 values; repeats keep the newest value."""
    trail = state.belief.trail  # (E, N, L), right-aligned, -1 empty
    length = trail.shape[2]
    filled = (trail >= 0).sum(axis=2)
    values = trail_values(filled, length)
    repeated = ((trail[..., :, None] == trail[..., None, :]) & _newer_slots(length)).any(axis=3)
    values = np.where((trail >= 0) & ~repeated, values, 0.0)
    pr, pc = np.divmod(np.maximum(trail, 0), state.grid.shape[1])
    return pr, pc, values


def _sparse_points(state: FleetState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Channels 4 and 5 as (E, N, 2, P) point rows, columns and values: each agent's trail,
    and every vehicle with its channel-5 mark as seen by each observer (itself 0); the shorter
    list is padded with zero-valued points, so one :func:`_point_views` pass serves both."""
    trail_rows, trail_cols, trail_values_ = _trail_points(state)
    n_envs, n_agents, length = trail_rows.shape
    shape = (n_envs, n_agents, 2, max(length, n_agents))
    rows, cols = np.zeros(shape, np.int64), np.zeros(shape, np.int64)
    values = np.zeros(shape)
    rows[:, :, 0, :length], cols[:, :, 0, :length] = trail_rows, trail_cols
    values[:, :, 0, :length] = trail_values_
    vehicle_rows, vehicle_cols = np.divmod(state.positions, state.grid.shape[1])
    rows[:, :, 1, :n_agents] = vehicle_rows[:, None, :]
    cols[:, :, 1, :n_agents] = vehicle_cols[:, None, :]
    values[:, :, 1, :n_agents] = _vehicle_marks(tuple(state.fleet.team))
    return rows, cols, values


@lru_cache(maxsize=16)
def _vehicle_marks(team: tuple[int, ...]) -> np.ndarray:
    """(observer, vehicle) channel-5 marks: the vehicle's team mark, 0 for the observer."""
    marks = np.where(np.array(team) == CLEANER, CLEANER_MARK, SCOUT_MARK)
    return np.where(np.eye(len(team), dtype=bool), 0.0, marks[None, :])


def n_scalars(scalar_set: str) -> int:
    """Scalars per agent of a scalar set, or ValueError naming the sets there are."""
    if scalar_set not in SCALAR_SETS:
        raise ValueError(f"scalar_set must be one of {sorted(SCALAR_SETS)}, got '{scalar_set}'")
    return SCALAR_SETS[scalar_set]


def scalar_features(state: FleetState, episode_length: int, out: np.ndarray | None = None) -> np.ndarray:
    """(E, N, 4): time left share, covered share, known items / 100, peak model count / 10
    (written into ``out`` if given, which may have more scalars after these)."""
    belief = state.belief
    model = belief.model[:, :-1]
    per_env = np.empty((belief.n_envs, N_SCALARS))
    per_env[:, 0] = 1.0 - state.step / episode_length
    per_env[:, 1] = belief.covered_fraction
    per_env[:, 2] = model.sum(axis=1) / 100.0
    per_env[:, 3] = model.max(axis=1) / 10.0
    if out is None:
        out = np.empty((belief.n_envs, state.fleet.n, N_SCALARS), np.float32)
    out[:, :, :N_SCALARS] = per_env[:, None, :]
    return out


def move_hints(state: FleetState, distances: tuple[str, ...] = ("trash",)) -> np.ndarray:
    """(E, N, 9 per distance): for each distance d of HINT_DISTANCES, min(d / 50, 1) at each
    agent's cell, then (d(target) - d(here)) / 2 for each of the 8 moves (0 for an invalid
    move, and everywhere while d is 0 or cannot be reached). "trash" is d(p), the land-blind
    distance to the nearest known trash, as in the reward and Greedy; "-sailing" ones follow
    the shortest way over water; "unexplored" measures to the nearest uncovered water."""
    positions = state.positions
    n_envs, n_agents = positions.shape
    # here, then the 8 targets (an invalid move asks about the agent's own cell: hint 0)
    query = np.concatenate([positions[..., None], state.moves.targets_or_here(positions)], axis=2)
    query = query.reshape(n_envs, -1)
    measured = [getattr(state.belief, HINT_DISTANCES[name])(query) for name in distances]
    distance = np.stack(measured, axis=1).astype(np.float32, copy=False)
    distance = distance.reshape(n_envs, len(distances), n_agents, 9)  # (E, K, N, 9)
    here = distance[..., :1]
    # a sailing distance that cannot be reached (inf - inf, inf - d): as if there were nothing
    with np.errstate(invalid="ignore"):
        hints = (distance - here) * np.float32(0.5)
    hints[..., :1] = np.minimum(here, DISTANCE_SCALE) / DISTANCE_SCALE
    hints[~np.isfinite(hints)] = 0.0
    return hints.transpose(0, 2, 1, 3).reshape(n_envs, n_agents, 9 * len(distances))


def valid_moves(state: FleetState) -> np.ndarray:
    """(E, N, 8) moves that stay on water and do not end on another vehicle's cell now."""
    positions = state.positions
    out = np.empty((*positions.shape, 8), bool)
    others_of = other_agents(positions.shape[1])
    all_targets = state.moves.all_targets(positions)
    for agent in range(positions.shape[1]):
        targets = all_targets[:, agent]
        others = positions[:, others_of[agent]]
        out[:, agent] = (targets >= 0) & ~(targets[:, :, None] == others[:, None, :]).any(axis=2)
    return out


def _quantise(views: np.ndarray) -> np.ndarray:
    """float32 averages in [0, 1] -> uint8 of round(255 * sqrt(value)), worked in place (the
    decision's time goes as much to cache misses as to arithmetic)."""
    np.clip(views, 0.0, 1.0, out=views)
    np.sqrt(views, out=views)
    views *= 255
    np.rint(views, out=views)
    return views.astype(np.uint8)


def build_features(
    state: FleetState, episode_length: int, with_valid: bool = True, scalar_set: str = "base",
) -> Features:
    """All agents' egocentric features for every episode of a FleetState (``with_valid``: also
    the moves allowed now, which training stores for its masked target argmax; ``scalar_set``:
    a key of SCALAR_SETS)."""
    bounds = Bounds.of(state)
    views = _shared_views(state, bounds)  # (E, N, S, 6, W, W), channels 4-5 unset
    views[:, :, :, 4:] = _point_views(bounds, *_sparse_points(state))
    e, n = views.shape[:2]
    quantised = _quantise(views.reshape(e, n, N_CHANNELS, WINDOW, WINDOW))
    valid = valid_moves(state) if with_valid else None
    scalars = scalar_features(state, episode_length, np.empty((e, n, n_scalars(scalar_set)), np.float32))
    if scalars.shape[2] > N_SCALARS:
        scalars[:, :, N_SCALARS:] = move_hints(state, SET_HINTS[scalar_set])
    return Features(quantised, scalars, valid)
