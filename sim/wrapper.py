"""A PettingZoo-style parallel wrapper: one episode, dicts keyed by agent name.

For users who bring their own RL library. It follows the PettingZoo ``ParallelEnv`` API
(``reset(seed, options) -> (observations, infos)``, ``step(actions) -> (observations,
rewards, terminations, truncations, infos)``, ``observation_space(agent)``,
``action_space(agent)``) with Gymnasium spaces, and passes PettingZoo's
``parallel_api_test``. ``infos[agent]["action_mask"]`` lists the moves that stay on water;
moves into another vehicle are resolved by the world (the vehicle stays).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces

from .config import WorldConfig
from .env import CleanupEnv
from .grid import N_ACTIONS, Grid
from .observation import N_CHANNELS
from .team import Team


class CleanupParallelEnv:
    """Single-episode multi-agent view of :class:`CleanupEnv`."""

    metadata: ClassVar[dict[str, object]] = {"name": "trashfleet_cleanup_v0", "render_modes": []}
    render_mode = None

    def __init__(self, grid: Grid, config: WorldConfig | None = None, seed: int | None = None):
        self._env = CleanupEnv(grid, config, n_envs=1)
        team = self._env.fleet.team
        counters: dict[int, int] = {}
        names = []
        for t in team:
            names.append(f"{Team(int(t)).label}_{counters.get(int(t), 0)}")
            counters[int(t)] = counters.get(int(t), 0) + 1
        self.possible_agents = names
        self.agents: list[str] = []
        self._index = {name: i for i, name in enumerate(names)}
        h, w = grid.shape
        self._obs_space = spaces.Box(0.0, 1.0, (N_CHANNELS, h, w), np.float32)
        self._act_space = spaces.Discrete(N_ACTIONS)
        self._seeds = np.random.default_rng(seed)

    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs_space

    def action_space(self, agent: str) -> spaces.Discrete:
        return self._act_space

    @property
    def unwrapped(self) -> CleanupParallelEnv:
        return self

    @property
    def num_agents(self) -> int:
        return len(self.agents)

    @property
    def max_num_agents(self) -> int:
        return len(self.possible_agents)

    @property
    def observation_spaces(self) -> dict[str, spaces.Box]:
        return {a: self._obs_space for a in self.possible_agents}

    @property
    def action_spaces(self) -> dict[str, spaces.Discrete]:
        return {a: self._act_space for a in self.possible_agents}

    @property
    def env(self) -> CleanupEnv:
        """The underlying batched env (E = 1)."""
        return self._env

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        if seed is not None:
            self._seeds = np.random.default_rng(seed)
        self._env.reset([int(self._seeds.integers(2**62))])
        self.agents = list(self.possible_agents)
        return self._observations(), self._infos()

    def step(self, actions: dict[str, int]) -> tuple[dict, dict, dict, dict, dict]:
        chosen = np.full((1, len(self.possible_agents)), -1, np.int64)
        for name, action in actions.items():
            chosen[0, self._index[name]] = int(action)
        result = self._env.step(chosen)
        assert result.rewards is not None  # the wrapped env is built with rewards on
        rewards = {a: float(result.rewards[0, self._index[a]]) for a in self.agents}
        cleaned = bool(self._env.trash.remaining[0] == 0)
        timeout = bool(self._env.t[0] >= self._env.config.episode_length) and not cleaned
        terminations = {a: cleaned for a in self.agents}
        truncations = {a: timeout for a in self.agents}
        observations, infos = self._observations(), self._infos()
        if cleaned or timeout:
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def _observations(self) -> dict[str, np.ndarray]:
        obs = self._env.observe()
        return {a: obs.agent(self._index[a])[0].copy() for a in self.agents}

    def _infos(self) -> dict[str, dict[str, Any]]:
        env = self._env
        infos = {}
        for a in self.agents:
            i = self._index[a]
            mask = (env.moves.targets(i, env.positions[:, i])[0] >= 0).astype(np.int8)
            infos[a] = {"action_mask": mask, "ptc": float(env.ptc[0])}
        return infos

    def render(self) -> None:
        return None

    def close(self) -> None:
        return None

    def state(self) -> np.ndarray:
        """The shared channels (identical for every agent)."""
        return self._env.observe().shared[0].copy()
