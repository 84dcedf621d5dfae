"""The trained fleet as a Policy: each team's network scores moves, the shared masking picks.

Q-values of every agent are computed in one batched forward pass (they depend on the
observation only; decisions run the networks' numpy copy, :mod:`.inference`), then
``FleetState.decide`` walks the agents cleaners-first and takes each agent's best allowed
move, so a claimed node or a swap is never chosen. An agent caught in a loop sails out of it
by the shared :class:`policies.escape.LoopEscape` rule (on unless ``escape=None``).
"""

from __future__ import annotations

import numpy as np

from sim import FleetState
from sim.moves import pick_best

from ..base import Policy
from ..escape import LoopEscape
from .checkpoint import FleetCheckpoint, load_checkpoint
from .features import build_features
from .inference import FleetDecision, FleetQFunction, one_blas_thread


class DDDQLPolicy(Policy):
    """Greedy in the learned Q-values, with the shared conflict masking.

    Args:
        seed: seeds the tie-breaking streams.
        checkpoint: a shipped name, a checkpoint path or a loaded checkpoint.
        escape: apply the loop escape to the Q-values (False: the networks alone decide);
            ``policy.escape`` holds the rule (a :class:`LoopEscape` of other settings may
            replace it).
    """

    name = "dddql"

    def __init__(self, seed: int | None = None,
                 checkpoint: str | FleetCheckpoint = "scenario_A_greedy-guided",
                 escape: bool = True):
        super().__init__(seed)
        self.escape: LoopEscape | None = LoopEscape() if escape else None
        loaded = checkpoint if isinstance(checkpoint, FleetCheckpoint) else load_checkpoint(checkpoint)
        self.networks = loaded.networks
        # every agent's Q-values from the features (replaceable, e.g. by a benchmark's baseline)
        self.fleet_q: FleetQFunction = FleetDecision(self.networks)
        self.episode_length = loaded.world.episode_length
        self.metadata = loaded.metadata
        self.scalar_set = next(iter(self.networks.values())).config["scalar_set"]

    def q_values(self, state: FleetState) -> np.ndarray:
        features = build_features(state, self.episode_length, with_valid=False,
                                  scalar_set=self.scalar_set)
        return self.fleet_q(features, state.fleet.team)

    def reset(self, state: FleetState, envs: np.ndarray | None = None) -> None:
        super().reset(state, envs)
        if self.escape is not None:
            self.escape.reset(state, envs)

    def act(self, state: FleetState) -> np.ndarray:
        with one_blas_thread():  # a decision runs on one CPU thread (torch's path too)
            q = self.q_values(state)
            if self.escape is not None:
                q = self.escape.scores(state, q)
            rng = self.random_source(state)
            return state.decide(lambda agent, allowed, _t: pick_best(q[:, agent], allowed, rng))


class CheckpointPolicyFactory:
    """``seed -> DDDQLPolicy`` for one checkpoint, named for result tables (``dddql:<name>``,
    with `` (no escape)`` when the loop escape is off)."""

    def __init__(self, checkpoint: str, escape: bool = True):
        self.checkpoint = load_checkpoint(checkpoint)
        self.escape = escape
        label = self.checkpoint.metadata.get("name") or str(checkpoint).rsplit("/", 1)[-1]
        self.name = f"dddql:{str(label).removesuffix('.pt')}" + ("" if escape else " (no escape)")

    def __call__(self, seed: int | None) -> DDDQLPolicy:
        return DDDQLPolicy(seed=seed, checkpoint=self.checkpoint, escape=self.escape)


def checkpoints_for_grid(grid_name: str) -> list[str]:
    """Shipped checkpoints trained on a grid of this name (e.g. every scenario_A one), and the
    generalists (trained across maps), which belong to every map."""
    from .checkpoint import shipped_checkpoints

    def belongs(meta: dict) -> bool:
        return bool(meta.get("generalist")) or meta.get("grid") == grid_name

    return [n for n in shipped_checkpoints() if belongs(load_checkpoint(n).metadata)]
