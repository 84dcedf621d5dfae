"""The paper's one-step greedy baseline, batched over episodes.

Every valid target p of an agent is scored as in the published code (docs/world.md, "Baselines"):

* all agents: ``-d(p)``, the land-blind Euclidean distance from p to the nearest cell the shared
  model marks as holding trash (0 when p holds known trash or nothing is known);
* scouts: ``+ w * (uncovered water cells in the vision disc around p)``, w = 2 while at most 80%
  of the water is covered, else 1;
* cleaners: ``+ 50 * Y_hat(p)``.

The distance ignores land on purpose: that is what traps this baseline in Scenario B's lanes,
the paper's point. Cleaners decide first and claimed cells are masked (``FleetState.decide``).
"""

from __future__ import annotations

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
    """

    name = "greedy"

    def __init__(
        self,
        seed: int | None = None,
        trash_weight: float = 50.0,
        explore_weights: tuple[float, float] = (2.0, 1.0),
        coverage_switch: float = 0.8,
    ):
        super().__init__(seed)
        self.trash_weight = trash_weight
        self.explore_weights = explore_weights
        self.coverage_switch = coverage_switch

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
        n_envs, n_agents = state.positions.shape
        query = state.moves.targets_or_here(state.positions)  # (E, N, 8), masked later
        distance = belief.known_trash_distance(query.reshape(n_envs, -1))
        scores = -distance.reshape(n_envs, n_agents, -1)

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


def _uncovered_water(state: FleetState) -> np.ndarray:
    """(E, H*W + 1) True on water not yet covered; the sentinel column (disc padding) is False."""
    water = np.append(state.grid.mask_flat, False)
    return ~state.belief.coverage & water
