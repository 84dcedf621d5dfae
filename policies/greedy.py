"""The paper's one-step greedy baseline, batched over episodes.

Every valid target p of an agent is scored as in the published code (docs/world.md, "Baselines"):

* all agents: ``-d(p)``, the land-blind Euclidean distance from p to the nearest cell the shared
  model marks as holding trash (0 when p holds known trash or nothing is known); or, as the
  authors' code scores it (``trash_target="agent"``, :class:`AuthorsCodeGreedyPolicy`),
  ``-|p - c|`` with c the known trash nearest the agent's *current* cell, the same c for all
  its moves (docs/world.md, "Where the paper and its published code differ");
* scouts: ``+ w * (uncovered water cells in the vision disc around p)``, w = 2 while at most 80%
  of the water is covered, else 1;
* cleaners: ``+ 50 * Y_hat(p)``.

The distance ignores land on purpose: that is what traps this baseline in Scenario B's lanes,
the paper's point. Cleaners decide first and claimed cells are masked (``FleetState.decide``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sim import FleetState
from sim.moves import pick_best

from .base import Policy


class GreedyPolicy(Policy):
    """One-step look-ahead on the shared model; ties broken at random.

    Args:
        seed: seed of the policy's own streams (tie breaking only; one stream per episode).
        trash_weight: weight of ``Y_hat(p)`` for cleaners (the paper's c_delta, 50).
        explore_weights: (w while covered fraction <= switch, w after) for scouts.
        coverage_switch: covered fraction above which the second explore weight is used.
        trash_target: ``"move"`` (the distance term is ``-d(p)``: each move's target to the
            known trash nearest *it*) or ``"agent"`` (``-|p - c|``: to the known trash c
            nearest the agent's current cell, row-major first among equals, as in the
            authors' code).
    """

    name = "greedy"
    TRASH_TARGETS = ("move", "agent")

    def __init__(
        self,
        seed: int | None = None,
        trash_weight: float = 50.0,
        explore_weights: tuple[float, float] = (2.0, 1.0),
        coverage_switch: float = 0.8,
        trash_target: str = "move",
    ):
        super().__init__(seed)
        if trash_target not in self.TRASH_TARGETS:
            raise ValueError(f"trash_target must be one of {self.TRASH_TARGETS}, got {trash_target!r}")
        self.trash_weight = trash_weight
        self.explore_weights = explore_weights
        self.coverage_switch = coverage_switch
        self.trash_target = trash_target

    def act(self, state: FleetState) -> np.ndarray:
        scores = self.scores(state)
        rng = self.random_source(state)
        return state.decide(lambda agent, allowed, _t: pick_best(scores[:, agent], allowed, rng))

    def scores(self, state: FleetState) -> np.ndarray:
        """(E, N, 8) score of every move of every agent (meaningless where the move is invalid).

        Scores depend on the belief only, never on what other agents pick this step, so they
        are computed for the whole fleet at once, before the sequential masking.
        """
        fleet, belief = state.fleet, state.belief
        n_envs = state.positions.shape[0]
        query = state.moves.targets_or_here(state.positions)  # (E, N, 8), masked later
        scores = -self._trash_distance(state, query)

        model = belief.model
        env = np.arange(n_envs)[:, None, None]
        cleaners = fleet.is_cleaner
        scores[:, cleaners] += self.trash_weight * model[env, query[:, cleaners]]

        scouts = np.flatnonzero(fleet.is_scout)
        if scouts.size:
            early, late = self.explore_weights
            weight = np.where(belief.covered_fraction <= self.coverage_switch, early, late)
            uncovered = _uncovered_water(state)
            for a in scouts:  # each scout may have its own radius, hence its own disc table
                disc = state.grid.disc_table(fleet.radius[a])[query[:, a]]  # (E, 8, D)
                seen = uncovered[np.arange(n_envs)[:, None, None], disc].sum(axis=2)
                scores[:, a] += weight[:, None] * seen
        return scores

    def _trash_distance(self, state: FleetState, query: np.ndarray) -> np.ndarray:
        """(E, N, 8) distance term of each move's target ``query`` (0 while nothing is known)."""
        n_envs, n_agents, n_moves = query.shape
        if self.trash_target == "move":
            distance = state.belief.known_trash_distance(query.reshape(n_envs, -1))
            return distance.reshape(n_envs, n_agents, n_moves)
        target = state.belief.nearest_known_trash(state.positions)  # (E, N)
        offset = state.grid.cell_of(query) - state.grid.cell_of(target)[:, :, None]
        return np.where(target[..., None] >= 0, np.hypot(offset[..., 0], offset[..., 1]), 0.0)


class AuthorsCodeGreedyPolicy(GreedyPolicy):
    """Greedy as the authors' published code scores moves: ``trash_target="agent"``.

    With preset ``authors_code`` and ``--episodes-from authors`` it is the configuration that
    reproduces the paper's Greedy row (docs/world.md); ``greedy`` keeps ``-d(p)``.
    """

    name = "greedy_authors_code"

    def __init__(self, seed: int | None = None, **options: Any):
        super().__init__(seed, trash_target="agent", **options)


def _uncovered_water(state: FleetState) -> np.ndarray:
    """(E, H*W + 1) True on water not yet covered; the sentinel column (disc padding) is False."""
    water = np.append(state.grid.mask_flat, False)
    return ~state.belief.coverage & water
