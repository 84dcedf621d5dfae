"""The 6-channel observation of docs/world.md, values in [0, 1].

Channels 0-3 are the same for every agent of a step and are built once per episode
(``shared``); channels 4-5 depend on the observer (``own``). ``dense()`` concatenates them
into the (E, N, 6, H, W) tensor a network reads.

0. M - 0.5*U            1-3. Y_hat at t, t-1, t-2, each divided by (its max + 1e-5)
4. the observer's trail  5. other vehicles: scouts 0.5, cleaners 1.0, own cell 0

The builder writes into buffers it reuses from step to step (the per-agent channels are
sparse, so it clears only what it wrote last time): an Observation is valid until the next
``build``; copy it to keep it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .belief import SharedBelief
from .team import CLEANER

N_CHANNELS = 6
SCOUT_MARK, CLEANER_MARK = 0.5, 1.0


@dataclass
class Observation:
    """shared: (E, 4, H, W) float32; own: (E, N, 2, H, W) float32."""

    shared: np.ndarray
    own: np.ndarray

    def dense(self) -> np.ndarray:
        """(E, N, 6, H, W) float32, each agent's full observation (a new array)."""
        n_envs, n_agents = self.own.shape[:2]
        shared = np.broadcast_to(self.shared[:, None], (n_envs, n_agents, *self.shared.shape[1:]))
        return np.concatenate([shared, self.own], axis=2)

    def agent(self, index: int) -> np.ndarray:
        """(E, 6, H, W) observation of one agent (a new array)."""
        return np.concatenate([self.shared, self.own[:, index]], axis=1)


def trail_values(filled: np.ndarray, length: int) -> np.ndarray:
    """(…,) trail lengths n -> (…, length) values of right-aligned trail slots.

    The newest cell is 1.0 and the n cells get linspace(0, 1, n+1)[1:], oldest smallest;
    empty slots get 0.
    """
    rank = np.arange(length) - (length - filled[..., None])
    return np.where(rank >= 0, (rank + 1) / np.maximum(filled[..., None], 1), 0.0)


def shared_channels(belief: SharedBelief, out: np.ndarray | None = None) -> np.ndarray:
    """(E, 4, H*W) float32 channels 0-3 of every episode (written into ``out`` if given)."""
    n = belief.grid.n_cells
    if out is None:
        out = np.empty((belief.n_envs, 4, n), np.float32)
    mask = belief.grid.mask_flat.astype(np.float32)
    np.copyto(out[:, 0], np.where(belief.coverage[:, :n], mask - 0.5, mask))
    for lag in range(3):
        model = belief.model_at(lag)[:, :n]
        scale = 1.0 / (model.max(axis=1, keepdims=True).astype(np.float32) + 1e-5)
        np.multiply(model, scale, out=out[:, 1 + lag])
    return out


class ObservationBuilder:
    """Builds observations of one belief's episodes into reused buffers."""

    def __init__(self, belief: SharedBelief):
        self.belief = belief
        grid, fleet = belief.grid, belief.fleet
        n_envs, n_agents, n = belief.n_envs, fleet.n, grid.n_cells
        self.shared = np.zeros((n_envs, 4, n), np.float32)
        self.own = np.zeros((n_envs, n_agents, 2, n + 1), np.float32)
        self._written_trail = np.full((n_envs, n_agents, belief.trail.shape[2]), n, np.int64)
        self._written_others = np.full((n_envs, n_agents, n_agents), n, np.int64)
        marks = np.where(fleet.team == CLEANER, CLEANER_MARK, SCOUT_MARK).astype(np.float32)
        # row a: what observer a sees of every vehicle (itself 0)
        self._marks = np.where(np.eye(n_agents, dtype=bool), 0.0, marks[None, :]).astype(np.float32)

    def build(self, positions: np.ndarray) -> Observation:
        self._fill_shared()
        self._fill_own(positions)
        h, w = self.belief.grid.shape
        n_envs, n_agents = positions.shape
        own = self.own[..., :-1].reshape(n_envs, n_agents, 2, h, w)
        return Observation(self.shared.reshape(n_envs, 4, h, w), own)

    def _fill_shared(self) -> None:
        shared_channels(self.belief, out=self.shared)

    def _fill_own(self, positions: np.ndarray) -> None:
        own, n = self.own, self.belief.grid.n_cells
        env = np.arange(positions.shape[0])[:, None, None]
        agent = np.arange(positions.shape[1])[None, :, None]
        own[env, agent, 0, self._written_trail] = 0.0
        own[env, agent, 1, self._written_others] = 0.0
        trail = self.belief.trail
        filled = (trail >= 0).sum(axis=2)
        cells = np.where(trail >= 0, trail, n)
        # later slots are newer and must win when a cell repeats: write slot by slot
        values = trail_values(filled, trail.shape[2]).astype(np.float32)
        for k in range(trail.shape[2]):
            own[env[..., 0], agent[..., 0], 0, cells[:, :, k]] = values[:, :, k]
        others = np.broadcast_to(positions[:, None, :], self._written_others.shape)
        own[env, agent, 1, others] = self._marks[None]
        own[..., n] = 0.0
        self._written_trail = cells
        self._written_others = others.copy()


def build_observation(belief: SharedBelief, positions: np.ndarray) -> Observation:
    """All agents' observations of every episode (buffers reused per belief)."""
    builder = belief.__dict__.get("_observation_builder")
    if builder is None:
        builder = belief.__dict__["_observation_builder"] = ObservationBuilder(belief)
    return builder.build(positions)
