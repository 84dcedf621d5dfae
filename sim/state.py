"""FleetState: everything a policy may read to choose moves, in the env and in the field.

It holds the vehicles' cells and the shared belief (model, coverage, trails), never the
ground truth. The training env and the field planner both hand one to the same policies.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .belief import SharedBelief
from .config import Fleet
from .grid import Grid
from .moves import Chooser, MoveTables, resolve_moves
from .observation import Observation, build_observation


@dataclass
class FleetState:
    """Batched view of E episodes: positions (E, N) flat cells, step (E,) index."""

    grid: Grid
    fleet: Fleet
    moves: MoveTables
    positions: np.ndarray
    belief: SharedBelief
    step: np.ndarray
    present: np.ndarray | None = None  # (E, N) vehicles taking part (None: all)
    deciding: np.ndarray | None = None  # (N,) agents a policy chooses for now (None: all)
    # (E,) int64 key of each episode, -1 where unknown (None: none known, as in the field);
    # policies seed each episode's own random stream from it (policies.base.EpisodeStreams).
    # It is hashed from the world seed (sim.env.policy_key), so it names the episode without
    # handing a policy the seed that would let it regenerate the ground truth.
    episode_keys: np.ndarray | None = None

    @property
    def n_envs(self) -> int:
        return self.positions.shape[0]

    def observe(self) -> Observation:
        return build_observation(self.belief, self.positions)

    def decide(self, choose: Chooser) -> np.ndarray:
        """Run the shared conflict masking with a policy's per-agent chooser -> (E, N) actions.

        Agents outside ``deciding`` get STAY here and block the cell ``positions`` gives them;
        absent vehicles neither move nor block.
        """
        return resolve_moves(self.moves, self.positions, choose, self.present, self.deciding)

    def for_agents(self, deciding: np.ndarray, positions: np.ndarray | None = None) -> FleetState:
        """The same state with only ``deciding`` agents to choose for (others fixed at
        ``positions``, e.g. the targets an earlier team already chose)."""
        return replace(self, deciding=deciding,
                       positions=self.positions if positions is None else positions)
