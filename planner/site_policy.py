"""The fleet policy a site asks for: per team a registered policy name or a DDDQL checkpoint."""

from __future__ import annotations

from policies.base import Policy
from policies.teams import TeamPolicies
from sim import CLEANER, SCOUT

from .site import Site


def site_policy(site: Site, seed: int | None = None) -> Policy:
    """The site's team policies as one fleet policy (one joint pass when both teams agree)."""
    scout, cleaner = site.policy[SCOUT.label], site.policy[CLEANER.label]
    if scout == cleaner:
        return scout.make(seed)
    return TeamPolicies({SCOUT: scout.make(seed), CLEANER: cleaner.make(seed)}, seed)
