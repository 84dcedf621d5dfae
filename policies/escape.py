"""Leaving a loop: an agent that keeps sailing among the same few cells heads, for a while,
along the water to the nearest thing worth reaching.

A fleet that picks each move from learned values alone can lock into a loop. The typical
case is trash on the far side of a pontoon: the best-valued move points across the pontoon
and is never allowed, so the best allowed move alternates between two cells of the same lane.
In the field (Antibes, seed 1) the generalist's two cleaners shuttled in one lane for 90
steps beside 57 known items. In the grid world, with the field's launch cells, this happened in
about a quarter of the episodes on that site.

The rule is :class:`LoopEscape`. An agent whose trail (the shared belief's last ten cells)
holds at most ``max_distinct`` different cells is looping. It then takes, each step, the
allowed move that most shortens its sailing distance (over water, around piers) to:

* the nearest known trash, for a cleaner while any is known and reachable;
* otherwise the nearest uncovered water.

It does so until it gets there (distance 0) or ``max_steps`` steps have passed. Then the
policy's own scores decide again. The rule reads only what every policy sees (positions and
the shared belief). Its memory is how many escape steps each agent has left; an episode's
memory starts afresh at its step 0, and a resumed mission starts with none.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sim import FleetState

LOOP_DISTINCT_CELLS = 3  # a full trail over at most this many cells is a loop
ESCAPE_STEPS = 30  # the longest an escape lasts (about a lane's length and back on a site)


@dataclass
class LoopEscape:
    """Overrides the move scores of looping agents with a sailing-distance escape.

    Args:
        max_distinct: a full trail with at most this many distinct cells is a loop.
        max_steps: how many steps an escape lasts at most.
    """

    max_distinct: int = LOOP_DISTINCT_CELLS
    max_steps: int = ESCAPE_STEPS
    steps_left: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.int64))

    def __post_init__(self) -> None:
        if self.max_distinct < 1 or self.max_steps < 1:
            raise ValueError(f"LoopEscape: max_distinct and max_steps must be >= 1, got "
                             f"{self.max_distinct} and {self.max_steps}")

    def reset(self, state: FleetState, envs: np.ndarray | None = None) -> None:
        """Forget the escapes of the given episodes (all if None)."""
        if self.steps_left.shape != state.positions.shape:
            self.steps_left = np.zeros(state.positions.shape, np.int64)
        else:
            self.steps_left[slice(None) if envs is None else envs] = 0

    def scores(self, state: FleetState, scores: np.ndarray) -> np.ndarray:
        """``scores`` (E, N, 8) with each escaping agent's row replaced by minus the sailing
        distance from each move's target to its escape goal; advances the escapes a step."""
        if self.steps_left.shape != state.positions.shape:
            self.reset(state)
        self.steps_left[np.asarray(state.step) == 0] = 0  # a new episode in that row
        looping = self.looping(state) & (self.steps_left == 0)
        if not (looping.any() or self.steps_left.any()):
            return scores
        distance = self.goal_distance(state)  # (E, N, 9): here, then the 8 moves' targets
        arrived = distance[:, :, 0] == 0
        self.steps_left[looping & ~arrived] = self.max_steps
        self.steps_left[arrived] = 0
        escaping = self.steps_left > 0
        self.steps_left[escaping] -= 1
        return np.where(escaping[:, :, None], -distance[:, :, 1:], scores)

    def looping(self, state: FleetState) -> np.ndarray:
        """(E, N) agents whose full trail holds at most ``max_distinct`` distinct cells."""
        trail = np.sort(state.belief.trail, axis=2)
        distinct = 1 + (np.diff(trail, axis=2) != 0).sum(axis=2)
        return (trail[:, :, 0] >= 0) & (distinct <= self.max_distinct)

    @staticmethod
    def goal_distance(state: FleetState) -> np.ndarray:
        """(E, N, 9) sailing distance to each agent's escape goal from its cell and from the
        target of each of its 8 moves (an invalid move's target is its own cell)."""
        n_envs, n_agents = state.positions.shape
        cells = np.concatenate([state.positions[:, :, None],
                                state.moves.targets_or_here(state.positions)], axis=2)
        flat = cells.reshape(n_envs, -1)
        belief = state.belief
        to_trash = belief.known_trash_path_distance(flat).reshape(n_envs, n_agents, 9)
        to_uncovered = belief.unexplored_path_distance(flat).reshape(n_envs, n_agents, 9)
        known: np.ndarray = np.any(belief.model[:, :-1] > 0, axis=1)[:, None]
        chase_trash = state.fleet.is_cleaner[None, :] & known & np.isfinite(to_trash[:, :, 0])
        return np.where(chase_trash[:, :, None], to_trash, to_uncovered)
