"""The dueling Q-network: a small strided CNN over the egocentric multi-scale views.

Input: (B, 18, 15, 15) uint8 views (6 channels x 3 scales, read as value / 255) and (B, 4)
scalars (13 or 22 with the hint sets, features.SCALAR_SETS). Two stride-2 convolutions take
15x15 to 4x4, a 256-unit layer mixes in the scalars, and the dueling head gives
Q = V + A - mean(A) over the 8 moves. About 0.2 M parameters and 0.6 M multiply-adds per
agent, against the paper's 37 M parameters; the grid size never enters the network, so one
trained on one map runs on any other.
"""

from __future__ import annotations

from typing import TypedDict, cast

import torch
import torch.nn.functional as F
from torch import nn

from sim import N_ACTIONS

from .features import N_CHANNELS, WINDOW, n_scalars


class NetworkConfig(TypedDict):
    """The constructor arguments of a :class:`DuelingQNet`, saved with its checkpoint."""

    channels: int
    hidden: int
    scalar_set: str


class DuelingQNet(nn.Module):
    """Q(s, .) for one team; shared by the team's agents."""

    def __init__(self, channels: int = 32, hidden: int = 256, scalar_set: str = "base"):
        super().__init__()
        self.trunk = nn.Sequential(
            nn.Conv2d(N_CHANNELS, channels, 3, stride=2, padding=1), nn.ReLU(),  # 15 -> 8
            nn.Conv2d(channels, channels, 3, stride=2, padding=1), nn.ReLU(),  # 8 -> 4
            nn.Flatten(),
        )
        side = (WINDOW + 1) // 4
        inputs = channels * side * side + n_scalars(scalar_set)
        self.mix = nn.Sequential(nn.Linear(inputs, hidden), nn.ReLU())
        self.value = nn.Linear(hidden, 1)
        self.advantage = nn.Linear(hidden, N_ACTIONS)
        self.config: NetworkConfig = {"channels": channels, "hidden": hidden, "scalar_set": scalar_set}

    def forward(self, views: torch.Tensor, scalars: torch.Tensor) -> torch.Tensor:
        # Functional calls on the layers' parameters: the same maths as calling the modules,
        # without their per-call overhead, which dominates a decision for a handful of agents.
        # indexing a Sequential gives a bare Module: these are the layers built in __init__
        conv1 = cast(nn.Conv2d, self.trunk[0])
        conv2 = cast(nn.Conv2d, self.trunk[2])
        mix = cast(nn.Linear, self.mix[0])
        x = F.relu(F.conv2d(views.float() * (1.0 / 255.0), conv1.weight, conv1.bias, 2, 1))
        x = F.relu(F.conv2d(x, conv2.weight, conv2.bias, 2, 1)).flatten(1)
        x = F.relu(F.linear(torch.cat([x, scalars.float()], dim=1), mix.weight, mix.bias))
        advantage = F.linear(x, self.advantage.weight, self.advantage.bias)
        value = F.linear(x, self.value.weight, self.value.bias)
        return value + advantage - advantage.mean(dim=1, keepdim=True)


def masked_argmax(q: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Greedy action among valid moves (rows with none valid fall back to argmax of all)."""
    masked = q.masked_fill(~valid, float("-inf"))
    none = ~valid.any(dim=1)
    if none.any():
        masked[none] = q[none]
    return masked.argmax(dim=1)
