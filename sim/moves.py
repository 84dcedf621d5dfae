"""The one conflict-masking routine: every move any policy or the world makes goes through it.

Agents decide one after another (cleaners first, the paper's safety coordination
constraint). A cell is blocked for the deciding agent when an agent that already decided
targets it, or when an agent that has not decided yet is standing on it. Because an earlier
agent can never target a later agent's current cell, two vehicles can never swap nodes, and
an agent with no allowed move can always stay where it is.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import lru_cache
from typing import Protocol

import numpy as np

from .config import Fleet
from .grid import STAY, Grid, move_table_bytes

# chooser(agent, allowed (E, 8) bool, targets (E, 8) flat or -1) -> (E,) action or STAY
Chooser = Callable[[int, np.ndarray, np.ndarray], np.ndarray]


class UniformSource(Protocol):
    """What the tie-breaking draws need: ``random(shape)`` -> uniform floats in [0, 1).

    An ``np.random.Generator`` is one; so are the policies' per-episode streams
    (``policies.base.EpisodeStreams``), which draw row e from episode e's own generator.
    """

    def random(self, size: tuple[int, ...], /) -> np.ndarray: ...


@lru_cache(maxsize=64)
def other_agents(n_agents: int) -> tuple[np.ndarray, ...]:
    """For each agent, the indices of every other agent (np.delete costs ~15 us a call)."""
    return tuple(np.array([j for j in range(n_agents) if j != i], np.intp) for i in range(n_agents))


class MoveTables:
    """Per-agent move tables of a fleet on a grid (one table per speed, shared)."""

    def __init__(self, grid: Grid, fleet: Fleet):
        self.grid, self.fleet = grid, fleet
        self.per_agent = [grid.move_table(int(s), hop_over_land=fleet.hop_over_land)
                          for s in fleet.speed]
        # (N, n_cells, 8): every agent's table, for the whole fleet's targets in one gather
        self._stacked = np.stack(self.per_agent)
        self._agent_index = np.arange(fleet.n)[None, :]
        self._own_table = [False] * fleet.n  # per_agent[i] is still the grid's shared table

    def block(self, agent: int, cell: int, action: int) -> None:
        """Make one move of one agent invalid from now on (a move the real boat could not
        sail). The grid's tables are shared, so the agent's table is copied first."""
        if not self._own_table[agent]:
            self.per_agent[agent] = self.per_agent[agent].copy()
            self._own_table[agent] = True
        self.per_agent[agent][cell, action] = -1
        self._stacked[agent, cell, action] = -1

    @staticmethod
    def stacked_bytes(n_cells: int, n_agents: int) -> int:
        """Bytes of the (N, n_cells, 8) stacked copy made here (the grid's per-speed tables,
        :func:`sim.grid.move_table_bytes` each, are counted by the grid)."""
        return n_agents * move_table_bytes(n_cells)

    def targets(self, agent: int, cells: np.ndarray) -> np.ndarray:
        """(E,) flat cells of one agent -> (E, 8) targets (-1 where the move is invalid)."""
        return self.per_agent[agent][cells]

    def all_targets(self, positions: np.ndarray) -> np.ndarray:
        """(E, N) flat cells of the fleet -> (E, N, 8) targets (-1 where the move is invalid)."""
        return self._stacked[self._agent_index, positions]

    def targets_or_here(self, positions: np.ndarray) -> np.ndarray:
        """:meth:`all_targets` with each invalid move's target replaced by the agent's own
        cell, so that every entry is a real cell to look up (the caller masks invalid moves)."""
        targets = self.all_targets(positions)
        return np.where(targets >= 0, targets, positions[:, :, None])


def resolve_moves(
    tables: MoveTables,
    positions: np.ndarray,
    choose: Chooser,
    present: np.ndarray | None = None,
    deciding: np.ndarray | None = None,
) -> np.ndarray:
    """Let each agent choose, in decision order, among the moves still allowed.

    Args:
        tables: the fleet's move tables.
        positions: (E, N) flat cells now.
        choose: picks one allowed action per episode for one agent (or STAY).
        present: (E, N) bool, vehicles taking part (default all). An absent vehicle (a boat
            whose link is lost) neither moves nor blocks its cell.
        deciding: (N,) bool, the agents chosen for here (default all). The others keep the
            cell given in ``positions`` and block it, as agents that already decided; this is
            how one team decides after another with exactly the constraints of a joint pass.

    Returns:
        (E, N) actions actually taken: the chosen action where it was allowed, else STAY.
    """
    n_envs, n_agents = positions.shape
    if n_envs == 1:
        return _resolve_one(tables, positions, choose, present, deciding)
    env = np.arange(n_envs)
    actions = np.full((n_envs, n_agents), STAY, np.int64)
    # undecided agents block their current cell; absent ones block nothing
    claimed = positions.copy() if present is None else np.where(present, positions, -2)
    others_of = other_agents(n_agents)
    all_targets = tables.all_targets(positions)
    for agent in tables.fleet.decision_order:
        if deciding is not None and not deciding[agent]:
            continue
        targets = all_targets[:, agent]
        others = claimed[:, others_of[agent]]
        allowed = (targets >= 0) & (targets[:, :, None] != others[:, None, :]).all(axis=2)
        if present is not None:
            allowed &= present[:, agent : agent + 1]
        chosen = np.asarray(choose(int(agent), allowed, targets), dtype=np.int64)
        ok = (chosen >= 0) & (chosen < allowed.shape[1])
        ok[ok] = allowed[env[ok], chosen[ok]]
        actions[ok, agent] = chosen[ok]
        claimed[ok, agent] = targets[env[ok], chosen[ok]]
    return actions


def _resolve_one(
    tables: MoveTables, positions: np.ndarray, choose: Chooser,
    present: np.ndarray | None, deciding: np.ndarray | None,
) -> np.ndarray:
    """:func:`resolve_moves` for one episode (a field decision), the same rules in plain
    Python: a few agents' 8 moves are cheaper to walk than numpy's per-call cost (~70 us of
    small array operations for 4 agents)."""
    n_agents = positions.shape[1]
    taking_part = [True] * n_agents if present is None else present[0].tolist()
    claimed = [cell if part else -2 for cell, part in zip(positions[0].tolist(), taking_part, strict=True)]
    actions = [STAY] * n_agents
    all_targets = tables.all_targets(positions)  # (1, N, 8)
    for agent in tables.fleet.decision_order:
        if deciding is not None and not deciding[agent]:
            continue
        targets = all_targets[:, agent]
        blocked = claimed[:agent] + claimed[agent + 1:]
        allowed = [taking_part[agent] and cell >= 0 and cell not in blocked for cell in targets[0].tolist()]
        chosen = int(np.asarray(choose(agent, np.array([allowed]), targets))[0])
        if 0 <= chosen < len(allowed) and allowed[chosen]:
            actions[agent] = chosen
            claimed[agent] = int(targets[0, chosen])
    return np.array([actions], np.int64)


def apply_moves(tables: MoveTables, positions: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """(E, N) positions and resolved actions (STAY allowed) -> (E, N) new positions."""
    new = positions.copy()
    for agent in range(positions.shape[1]):
        a = actions[:, agent]
        moving = a >= 0
        new[moving, agent] = tables.targets(agent, positions[moving, agent])[
            np.arange(moving.sum()), a[moving]
        ]
    return new


def pick_best(scores: np.ndarray, allowed: np.ndarray, rng: UniformSource) -> np.ndarray:
    """Argmax over allowed actions with ties broken uniformly at random; STAY if none allowed."""
    if scores.shape[0] == 1:
        return _pick_best_one(scores[0].tolist(), allowed[0].tolist(), rng.random(scores.shape))
    masked = np.where(allowed, scores, -np.inf)
    best = masked.max(axis=1, keepdims=True)
    ties = allowed & (masked == best)
    keys = np.where(ties, rng.random(scores.shape), -1.0)
    choice = keys.argmax(axis=1)
    return np.where(allowed.any(axis=1), choice, STAY)


def _pick_best_one(scores: list[float], allowed: list[bool], keys: np.ndarray) -> np.ndarray:
    """:func:`pick_best` for one episode, in plain Python (a fleet decision's 8 moves are
    cheaper to walk than to hand to numpy), with the same draws and the same choice: the
    allowed move with the best score, among ties the one with the largest key."""
    keys_ = keys[0].tolist()
    best, best_key, choice = -np.inf, -1.0, STAY
    for move, (score, ok, key) in enumerate(zip(scores, allowed, keys_, strict=True)):
        if ok and (score > best or (score == best and key > best_key) or choice == STAY):
            best, best_key, choice = score, key, move
    return np.array([choice])


def pick_random(allowed: np.ndarray, rng: UniformSource) -> np.ndarray:
    """A uniformly random allowed action per episode; STAY if none allowed."""
    return pick_best(np.zeros(allowed.shape), allowed, rng)
