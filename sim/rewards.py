"""The coded rewards of docs/world.md (the form that produced the paper's table).

r_alpha = -d(p_n), 0 for a cleaner that collected this step.
Cleaner: c_alpha*r_alpha + c_delta*collected.
Scout:   c_alpha*r_alpha + c_gamma*sum_D |dY_hat|/eta + c_beta*sum_D [newly covered water]/eta.
"""

from __future__ import annotations

import numpy as np

from .belief import DiscUpdate
from .config import Fleet, WorldConfig


def rewards(
    config: WorldConfig,
    fleet: Fleet,
    distance_to_known: np.ndarray,
    collected: np.ndarray,
    seen: DiscUpdate,
) -> np.ndarray:
    """(E, N) rewards.

    Args:
        distance_to_known: (E, N) d(p_n) after the step.
        collected: (E, N) items each agent collected this step (0 for scouts).
        seen: the belief update of this step.
    """
    # rewards are only asked of updates made with details (the env asks when with_rewards)
    assert seen.model_before is not None and seen.model_after is not None
    cleaner = fleet.is_cleaner[None, :]
    r_alpha = np.where(cleaner & (collected > 0), 0.0, -distance_to_known)
    weight = np.where(seen.valid, 1.0 / np.maximum(seen.eta, 1), 0.0)
    change = np.abs(seen.model_after.astype(float) - seen.model_before) * weight
    discovery = seen.was_uncovered * weight
    scout_terms = config.c_gamma * change.sum(axis=2) + config.c_beta * discovery.sum(axis=2)
    team_terms = np.where(cleaner, config.c_delta * collected, scout_terms)
    return config.c_alpha * r_alpha + team_terms
