"""The planner's decision step, free of I/O: positions and detections in, one target per boat out.

Boat positions snap to grid nodes (the nearest water cell), the latest camera frame of every
boat is fused into the shared belief (the same model/coverage/trail code as the simulator;
an item that two boats' frames both show counts once: each cell as many items as the boat
that saw most there), the team policies choose one allowed move per boat through the shared conflict masking, and
the target nodes become lat/lon waypoints. A detection counts where it falls in a water cell of
the grid (off the grid or over a land cell it is refused as outside the water area). A target
outside the water area is never handed out (the boat holds instead), and lost boats neither
move nor block a node.

A move the boat was sent on but could not sail (at the next step it is still on the node it
left and made no way towards the target: a pontoon's corner or the fence margin in the way,
which the grid does not know) is not offered to that boat again: otherwise the policy, seeing
the same state, sends it on the same move every step and the fleet waits for it at every
step's timeout. A boat that made way but did not arrive in time (a slow boat, a head current,
a step timeout too short for a loaded machine) keeps the move: blocks last the mission.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from bridge.geo import distance_m
from policies.base import Policy
from sim import FleetState, SharedBelief
from sim.detection import Detection
from sim.moves import MoveTables, apply_moves

from .site import Site

MIN_CONFIDENCE = 0.5  # detections below this are not trusted into the model
# a boat still on the node it left that got at least this share of a cell closer to its target
# was slow, not stopped: its move stays offered
MIN_WAY_CELLS = 0.25


@dataclass
class StepPlan:
    """What one planner step decided (arrays over the fleet's agents, in site order)."""

    step: int
    latlon: np.ndarray  # (N, 2) where the boats were when the plan was made
    cells: np.ndarray
    present: np.ndarray
    actions: np.ndarray
    targets: np.ndarray
    target_latlon: np.ndarray
    accepted: int
    rejected: Counter = field(default_factory=Counter)
    refused_targets: list[int] = field(default_factory=list)
    blocked: list[tuple[int, int, int]] = field(default_factory=list)  # (agent, cell, target)


def most_seen_by_one_boat(cells: np.ndarray, boats: np.ndarray) -> np.ndarray:
    """Flat item cells -> each cell repeated as often as the one boat that reported most items
    in it. Boats whose discs overlap see the same items and the model counts every item it is
    given, so adding their reports would count an item once per boat that saw it."""
    if cells.size == 0:
        return cells
    pairs, counts = np.unique(np.stack([cells, boats]), axis=1, return_counts=True)
    most = np.zeros(int(pairs[0].max()) + 1, np.int64)
    np.maximum.at(most, pairs[0], counts)
    return np.repeat(np.arange(len(most)), most)


class PlannerCore:
    """Belief + team policies for one site; ``plan`` is called once per mission step."""

    def __init__(self, site: Site, policy: Policy, min_confidence: float = MIN_CONFIDENCE):
        self.site, self.policy, self.min_confidence = site, policy, min_confidence
        self.grid = site.grid
        self.fleet = site.fleet()
        self.moves = MoveTables(self.grid, self.fleet)
        self.belief = SharedBelief(self.grid, self.fleet, 1)
        self.step = 0
        self._sent: tuple[StepPlan, np.ndarray] | None = None  # the last plan and who got it
        self.blocked_moves: list[tuple[int, int, int]] = []  # (agent, cell, action), in order

    def restore_blocked_moves(self, moves: np.ndarray) -> None:
        """Block again the moves a resumed mission had found unsailable ((K, 3) agent, cell,
        action); ValueError naming what is wrong for an array this site cannot hold."""
        moves = np.asarray(moves)
        limits = (self.fleet.n, self.grid.n_cells, 8)
        if moves.dtype.kind not in "iu" or moves.ndim != 2 or moves.shape[1] != 3 \
                or ((moves < 0) | (moves >= np.array(limits))).any():
            raise ValueError(f"blocked moves: expected (K, 3) integers (agent < {limits[0]}, "
                             f"cell < {limits[1]}, action < 8), got {moves.dtype} {moves.shape}")
        for agent, cell, action in moves.tolist():
            self.moves.block(agent, cell, action)
            self.blocked_moves.append((agent, cell, action))

    def note_sent(self, plan: StepPlan, sent: np.ndarray) -> None:
        """Which boats took ``plan``'s waypoints (the next :meth:`plan` checks they moved)."""
        self._sent = (plan, np.asarray(sent, bool).copy())

    def snap(self, latlon: np.ndarray) -> np.ndarray:
        """(N, 2) lat/lon -> (N,) flat water cells (off-grid or over land: the nearest water)."""
        geo, w = self.site.geo, self.grid.shape[1]
        rows, cols = geo.latlon_to_cell(latlon[:, 0], latlon[:, 1])
        cells = rows * w + cols
        for i in np.flatnonzero((rows < 0) | ~self.grid.mask_flat[np.maximum(cells, 0)]):
            r, c = geo.nearest_water_cell(*latlon[i])
            cells[i] = r * w + c
        return cells.astype(np.int64)

    def item_cells(self, frames: dict[int, list[Detection]]) -> tuple[np.ndarray, int, Counter]:
        """Cells of the trusted detections of every boat's latest frame, each cell as often as
        the boat that saw most items there; how many detections were trusted; what was
        rejected."""
        per_boat = [(agent, d) for agent, ds in frames.items() for d in ds]
        points = np.array([(d.lat, d.lon, d.confidence) for _, d in per_boat], float).reshape(-1, 3)
        boats = np.array([agent for agent, _ in per_boat], np.int64)
        rejected: Counter = Counter()
        if len(points) == 0:
            return np.zeros(0, np.int64), 0, rejected
        lat, lon, confidence = points.T
        finite = np.isfinite(points).all(axis=1)
        trusted = finite & (confidence >= self.min_confidence)
        rows, cols = self.site.geo.latlon_to_cell(np.where(finite, lat, 0.0), np.where(finite, lon, 0.0))
        inside = trusted & (rows >= 0)
        # a water cell, not the polygon: items pile against piers and quays, where a cell's
        # water edge and the polygon's differ by metres (and a fix errs by as much); an item
        # there is still in a cell the model holds and a cleaner collects
        inside[inside] = self.grid.mask[rows[inside], cols[inside]]
        rejected.update({"not finite": int((~finite).sum()),
                         "low confidence": int((finite & ~trusted).sum()),
                         "outside water area": int((trusted & ~inside).sum())})
        rejected = Counter({k: v for k, v in rejected.items() if v})
        cells = rows[inside] * self.grid.shape[1] + cols[inside]
        return most_seen_by_one_boat(cells.astype(np.int64), boats[inside]), int(inside.sum()), rejected

    def plan(self, latlon: np.ndarray, present: np.ndarray, frames: dict[int, list[Detection]]) -> StepPlan:
        """One step: fuse, decide, and turn moves into waypoints.

        Args:
            latlon: (N, 2) boat positions (a lost boat's last known one: it is not used).
            present: (N,) bool, boats with a live link.
            frames: agent index -> the detections of that boat's latest camera frame.
        """
        cells = self.snap(latlon)
        blocked = self._block_unsailed_moves(cells, present, latlon)
        items, accepted, rejected = self.item_cells(frames)
        self._fuse(cells, present, items)
        state = FleetState(self.grid, self.fleet, self.moves, cells[None], self.belief,
                           np.array([self.step]), present=present[None])
        actions = self.policy.act(state)[0]
        targets = apply_moves(self.moves, cells[None], actions[None])[0]
        target_latlon, refused = self._waypoints(targets, cells)
        plan = StepPlan(self.step, np.array(latlon, float), cells, present.copy(), actions,
                        targets, target_latlon, accepted, rejected, refused, blocked)
        self.step += 1
        return plan

    def _block_unsailed_moves(self, cells: np.ndarray, present: np.ndarray,
                              latlon: np.ndarray) -> list[tuple[int, int, int]]:
        """Block each move a boat took last step, ending on the node it left without making
        way towards the target."""
        if self._sent is None:
            return []
        last, sent = self._sent
        self._sent = None
        stuck = sent & present & last.present & (last.targets != last.cells) & (cells == last.cells)
        blocked = []
        for i in np.flatnonzero(stuck):
            if self._made_way(last.latlon[i], latlon[i], last.target_latlon[i]):
                continue
            self.moves.block(int(i), int(last.cells[i]), int(last.actions[i]))
            self.blocked_moves.append((int(i), int(last.cells[i]), int(last.actions[i])))
            blocked.append((int(i), int(last.cells[i]), int(last.targets[i])))
        return blocked

    def _made_way(self, before: np.ndarray, now: np.ndarray, target: np.ndarray) -> bool:
        """Whether a boat got at least MIN_WAY_CELLS of a cell closer to its target."""
        way = distance_m(*before, *target) - distance_m(*now, *target)
        return bool(way >= MIN_WAY_CELLS * self.site.cell_size_m)

    def _fuse(self, cells: np.ndarray, present: np.ndarray, items: np.ndarray) -> None:
        item_cells = items[None] if items.size else np.full((1, 1), -1, np.int64)
        if self.step == 0:
            self.belief.reset(np.array([0]))
            self.belief.update(cells[None], item_cells, envs=np.array([0]), present=present[None])
        else:
            self.belief.update(cells[None], item_cells, present=present[None])

    def _waypoints(self, targets: np.ndarray, cells: np.ndarray) -> tuple[np.ndarray, list[int]]:
        """Cell centres of the targets; a target outside the water area becomes 'stay'."""
        rows, cols = np.divmod(targets, self.grid.shape[1])
        lat, lon = self.site.geo.cell_to_latlon(rows, cols)
        out = np.stack([np.asarray(lat, float), np.asarray(lon, float)], axis=1)
        refused = [i for i in range(len(targets)) if not self.site.fence.contains(*out[i])]
        for i in refused:  # a water cell whose centre lies a hair outside the polygon: hold
            targets[i] = cells[i]
            out[i] = self.site.geo.cell_to_latlon(*divmod(int(cells[i]), self.grid.shape[1]))
        return out, refused
