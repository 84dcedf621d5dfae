"""The batched cleanup env: E episodes stepped at once with numpy.

Each episode owns a random generator made from its seed; everything random in the world
(start cells, K, source, items, wind, every step's fluctuation) is drawn from it at reset,
so the same seed gives the same episode whatever any policy does with its own randomness.
``reset(..., initial=...)`` takes the start cells and trash from outside instead (the
authors' episodes, :mod:`sim.initial_conditions`); the fluctuations are still the seed's.

Step order (docs/world.md): move (conflicts resolved, invalid moves stay) -> cleaners collect in
their cells -> trash drifts and is kept on water -> model and coverage from the new
positions -> rewards, done. Observations are built only when asked for (``observe``).
Reset fuses the launch discs into the model and, unless ``WorldConfig.cover_at_reset`` is
False (preset ``authors_code``), marks them covered.

Policies see an opaque per-episode key (``policy_key``, hashed from the seed), from which they
seed their own per-episode random streams: an episode's decisions then do not depend on the
other episodes stepped with it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .belief import SharedBelief
from .config import Fleet, WorldConfig
from .grid import Grid
from .initial_conditions import InitialConditions
from .moves import MoveTables, apply_moves, resolve_moves
from .observation import Observation, build_observation
from .rewards import rewards
from .state import FleetState
from .trash import TrashField


@dataclass
class StepResult:
    """What one batched step produced; arrays are (E, N) or (E,)."""

    actions: np.ndarray
    rewards: np.ndarray | None
    collected: np.ndarray
    done: np.ndarray


def episode_rng(seed: int | np.integer) -> np.random.Generator:
    """The world's own random stream for one episode."""
    return np.random.default_rng(np.random.SeedSequence(int(seed)))


POLICY_KEY_SPAWN = 0x706F6C  # spawn key of the policy key: a stream apart from the world's


def policy_key(seed: int | np.integer) -> int:
    """The episode key a policy sees (``FleetState.episode_keys``): a 63-bit hash of the world
    seed, so a policy's per-episode stream follows the episode (not its batch or row) while the
    world's own seed stays out of the policy's reach."""
    words = np.random.SeedSequence(int(seed), spawn_key=(POLICY_KEY_SPAWN,)).generate_state(1, np.uint64)
    return int(words[0] >> np.uint64(1))


class CleanupEnv:
    """E episodes of the cleanup world on one grid with one fleet."""

    def __init__(
        self,
        grid: Grid,
        config: WorldConfig | None = None,
        n_envs: int = 1,
        fleet: Fleet | None = None,
        with_rewards: bool = True,
        history: bool = True,
    ):
        self.grid = grid
        self.config = config or WorldConfig()
        self.fleet = fleet or self.config.fleet()
        self.n_envs = n_envs
        self.with_rewards = with_rewards
        self.moves = MoveTables(grid, self.fleet)
        self.starts = self._start_cells()
        self.trash = TrashField(grid, self.config, n_envs)
        # history=False: no Y_hat(t-1), Y_hat(t-2) kept, so no observations (heuristics only)
        self.belief = SharedBelief(grid, self.fleet, n_envs, self.config.trail_length, history)
        self.positions = np.zeros((n_envs, self.fleet.n), np.int64)
        self.t = np.zeros(n_envs, np.int64)
        self.collected = np.zeros((n_envs, self.fleet.n), np.int64)
        self.seeds = np.full(n_envs, -1, np.int64)
        self.episode_keys = np.full(n_envs, -1, np.int64)  # policy_key of each seed, -1 unset

    def _start_cells(self) -> np.ndarray:
        cells = self.grid.deploy_cells
        if len(cells) == 0:
            cells = self.grid.water_cells  # no deployment zone given: anywhere on water
        if len(cells) < self.fleet.n:
            raise ValueError(
                f"grid '{self.grid.name}' has {len(cells)} deployment cells for a fleet of "
                f"{self.fleet.n}; expected at least one cell per vehicle"
            )
        return self.grid.flat_of(cells)

    def _given_starts(self, starts: np.ndarray) -> np.ndarray:
        """Start cells handed in with initial conditions, checked as the draw guarantees."""
        starts = np.asarray(starts, np.int64)
        if starts.shape != (self.fleet.n,) or len(set(starts.tolist())) != self.fleet.n:
            raise ValueError(f"initial start cells {starts.tolist()}: expected {self.fleet.n} "
                             "distinct cells, one per vehicle")
        if not np.isin(starts, self.grid.water_flat).all():
            raise ValueError(f"initial start cells {starts.tolist()}: expected water cells")
        return starts

    # -- state -------------------------------------------------------------------------------
    @property
    def state(self) -> FleetState:
        """What a policy may see: positions and the shared belief, never the ground truth."""
        return FleetState(self.grid, self.fleet, self.moves, self.positions, self.belief, self.t,
                          episode_keys=self.episode_keys)

    @property
    def done(self) -> np.ndarray:
        return (self.t >= self.config.episode_length) | (self.trash.remaining == 0)

    @property
    def ptc(self) -> np.ndarray:
        return 100.0 * self.collected.sum(axis=1) / self.trash.total

    def observe(self) -> Observation:
        return build_observation(self.belief, self.positions)

    # -- dynamics ----------------------------------------------------------------------------
    def reset(
        self,
        seeds: Sequence[int] | np.ndarray,
        envs: Sequence[int] | np.ndarray | None = None,
        initial: Sequence[InitialConditions] | None = None,
    ) -> None:
        """Start new episodes from seeds (all episodes, or the given ones).

        Args:
            seeds: one world seed per episode; its generator draws everything random.
            envs: the episodes (rows) to reset (default all).
            initial: per episode, start cells, source, items and wind to use instead of
                drawing them (the authors' episodes, :mod:`sim.initial_conditions`); the
                seed's generator then draws only the fluctuations.
        """
        rows = np.arange(self.n_envs) if envs is None else np.asarray(envs, np.int64)
        seed_arr = np.asarray(seeds, np.int64).reshape(-1)
        if len(seed_arr) != len(rows):
            raise ValueError(f"reset got {len(seed_arr)} seeds for {len(rows)} episodes")
        if initial is not None and len(initial) != len(rows):
            raise ValueError(f"reset got {len(initial)} initial conditions for {len(rows)} episodes")
        if len(rows) == 0:
            return
        rngs = [episode_rng(s) for s in seed_arr]
        for i, (e, rng) in enumerate(zip(rows, rngs, strict=True)):
            self.positions[e] = (rng.choice(self.starts, self.fleet.n, replace=False)
                                 if initial is None else self._given_starts(initial[i].starts))
        self.trash.reset(rows, rngs, initial)
        self.seeds[rows] = seed_arr
        self.episode_keys[rows] = [policy_key(s) for s in seed_arr]
        self.t[rows] = 0
        self.collected[rows] = 0
        self.belief.reset(rows)
        self.belief.update(self.positions[rows], self.trash.cells()[rows], envs=rows,
                           cover=self.config.cover_at_reset)

    def step(self, actions: np.ndarray) -> StepResult:
        """Advance every episode one step; an invalid or conflicting action means stay."""
        actions = np.asarray(actions, np.int64).reshape(self.n_envs, self.fleet.n)
        resolved = resolve_moves(self.moves, self.positions, lambda a, _m, _t: actions[:, a])
        self.positions = apply_moves(self.moves, self.positions, resolved)
        cleaners = self.fleet.is_cleaner
        collected = np.zeros_like(self.collected)
        collected[:, cleaners] = self.trash.collect(self.positions[:, cleaners])
        self.collected += collected
        self.trash.drift(self.t)
        seen = self.belief.update(self.positions, self.trash.cells(), details=self.with_rewards)
        self.t += 1
        reward = None
        if self.with_rewards:
            distance = self.belief.known_trash_distance(self.positions)
            reward = rewards(self.config, self.fleet, distance, collected, seen)
        return StepResult(resolved, reward, collected, self.done)

    def truth_counts(self) -> np.ndarray:
        """(E, H, W) ground-truth Y (for metrics and plots; no policy reads it)."""
        return self.trash.counts().reshape(self.n_envs, *self.grid.shape)

    def model_counts(self) -> np.ndarray:
        """(E, H, W) the shared model Y_hat."""
        return self.belief.model[:, : self.grid.n_cells].reshape(self.n_envs, *self.grid.shape)
