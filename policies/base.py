"""The one interface for everything that chooses moves.

A policy sees a :class:`sim.FleetState` (vehicle cells and the shared belief, batched over E
episodes) and returns (E, N) actions, each an allowed move or ``STAY``. Every policy chooses
through ``FleetState.decide`` (the shared conflict masking, cleaners first), so no policy can
pick a move onto land, off the map, onto a claimed node, or into a swap.

A policy's own randomness comes from its own generators, never from the world's: one stream per
episode (:class:`EpisodeStreams`), seeded from the policy's seed and the episode's key
(``FleetState.episode_keys``), so an episode's decisions are the same whichever episodes it is
batched with and in whichever row (``trashfleet eval --batch`` changes no result). Where the
state knows no episode keys (the field planner), the policy's one generator ``rng`` is used.
Subclasses that override :meth:`Policy.reset` call ``super().reset``, and draw through
:meth:`Policy.random_source` with a leading episode axis, each row's draw made whatever the
other rows need (a draw made only when some row needs it would tie the rows together).
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from sim import FleetState
from sim.moves import pick_random

_UNKNOWN_EPISODE = 0x756E6B  # spawn-key marker of a stream made for an episode of unknown key


class EpisodeStreams:
    """One generator per episode row; draws like ``np.random.Generator`` with a leading (E,) axis.

    Row e of ``random((E, ...))`` / ``integers(lo, hi, (E, ...))`` comes from episode e's own
    generator, so it does not depend on how many episodes are drawn for together.
    """

    def __init__(self, generators: list[np.random.Generator]):
        self.generators = generators

    def __len__(self) -> int:
        return len(self.generators)

    def _shape(self, size: int | tuple[int, ...]) -> tuple[int, ...]:
        size = (size,) if isinstance(size, int | np.integer) else tuple(size)
        if not size or size[0] != len(self.generators):
            raise ValueError(f"a draw for {len(self.generators)} episodes needs size (E, ...), got {size}")
        return size[1:]

    def random(self, size: int | tuple[int, ...]) -> np.ndarray:
        rest = self._shape(size)
        if len(self.generators) == 1:  # one episode (a field-style decision): no copies
            return self.generators[0].random((1, *rest))
        out = np.empty((len(self.generators), *rest))
        for row, generator in zip(out, self.generators, strict=True):
            generator.random(rest, out=row)
        return out

    def integers(self, low: int, high: int, size: int | tuple[int, ...]) -> np.ndarray:
        rest = self._shape(size)
        return np.stack([g.integers(low, high, rest) for g in self.generators]).reshape(len(self), *rest)

    def rows(self, rows: np.ndarray) -> EpisodeStreams:
        """The streams of some episodes (indices or a bool mask), sharing their generators."""
        index = np.flatnonzero(rows) if np.asarray(rows).dtype == bool else np.asarray(rows)
        return EpisodeStreams([self.generators[i] for i in index.tolist()])


class _OneStream:
    """The policy's single generator behind the :class:`EpisodeStreams` calls (no episode keys)."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng

    def random(self, size: int | tuple[int, ...]) -> np.ndarray:
        return self.rng.random(size)

    def integers(self, low: int, high: int, size: int | tuple[int, ...]) -> np.ndarray:
        return self.rng.integers(low, high, size)

    def rows(self, _rows: np.ndarray) -> _OneStream:
        return self


RandomSource = EpisodeStreams | _OneStream


class Policy(ABC):
    """Chooses one move per vehicle per step for E episodes at once.

    Args:
        seed: seeds the policy's randomness: its generator ``rng`` and, with each episode's
            key, that episode's stream (None: fresh entropy, not reproducible).
    """

    name: str = "policy"

    def __init__(self, seed: int | None = None):
        self.rng = np.random.default_rng(seed)
        self._salt = int(seed) if seed is not None else int(self.rng.integers(2**63))
        self._keys = np.empty(0, np.int64)  # episode key each stream was made for
        self._streams: list[np.random.Generator] = []

    def reset(self, state: FleetState, envs: np.ndarray | None = None) -> None:
        """Forget per-episode memory for the given episodes (all if None); called after reset.

        Restarts those episodes' random streams, so an episode replayed from the same seed
        draws the same numbers again.
        """
        if state.episode_keys is not None:
            self._sync_streams(state.episode_keys, np.arange(state.n_envs) if envs is None else envs)

    def random_source(self, state: FleetState) -> RandomSource:
        """Where this decision's random numbers come from: each episode's own stream, or the
        policy's one generator where the state carries no episode keys."""
        if state.episode_keys is None:
            return _OneStream(self.rng)
        self._sync_streams(state.episode_keys)
        return EpisodeStreams(self._streams)

    def _sync_streams(self, keys: np.ndarray, restart: np.ndarray | None = None) -> None:
        """Make a stream for every row whose episode key changed (or is in ``restart``)."""
        if restart is None and len(keys) == len(self._keys) and np.array_equal(keys, self._keys):
            return  # every row still holds its episode (the common case: one call a step)
        keys = np.asarray(keys, np.int64)
        if len(keys) != len(self._keys):
            self._keys = np.full(len(keys), -2, np.int64)  # a new batch: every row afresh
            self._streams = [None] * len(keys)  # type: ignore[list-item]
        stale = keys != self._keys
        if restart is not None:
            stale[np.asarray(restart, np.int64)] = True
        for row in np.flatnonzero(stale).tolist():
            self._streams[row] = np.random.default_rng(self._stream_seed(int(keys[row]), row))
        self._keys = keys.copy()

    def _stream_seed(self, key: int, row: int) -> np.random.SeedSequence:
        if key >= 0:
            return np.random.SeedSequence(key, spawn_key=(self._salt,))
        # an episode nobody gave a key (an env never reset): reproducible per row at least
        return np.random.SeedSequence(self._salt, spawn_key=(_UNKNOWN_EPISODE, row))

    @abstractmethod
    def act(self, state: FleetState) -> np.ndarray:
        """(E, N) actions in 0..7, or STAY where an agent has no allowed move."""


class HeadingPolicy(Policy):
    """A policy that keeps a per-episode, per-agent heading and picks agent by agent."""

    heading: np.ndarray | None = None

    def act(self, state: FleetState) -> np.ndarray:
        if self.heading is None or self.heading.shape != state.positions.shape:
            self.reset(state)  # first use, or a different batch: start afresh
        rng = self.random_source(state)
        return state.decide(lambda agent, allowed, _t: self._choose(agent, allowed, rng))

    @abstractmethod
    def _choose(self, agent: int, allowed: np.ndarray, rng: RandomSource) -> np.ndarray:
        """(E,) action of one agent given its (E, 8) allowed moves and the episodes' streams."""


class RandomValidPolicy(Policy):
    """Uniformly random allowed moves (the benchmark's action source, not a paper baseline)."""

    name = "random"

    def act(self, state: FleetState) -> np.ndarray:
        rng = self.random_source(state)
        return state.decide(lambda _agent, allowed, _targets: pick_random(allowed, rng))
