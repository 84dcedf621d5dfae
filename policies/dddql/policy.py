"""The trained fleet as a Policy: each team's network scores moves, the shared masking picks.

Q-values of every agent are computed in one batched forward pass per team (they depend on
the observation only; decisions run the networks' numpy copy, :mod:`.inference`), then
``FleetState.decide`` walks the agents cleaners-first and takes each agent's best allowed
move, so a claimed node or a swap is never chosen.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from sim import CLEANER, SCOUT, FleetState
from sim.moves import pick_best

from ..base import Policy
from .checkpoint import TEAMS, FleetCheckpoint, load_checkpoint
from .features import Features, build_features
from .inference import DecisionNet, QFunction

TEAM_ID = {"scout": SCOUT, "cleaner": CLEANER}


def team_q_values(
    q_functions: dict[str, QFunction], features: Features, team: np.ndarray
) -> np.ndarray:
    """(E, N, 8) Q-values of every agent from its team's network."""
    n_envs, n_agents = features.views.shape[:2]
    q = np.zeros((n_envs, n_agents, 8), np.float32)
    for name, agents in team_members(team):
        if name not in q_functions:
            continue
        views = features.views[:, agents].reshape(-1, *features.views.shape[2:])
        scalars = features.scalars[:, agents].reshape(-1, features.scalars.shape[2])
        q[:, agents] = q_functions[name](views, scalars).reshape(n_envs, -1, 8)
    return q


def team_members(team: np.ndarray) -> list[tuple[str, slice | np.ndarray]]:
    """Each team present in the fleet with its agents: a slice where they are contiguous (the
    usual fleet order), so that selecting them copies nothing."""
    return _team_members(tuple(int(t) for t in team))


@lru_cache(maxsize=64)
def _team_members(team: tuple[int, ...]) -> list[tuple[str, slice | np.ndarray]]:
    team = np.array(team)
    members = []
    for name in TEAMS:
        agents = np.flatnonzero(team == TEAM_ID[name])
        if len(agents) == 0:
            continue
        contiguous = agents[-1] - agents[0] + 1 == len(agents)
        members.append((name, slice(int(agents[0]), int(agents[-1]) + 1) if contiguous else agents))
    return members


class DDDQLPolicy(Policy):
    """Greedy in the learned Q-values, with the shared conflict masking."""

    name = "dddql"

    def __init__(self, seed: int | None = None,
                 checkpoint: str | FleetCheckpoint = "scenario_A_greedy-guided"):
        super().__init__(seed)
        loaded = checkpoint if isinstance(checkpoint, FleetCheckpoint) else load_checkpoint(checkpoint)
        self.networks = loaded.networks
        # team -> the QFunction decisions use (replaceable, e.g. by a benchmark's baseline)
        self.q_functions: dict[str, QFunction] = {
            team: DecisionNet(net) for team, net in self.networks.items()}
        self.episode_length = loaded.world.episode_length
        self.metadata = loaded.metadata
        self.scalar_set = next(iter(self.networks.values())).config["scalar_set"]

    def q_values(self, state: FleetState) -> np.ndarray:
        features = build_features(state, self.episode_length, with_valid=False,
                                  scalar_set=self.scalar_set)
        return team_q_values(self.q_functions, features, state.fleet.team)

    def act(self, state: FleetState) -> np.ndarray:
        q = self.q_values(state)
        return state.decide(lambda agent, allowed, _t: pick_best(q[:, agent], allowed, self.rng))


class CheckpointPolicyFactory:
    """``seed -> DDDQLPolicy`` for one checkpoint, named for result tables (``dddql:<name>``)."""

    def __init__(self, checkpoint: str):
        self.checkpoint = load_checkpoint(checkpoint)
        label = self.checkpoint.metadata.get("name") or str(checkpoint).rsplit("/", 1)[-1]
        self.name = f"dddql:{str(label).removesuffix('.pt')}"

    def __call__(self, seed: int | None) -> DDDQLPolicy:
        return DDDQLPolicy(seed=seed, checkpoint=self.checkpoint)


def checkpoints_for_grid(grid_name: str) -> list[str]:
    """Shipped checkpoints trained on a grid of this name (e.g. every scenario_A one)."""
    from .checkpoint import shipped_checkpoints

    return [n for n in shipped_checkpoints() if load_checkpoint(n).metadata.get("grid") == grid_name]
