"""The paper's lawn-mower baseline: a back-and-forth sweep that ignores trash.

Each vehicle has a heading h (any of the 8 actions, drawn per episode from the policy's own
generator) and runs the authors' finite-state machine (``LawnMower.py``), with "obstacle"
meaning "move not allowed" (land, map edge or a cell another vehicle holds or claimed):

    FORWARD  along h; blocked: TURN if h-90deg is free, else RECEED
    TURN     along h-90deg for 2 steps (fewer if blocked), then REVERSE
    REVERSE  along h+180deg; blocked: TURN2 if h-90deg is free, else RECEED2
    TURN2    along h-90deg for 2 steps (fewer if blocked), then FORWARD
    RECEED   along h+180deg until h-90deg is free, then TURN
    RECEED2  along h until h-90deg is free, then TURN2

If the move of the new state is blocked, the heading turns by -90deg and the state becomes
FORWARD (the authors' rule). Their code then sends that move even if it is blocked too; here
masking forbids that, so the heading keeps turning by -90deg (at most 4 headings) and, if all
four are blocked, the vehicle takes a random allowed move and makes it its heading.
"""

from __future__ import annotations

import numpy as np

from sim import N_ACTIONS, STAY, FleetState
from sim.moves import pick_random

from .base import HeadingPolicy, RandomSource

FORWARD, TURN, REVERSE, TURN2, RECEED, RECEED2 = range(6)
# move of each state relative to the heading, in action steps of 45deg
_OFFSET = np.array([0, -2, 4, -2, 4, 0])
_PERPENDICULAR = -2


class LawnMowerPolicy(HeadingPolicy):
    """Per-vehicle sweep state machines, batched over episodes."""

    name = "lawn_mower"

    def __init__(self, seed: int | None = None):
        super().__init__(seed)
        self.heading: np.ndarray | None = None  # (E, N) action index
        self.mode: np.ndarray | None = None  # (E, N) FSM state
        self.turn_count: np.ndarray | None = None  # (E, N) steps already turned

    def reset(self, state: FleetState, envs: np.ndarray | None = None) -> None:
        shape = state.positions.shape
        if envs is None or self.heading is None or self.heading.shape != shape:
            super().reset(state)
            self.heading = self.random_source(state).integers(0, N_ACTIONS, shape)
            self.mode = np.full(shape, FORWARD, np.int64)
            self.turn_count = np.zeros(shape, np.int64)
            return
        super().reset(state, envs)
        assert self.mode is not None and self.turn_count is not None  # made with the heading
        envs = np.asarray(envs, np.int64)
        self.heading[envs] = self.random_source(state).rows(envs).integers(
            0, N_ACTIONS, (len(envs), shape[1]))
        self.mode[envs] = FORWARD
        self.turn_count[envs] = 0

    def _choose(self, agent: int, allowed: np.ndarray, rng: RandomSource) -> np.ndarray:
        # act resets the sweep state before the first choice
        assert self.heading is not None and self.mode is not None and self.turn_count is not None
        env = np.arange(allowed.shape[0])
        h, mode, count = self.heading[:, agent], self.mode[:, agent], self.turn_count[:, agent]

        def blocked(action: np.ndarray) -> np.ndarray:
            return ~allowed[env, action % N_ACTIONS]

        obstacle = blocked(h + _OFFSET[mode])
        side_free = ~blocked(h + _PERPENDICULAR)
        turn_done = (count == 1) | obstacle
        turning = (mode == TURN) | (mode == TURN2)

        new_mode = mode.copy()
        new_mode[(mode == FORWARD) & obstacle] = np.where(side_free, TURN, RECEED)[
            (mode == FORWARD) & obstacle
        ]
        new_mode[(mode == REVERSE) & obstacle] = np.where(side_free, TURN2, RECEED2)[
            (mode == REVERSE) & obstacle
        ]
        new_mode[(mode == RECEED) & side_free] = TURN
        new_mode[(mode == RECEED2) & side_free] = TURN2
        new_mode[(mode == TURN) & turn_done] = REVERSE
        new_mode[(mode == TURN2) & turn_done] = FORWARD
        new_count = np.where(turning, np.where(turn_done, 0, count + 1), count)

        action = (h + _OFFSET[new_mode]) % N_ACTIONS
        # the authors' escape: turn the heading and go forward; repeated while blocked
        for _ in range(4):
            stuck = blocked(action)
            if not stuck.any():
                break
            h = np.where(stuck, (h + _PERPENDICULAR) % N_ACTIONS, h)
            new_mode = np.where(stuck, FORWARD, new_mode)
            new_count = np.where(stuck, 0, new_count)
            action = np.where(stuck, h, action)
        stuck = blocked(action)
        if stuck.any():  # only the stuck episodes draw: a draw never depends on the others
            action[stuck] = pick_random(allowed[stuck], rng.rows(stuck))
            h = np.where(stuck & (action >= 0), action, h)
        # boxed in (by other vehicles): stay and keep the sweep state for the next step
        free = allowed.any(axis=1)
        self.heading[free, agent] = h[free]
        self.mode[free, agent] = new_mode[free]
        self.turn_count[free, agent] = new_count[free]
        return np.where(free, action, STAY)
