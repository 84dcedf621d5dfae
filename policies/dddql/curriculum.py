"""What a fleet trains on: a pool of maps and the fleet sizes sampled on them.

A training run gets its maps from ``TrainConfig.map``: comma-separated CSV maps (with their
sidecars), site grids (resolved by the command line, which owns site loading), and
``generated:N``, N harbours of :mod:`sim.harbour` drawn from the training seeds (never the
held-out ones). ``TrainConfig.fleet_sizes`` (e.g. ``1-6x1-6``: scouts x cleaners) samples each
task's fleet, capped by the map's launch cells; unset, every task flies the world's fleet.

Validation (checkpoint selection) uses its own maps: every map of the pool that was not
generated, plus generated harbours from :data:`VALIDATION_HARBOUR_SEEDS`, which are neither
training nor held-out seeds, drawn to the held-out set's design (its twelve sizes, 30 x 30 to
160 x 160, and styles), each with the world's fleet.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sim import Grid, WorldConfig
from sim.harbour import HELDOUT_SEEDS, HELDOUT_SIZES, TRAIN_SEEDS, generate_harbour, suite_slot_spec

GENERATED_PREFIX = "generated:"
VALIDATION_HARBOUR_SEEDS = tuple(range(912, 912 + len(HELDOUT_SIZES)))
"""Generated harbours for checkpoint selection: below the training seeds (>= 1000) and apart
from the held-out set. The i-th is drawn to held-out slot ``i``'s size and style. (The first
set, seeds 900-905 with the default spec, all came out 105-155 cells a side, so maps of a
small site's size had no say in which checkpoint was kept but for the paper's two; new
seeds, so that a name like harbour-900 keeps one meaning.)"""
assert not set(VALIDATION_HARBOUR_SEEDS) & set(HELDOUT_SEEDS)
assert min(VALIDATION_HARBOUR_SEEDS) < TRAIN_SEEDS.start
SEEDS_PER_RUN = 100_000  # each run seed draws its generated maps from its own block


def generated_count(spec: str) -> int:
    """How many generated harbours a ``map`` spec asks for (the ``generated:N`` parts)."""
    return sum(int(part.removeprefix(GENERATED_PREFIX)) for part in _parts(spec)
               if part.startswith(GENERATED_PREFIX))


def map_files(spec: str) -> list[str]:
    """The spec's parts that name files (maps or sites), in order."""
    return [part for part in _parts(spec) if not part.startswith(GENERATED_PREFIX)]


def check_map_spec(spec: str) -> None:
    """Raise ValueError naming a part of a ``map`` spec that cannot be read."""
    if not _parts(spec):
        raise ValueError("map: expected at least one CSV map, site YAML or 'generated:N'")
    for part in _parts(spec):
        if part.startswith(GENERATED_PREFIX):
            count = part.removeprefix(GENERATED_PREFIX)
            if not count.isdigit() or int(count) < 1:
                raise ValueError(f"map: expected 'generated:N' with N >= 1, got {part!r}")


def generated_training_maps(count: int, run_seed: int) -> list[Grid]:
    """``count`` harbours from the training seeds, a block of its own per run seed."""
    first = TRAIN_SEEDS.start + run_seed * SEEDS_PER_RUN
    return [generate_harbour(seed) for seed in range(first, first + count)]


def validation_maps(pool: Sequence[Grid]) -> list[Grid]:
    """The maps checkpoints are chosen on (see the module docstring)."""
    given = [g for g in pool if not is_generated(g)]
    generated = ([generate_harbour(s, suite_slot_spec(i))
                  for i, s in enumerate(VALIDATION_HARBOUR_SEEDS)]
                 if len(given) < len(pool) else [])
    return given + generated


def is_generated(grid: Grid) -> bool:
    """Whether a grid came from :func:`sim.harbour.generate_harbour` (by its name)."""
    return grid.name.startswith("harbour-")


@dataclass(frozen=True)
class FleetSizes:
    """Inclusive ranges of scouts and cleaners per task; parsed from ``S-SxC-C`` (or ``2x2``)."""

    scouts: tuple[int, int]
    cleaners: tuple[int, int]

    @classmethod
    def parse(cls, text: str) -> FleetSizes:
        match = re.fullmatch(r"(\d+)(?:-(\d+))?x(\d+)(?:-(\d+))?", text.strip())
        if match is None:
            raise ValueError(f"fleet sizes: expected SCOUTSxCLEANERS such as '1-6x1-6' or "
                             f"'2x2', got {text!r}")
        s0, s1, c0, c1 = match.groups()
        sizes = cls((int(s0), int(s1 or s0)), (int(c0), int(c1 or c0)))
        for name, (lo, hi) in (("scouts", sizes.scouts), ("cleaners", sizes.cleaners)):
            if not 1 <= lo <= hi:
                raise ValueError(f"fleet sizes: {name} range {lo}-{hi} must have 1 <= low <= high")
        return sizes

    def sample(self, rng: np.random.Generator, max_total: int) -> tuple[int, int]:
        """(scouts, cleaners) drawn uniformly, redrawn (then clipped) to fit ``max_total``."""
        for _ in range(32):
            scouts = int(rng.integers(self.scouts[0], self.scouts[1] + 1))
            cleaners = int(rng.integers(self.cleaners[0], self.cleaners[1] + 1))
            if scouts + cleaners <= max_total:
                return scouts, cleaners
        half = max(1, max_total // 2)
        return min(self.scouts[1], half), min(self.cleaners[1], max(1, max_total - half))


def launch_capacity(grid: Grid) -> int:
    """The largest fleet a grid can launch (one vehicle per deployment cell)."""
    return len(grid.deploy_cells) or int(grid.mask.sum())


def task_world(world: WorldConfig, scouts: int, cleaners: int) -> WorldConfig:
    """The run's world with one task's fleet."""
    return world.model_copy(update={"n_scouts": scouts, "n_cleaners": cleaners})


def _parts(spec: str) -> list[str]:
    return [part.strip() for part in spec.split(",") if part.strip()]
