"""World parameters and fleets: every number docs/world.md pins, each settable on its own.

``WorldConfig.preset("paper")`` is the configuration that produced the paper's table (scout
vision radius 4, as the published code ran); ``preset("paper_text")`` is the same world with
the radius 6 the paper's text states; ``preset("authors_code")`` is the paper world with the
reset rule of the authors' published code: the launch discs (what each vehicle sees at its
start cell) are fused into the model but not marked covered, so the first step's moves are
scored as if that water were still unexplored. Preset names accept '-' for '_'
(``authors-code``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from .team import CLEANER, SCOUT


class WorldConfig(BaseModel):
    """Rules of the cleanup world (docs/world.md). Distances are in cells, time in steps."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    episode_length: int = Field(150, ge=1, description="T, steps per episode")
    trash_mean: float = Field(60.0, description="mean of K ~ N(mean, std^2)")
    trash_std: float = Field(10.0, ge=0)
    trash_fallback: int = Field(10, ge=1, description="K used when the draw is <= 0")
    source_variance: float = Field(20.0, gt=0, description="items ~ N(source, variance * I)")
    wind_row: tuple[float, float] = (0.01, 0.10)
    wind_col: tuple[float, float] = (-0.10, 0.10)
    fluctuation: float = Field(0.08, ge=0, description="per-item per-axis U(-f, f) each step")
    n_scouts: int = Field(2, ge=0)
    n_cleaners: int = Field(2, ge=0)
    scout_speed: int = Field(2, ge=1)
    cleaner_speed: int = Field(1, ge=1)
    scout_radius: float = Field(4.0, ge=0)
    cleaner_radius: float = Field(1.0, ge=0)
    trail_length: int = Field(10, ge=1)
    cover_at_reset: bool = Field(
        True,
        description="mark the launch discs covered at reset (docs/world.md); False: the authors' code, "
        "which fuses them into the model but marks water covered only from the first step on",
    )
    hop_over_land: bool = Field(
        default=False,
        description="a move needs only its target cell on water, so a scout hops over a 1-cell "
        "strip of land (the authors' code); False: every cell it passes over must be water too",
    )
    c_alpha: float = 1.0
    c_beta: float = 2.0
    c_gamma: float = 1.0
    c_delta: float = 50.0

    @model_validator(mode="after")
    def _check(self) -> WorldConfig:
        if self.n_scouts + self.n_cleaners < 1:
            raise ValueError("the fleet needs at least one vehicle (n_scouts + n_cleaners >= 1)")
        for name in ("wind_row", "wind_col"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise ValueError(f"{name} must be (low, high) with low <= high, got {(lo, hi)}")
        return self

    @classmethod
    def preset(cls, name: str = "paper", **overrides: object) -> WorldConfig:
        """A named parameter set with optional single-value overrides."""
        presets: dict[str, dict[str, object]] = {
            "paper": {},
            "paper_text": {"scout_radius": 6.0},
            "authors_code": {"cover_at_reset": False, "hop_over_land": True},
        }
        key = name.replace("-", "_")
        if key not in presets:
            raise ValueError(f"unknown preset '{name}'; expected one of {sorted(presets)}")
        return cls(**{**presets[key], **overrides})

    def fleet(self) -> Fleet:
        return Fleet.from_counts(self.n_scouts, self.n_cleaners, self)


@dataclass(frozen=True, eq=False)
class Fleet:
    """Per-vehicle team, speed (cells per step) and vision radius (cells); scouts first."""

    team: np.ndarray
    speed: np.ndarray
    radius: np.ndarray
    hop_over_land: bool = False  # WorldConfig.hop_over_land: moves need only a water target

    @classmethod
    def from_counts(cls, n_scouts: int, n_cleaners: int, config: WorldConfig) -> Fleet:
        team = np.array([SCOUT] * n_scouts + [CLEANER] * n_cleaners, dtype=np.int64)
        speed = np.where(team == SCOUT, config.scout_speed, config.cleaner_speed)
        radius = np.where(team == SCOUT, config.scout_radius, config.cleaner_radius).astype(float)
        return cls(team=team, speed=speed.astype(np.int64), radius=radius,
                   hop_over_land=config.hop_over_land)

    @property
    def n(self) -> int:
        return int(self.team.size)

    @property
    def is_cleaner(self) -> np.ndarray:
        return self.team == CLEANER

    @property
    def is_scout(self) -> np.ndarray:
        return self.team == SCOUT

    @cached_property
    def decision_order(self) -> tuple[int, ...]:
        """Cleaners decide first (the paper's safety coordination), then scouts, by id."""
        order = np.concatenate([np.flatnonzero(self.is_cleaner), np.flatnonzero(self.is_scout)])
        return tuple(order.tolist())
