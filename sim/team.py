"""The two teams of the fleet: the one definition every package uses.

A team has a code (the integer stored in the sim's per-agent arrays, so that ``fleet.team ==
Team.SCOUT`` works on numpy arrays) and a label (how configs, messages, checkpoints and logs
spell it). This module imports nothing beyond the standard library, so the wire format
(:mod:`planner.messages`) can use it without loading the simulator.
"""

from __future__ import annotations

from enum import IntEnum
from typing import Literal, get_args

TeamName = Literal["scout", "cleaner"]
"""A team's label, as configs and messages spell it (a pydantic field type)."""


class Team(IntEnum):
    """A vehicle's team. Scouts are fast with a wide camera; cleaners are slow and collect."""

    SCOUT = 0
    CLEANER = 1

    @property
    def label(self) -> TeamName:
        """The lower-case name used on the wire and in configs: ``"scout"`` or ``"cleaner"``."""
        return TEAM_LABELS[self.value]

    @classmethod
    def from_label(cls, label: str) -> Team:
        """The team called ``label``; a ValueError names the labels expected."""
        try:
            return cls(TEAM_LABELS.index(label))
        except ValueError:
            raise ValueError(f"unknown team {label!r}: expected one of {list(TEAM_LABELS)}") from None


TEAM_LABELS: tuple[TeamName, ...] = get_args(TeamName)
"""Every team's label, in code order (scouts first, as fleets are sorted)."""

assert [t.name.lower() for t in Team] == list(TEAM_LABELS), "Team and TeamName disagree"

SCOUT, CLEANER = Team.SCOUT, Team.CLEANER
