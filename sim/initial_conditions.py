"""What an episode starts from, and the authors' evaluation episodes.

An episode's initial conditions are the vehicles' start cells and the trash's source, items
and wind (docs/world.md, "Trash"). Our episodes draw them from the episode's own generator at
reset (:mod:`sim.env`). The paper's table was measured on the episodes the authors' evaluation
script drew instead: one generator per quantity, each ``default_rng(seed)``, advanced from one
episode to the next. :func:`authors_initial_conditions` draws those same episodes, so
a policy can be scored on the paper's own 100 worlds (docs/world.md, "Where the paper and its
published code differ"). The step-by-step fluctuations stay ours in both cases: in the authors'
code they share one global stream with Greedy's tie breaks, which a policy must never touch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import WorldConfig
from .grid import Grid


@dataclass(frozen=True)
class InitialConditions:
    """One episode's start: where the vehicles are and where the trash is.

    Attributes:
        starts: (N,) flat start cell of each vehicle, by agent id.
        source: (2,) (row, col) of the pollution source cell.
        items: (K, 2) item points as drawn, before they are kept on water.
        wind: (2,) wind in cells per step (row, col).
    """

    starts: np.ndarray
    source: np.ndarray
    items: np.ndarray
    wind: np.ndarray


def authors_initial_conditions(
    grid: Grid, config: WorldConfig, n_agents: int, seed: int, episodes: int
) -> list[InitialConditions]:
    """The first ``episodes`` episodes of the authors' evaluation with seed ``seed``.

    Each quantity has its own generator ``default_rng(seed)``, drawn in the order of the
    authors' reset (wind, source, K, items, then the start cells), and the generators carry
    on from one episode to the next. Their environment draws one world when it is built,
    before the first reset, and never runs it: so their episode 0 is each generator's second
    draw, and that first world is drawn here and dropped. Start cells are a random choice,
    without replacement, of the grid's deployment cells in row-major order (all water cells
    when it has none).

    Args:
        grid: the map.
        config: trash parameters (K ~ N(trash_mean, trash_std), source variance, wind ranges).
        n_agents: vehicles in the fleet.
        seed: the authors' ``SEED`` (their table: 3).
        episodes: how many episodes (their table: 100).
    """
    wind_rng, source_rng, count_rng, items_rng, start_rng = (
        np.random.default_rng(seed=seed) for _ in range(5)
    )
    water = grid.water_cells
    pool = grid.deploy_cells if len(grid.deploy_cells) else water
    pool = pool[np.lexsort((pool[:, 1], pool[:, 0]))]
    cov = [[config.source_variance, 0.0], [0.0, config.source_variance]]
    out = []
    for _ in range(episodes + 1):
        wind = np.array([wind_rng.uniform(*config.wind_row), wind_rng.uniform(*config.wind_col)])
        source = water[source_rng.choice(np.arange(len(water)), 1, replace=False)[0]]
        k = int(count_rng.normal(config.trash_mean, config.trash_std, size=1).round()[0])
        k = config.trash_fallback if k <= 0 else k
        items = items_rng.multivariate_normal(mean=source, cov=cov, size=k)
        starts = pool[start_rng.choice(len(pool), n_agents, replace=False)]
        out.append(InitialConditions(grid.flat_of(starts), source.copy(), items, wind))
    return out[1:]
