"""The paper's random-walker baseline (the authors' ``WanderingAgent`` in ``NRRA.py``).

Each vehicle keeps its heading while that move is allowed; when it is blocked (land, map edge,
or a cell another vehicle holds or claimed) it draws a new heading uniformly among the allowed
moves other than the reverse of the old one. Only when the reverse is the sole allowed move
does it turn back (the authors' code would fail there). The first heading of an episode is any
allowed move. Trash is ignored.
"""

from __future__ import annotations

import numpy as np

from sim import N_ACTIONS, FleetState
from sim.moves import pick_random

from .base import HeadingPolicy, RandomSource

_NONE = -1  # no heading yet (start of an episode)


class RandomWalkerPolicy(HeadingPolicy):
    """Straight runs with random non-reversing turns at obstacles, batched over episodes."""

    name = "random_walker"

    def __init__(self, seed: int | None = None):
        super().__init__(seed)
        self.heading: np.ndarray | None = None  # (E, N) action index or _NONE

    def reset(self, state: FleetState, envs: np.ndarray | None = None) -> None:
        super().reset(state, envs)
        shape = state.positions.shape
        if envs is None or self.heading is None or self.heading.shape != shape:
            self.heading = np.full(shape, _NONE, np.int64)
        else:
            self.heading[np.asarray(envs, np.int64)] = _NONE

    def _choose(self, agent: int, allowed: np.ndarray, rng: RandomSource) -> np.ndarray:
        assert self.heading is not None  # act resets the headings before the first choice
        env = np.arange(allowed.shape[0])
        heading = self.heading[:, agent]
        has_heading = heading != _NONE
        keep = has_heading & allowed[env, np.maximum(heading, 0)]

        reverse = (heading + N_ACTIONS // 2) % N_ACTIONS
        not_reverse = ~(has_heading[:, None] & (np.arange(N_ACTIONS) == reverse[:, None]))
        candidates = allowed & not_reverse
        candidates = np.where(candidates.any(axis=1, keepdims=True), candidates, allowed)
        action = np.where(keep, heading, pick_random(candidates, rng))

        moved = action >= 0
        self.heading[moved, agent] = action[moved]
        return action
