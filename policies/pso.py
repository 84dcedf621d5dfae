"""The paper's particle-swarm baseline, batched over episodes.

Each vehicle is a particle with a velocity (row, col) in cells. Every step

    v <- v + c1*u1*(best_local - p) + c2*u2*(argmax Y_hat - p)
           + c3*u3*(nearest uncovered water - p) + c4*u4*(nearest Y_hat > 0 - p),

u ~ U(0, 1) from the policy's own stream of each episode, then v is rescaled to the vehicle's move length
(that rescaled v is the inertia the next step adds to, as in the authors' ``PSO_no_GP``). The
allowed move whose direction is closest to v (largest cosine) wins, through the shared masking.

Coefficient sets (c1, c2, c3, c4), docs/world.md "Baselines": scouts explore with
(0.5, 0, 3.2697, 0) up to step 75 or while no trash is known and exploit with
(3.6845, 1.5614, 0, 3.6703) after; cleaners use (0, 2, 0, 3) once any trash is known, else the
scouts' exploration set.

``best_local`` is where the vehicle saw the most trash: the cell it stood on when the model's
count inside its own disc was largest (ties move it to the newer cell, as the authors' ``>=``).
A target that does not exist (nothing uncovered, no trash known) contributes nothing.
"""

from __future__ import annotations

from typing import cast

import numpy as np

from sim import ACTION_DELTAS, FleetState
from sim.moves import pick_best
from sim.nearest import nearest_flagged

from .base import Policy, RandomSource

Coefficients = tuple[float, float, float, float]

# unit direction of every action, for the cosine between a move and the velocity
_DIRECTIONS = ACTION_DELTAS / np.linalg.norm(ACTION_DELTAS, axis=1, keepdims=True)


class PSOPolicy(Policy):
    """Particle swarm with per-episode velocities and best-seen locations.

    Args:
        seed: seed of the policy's own streams (the u draws and tie breaking).
        explore: scouts' (and trash-less cleaners') coefficients.
        exploit: scouts' coefficients after ``switch_step`` once trash is known.
        clean: cleaners' coefficients once trash is known.
        switch_step: last step (steps taken so far) at which scouts still explore.
    """

    name = "pso"

    def __init__(
        self,
        seed: int | None = None,
        explore: Coefficients = (0.5, 0.0, 3.2697, 0.0),
        exploit: Coefficients = (3.6845, 1.5614, 0.0, 3.6703),
        clean: Coefficients = (0.0, 2.0, 0.0, 3.0),
        switch_step: int = 75,
    ):
        super().__init__(seed)
        self.explore = np.asarray(explore, float)
        self.exploit = np.asarray(exploit, float)
        self.clean = np.asarray(clean, float)
        self.switch_step = switch_step
        self.velocity: np.ndarray | None = None  # (E, N, 2) float
        self.best_measure: np.ndarray | None = None  # (E, N) most trash seen in own disc
        self.best_cell: np.ndarray | None = None  # (E, N) flat cell where it was seen, -1 none

    # -- per-episode memory ------------------------------------------------------------------
    def reset(self, state: FleetState, envs: np.ndarray | None = None) -> None:
        super().reset(state, None if not self._sized_for(state) else envs)
        if envs is None or not self._sized_for(state):
            n_envs, n_agents = state.positions.shape
            self.velocity = np.zeros((n_envs, n_agents, 2))
            self.best_measure = np.zeros((n_envs, n_agents), np.int64)
            self.best_cell = np.full((n_envs, n_agents), -1, np.int64)
            return
        # _sized_for held: the memory was made by an earlier reset
        assert self.velocity is not None and self.best_measure is not None
        assert self.best_cell is not None
        envs = np.asarray(envs, np.int64)
        self.velocity[envs] = 0.0
        self.best_measure[envs] = 0
        self.best_cell[envs] = -1

    def _sized_for(self, state: FleetState) -> bool:
        return self.velocity is not None and self.velocity.shape[:2] == state.positions.shape

    # -- decision ----------------------------------------------------------------------------
    def act(self, state: FleetState) -> np.ndarray:
        if not self._sized_for(state):
            self.reset(state)
        rng = self.random_source(state)
        self._remember_best(state)
        velocity = self._update_velocity(state, rng)
        scores = velocity @ _DIRECTIONS.T  # (E, N, 8); |v| is the same for every move
        return state.decide(lambda agent, allowed, _t: pick_best(scores[:, agent], allowed, rng))

    def coefficients(self, state: FleetState) -> np.ndarray:
        """(E, N, 4) the coefficient set each vehicle uses this step."""
        # numpy's stub types any(axis=...) as "bool | array"; over axis 1 of (E, C) it is (E,)
        known_rows = cast(np.ndarray, (state.belief.model[:, :-1] > 0).any(axis=1))
        known = known_rows[:, None, None]  # (E, 1, 1)
        late = (state.step > self.switch_step)[:, None, None]
        scout = np.where(known & late, self.exploit, self.explore)
        cleaner = np.where(known, self.clean, self.explore)
        return np.where(state.fleet.is_cleaner[None, :, None], cleaner, scout)

    def _remember_best(self, state: FleetState) -> None:
        assert self.best_measure is not None and self.best_cell is not None  # act resets first
        belief = state.belief
        disc = belief.discs(state.positions)  # (E, N, D), padded with the always-zero sentinel
        env = np.arange(state.n_envs)[:, None, None]
        measure = belief.model[env, disc].sum(axis=2, dtype=np.int64)
        better = measure >= self.best_measure
        self.best_measure[better] = measure[better]
        self.best_cell[better] = state.positions[better]

    def _update_velocity(self, state: FleetState, rng: RandomSource) -> np.ndarray:
        grid, belief, positions = state.grid, state.belief, state.positions
        n_envs, n_agents = positions.shape
        coeffs = self.coefficients(state)
        model = belief.model[:, :-1]

        assert self.best_cell is not None  # act resets first
        argmax = np.broadcast_to(model.argmax(axis=1)[:, None], positions.shape)
        nearest_trash = belief.nearest_known_trash(positions)
        nearest_uncovered = self._nearest_uncovered(state, coeffs[..., 2] > 0)
        targets = np.stack([self.best_cell, argmax, nearest_uncovered, nearest_trash], axis=2)

        here = grid.cell_of(positions)[:, :, None, :]  # (E, N, 1, 2)
        offsets = np.where((targets >= 0)[..., None], grid.cell_of(targets) - here, 0)
        pull = coeffs * rng.random((n_envs, n_agents, 4))
        velocity = self.velocity + (pull[..., None] * offsets).sum(axis=2)
        norm = np.linalg.norm(velocity, axis=2, keepdims=True)
        speed = state.fleet.speed[None, :, None]
        # a zero velocity has no direction: keep it zero, every move then ties
        self.velocity = np.where(norm > 0, velocity / np.where(norm > 0, norm, 1.0) * speed, 0.0)
        return self.velocity

    @staticmethod
    def _nearest_uncovered(state: FleetState, needed: np.ndarray) -> np.ndarray:
        """(E, N) nearest uncovered water cell (-1 if none or not ``needed``).

        Only episodes where some vehicle uses the coverage term are searched: the query's
        cost follows the uncovered area, the largest set any baseline searches.
        """
        out = np.full(state.positions.shape, -1, np.int64)
        rows = np.flatnonzero(needed.any(axis=1))
        if rows.size:
            water = state.grid.mask_flat
            flags = ~state.belief.coverage[rows, :-1] & water
            _, nearest = nearest_flagged(flags, state.positions[rows], state.grid.shape[1])
            out[rows] = np.where(needed[rows], nearest, -1)
        return out
