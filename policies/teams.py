"""One policy per team, acting as one fleet policy.

Cleaners' policy decides first (the paper's order), then the scouts' policy with the cleaners
fixed at the targets they chose: this gives exactly the constraints of one joint pass of the
shared conflict masking, so teams may run different policies (a DDDQL checkpoint for the
scouts and Greedy for the cleaners, say) without ever sharing a node or swapping.
"""

from __future__ import annotations

import numpy as np

from sim import CLEANER, SCOUT, STAY, FleetState, Team
from sim.moves import apply_moves

from .base import Policy


class TeamPolicies(Policy):
    """``{team code: policy}`` -> a Policy for the whole fleet."""

    name = "teams"

    def __init__(self, by_team: dict[int, Policy], seed: int | None = None):
        super().__init__(seed)
        self.by_team = by_team
        names = {f"{Team(t).label}={p.name}" for t, p in by_team.items()}
        self.name = ",".join(sorted(names))

    def reset(self, state: FleetState, envs: np.ndarray | None = None) -> None:
        super().reset(state, envs)
        for policy in {id(p): p for p in self.by_team.values()}.values():
            policy.reset(state, envs)

    def act(self, state: FleetState) -> np.ndarray:
        policies = list({id(p): p for p in self.by_team.values()}.values())
        if len(policies) == 1:
            return policies[0].act(state)
        actions = np.full(state.positions.shape, -1, np.int64)
        fixed = state.positions.copy()
        for team in (CLEANER, SCOUT):
            agents = state.fleet.team == team
            if not agents.any() or team not in self.by_team:
                continue
            chosen = self.by_team[team].act(state.for_agents(agents, positions=fixed))
            actions[:, agents] = chosen[:, agents]
            fixed = apply_moves(state.moves, fixed, np.where(agents, chosen, STAY))
        return actions

