"""The evaluation suite for policies that must carry to new harbours: a policy against a
baseline (Greedy) on the same episodes of many maps, reported as paired differences.

The suite's maps come in groups: ``heldout`` (the fixed generated set of
:func:`sim.harbour.heldout_harbours`, never trained on), ``paper`` (the paper's two maps) and
``sites`` (the shipped sites' grids); the command line assembles them (it owns site loading
and where the paper's maps live). Each map runs the paper's protocol
(:func:`policies.evaluation.evaluate`: 100 episodes, seed 3, the world's fleet) for both
policies, so episode ``i`` is the same world for both and the per-episode difference of final
PTC is a paired sample. A group's summary pools its maps' paired differences, every map
weighing the same.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim import Grid, WorldConfig
from sim.metrics import mean_ci

from .evaluation import EvalResult, PolicyFactory, evaluate

GROUPS = ("heldout", "paper", "sites")


@dataclass(frozen=True)
class SuiteMap:
    """One map of the suite and the group it reports under."""

    group: str
    grid: Grid


@dataclass(frozen=True)
class SuiteRow:
    """One map's evaluation of the policy and of the baseline on the same episodes."""

    group: str
    grid: Grid
    policy: EvalResult
    baseline: EvalResult

    @property
    def differences(self) -> np.ndarray:
        """(n,) final PTC of the policy minus the baseline's, episode by episode."""
        return self.policy.final("ptc") - self.baseline.final("ptc")

    def cells(self) -> dict[str, Any]:
        """The row as printed and saved: sizes, both PTCs and the paired difference, +-95% CI."""
        ptc, ptc_ci = mean_ci(self.policy.final("ptc"))
        base, base_ci = mean_ci(self.baseline.final("ptc"))
        diff, diff_ci = mean_ci(self.differences)
        h, w = self.grid.shape
        return {"group": self.group, "map": self.grid.name, "rows": h, "cols": w,
                "water_cells": int(self.grid.mask.sum()), "episodes": self.policy.episodes,
                "ptc": float(ptc), "ptc_ci": float(ptc_ci), "baseline_ptc": float(base),
                "baseline_ptc_ci": float(base_ci), "difference": float(diff),
                "difference_ci": float(diff_ci),
                "ms_per_decision": self.policy.ms_per_decision}


def run_suite(maps: Sequence[SuiteMap], policy: str | PolicyFactory,
              baseline: str | PolicyFactory = "greedy", *, episodes: int = 100, seed: int = 3,
              config: WorldConfig | None = None, progress: object = None) -> list[SuiteRow]:
    """Evaluate ``policy`` and ``baseline`` on every map, on the same episodes."""
    rows = []
    for entry in maps:
        results = [evaluate(entry.grid, p, episodes=episodes, seed=seed, config=config,
                            progress=progress) for p in (policy, baseline)]
        rows.append(SuiteRow(entry.group, entry.grid, *results))
    return rows


def group_summary(rows: Sequence[SuiteRow], group: str) -> dict[str, float] | None:
    """A group's mean paired difference (maps weigh the same) with its 95% CI, its worst map's
    difference, and both mean PTCs; None when the suite has no map of the group."""
    members = [r for r in rows if r.group == group]
    if not members:
        return None
    per_map = np.stack([r.differences for r in members])  # (maps, episodes)
    # the mean over maps of each episode index: one paired sample per index, maps equal
    mean, ci = mean_ci(per_map.mean(axis=0))
    worst = min(members, key=lambda r: float(r.differences.mean()))
    return {"maps": len(members), "difference": float(mean), "difference_ci": float(ci),
            "worst_map_difference": float(worst.differences.mean()),
            "ptc": float(np.mean([r.policy.final("ptc").mean() for r in members])),
            "baseline_ptc": float(np.mean([r.baseline.final("ptc").mean() for r in members]))}


def format_suite(rows: Sequence[SuiteRow]) -> str:
    """The per-map table and one summary line per group, as plain text."""
    if not rows:
        return "(no maps)"
    policy, baseline = rows[0].policy.policy, rows[0].baseline.policy
    head = (f"{'group':8} {'map':22} {'size':>9} {'water':>6}  {policy[:20]:>20}  "
            f"{baseline[:14]:>14}  {'difference':>15}")
    lines = [head, "-" * len(head)]
    for row in rows:
        c = row.cells()
        lines.append(f"{c['group']:8} {c['map']:22} {c['rows']:>4}x{c['cols']:<4} "
                     f"{c['water_cells']:>6}  {c['ptc']:>12.2f} ± {c['ptc_ci']:5.2f}  "
                     f"{c['baseline_ptc']:>6.2f} ± {c['baseline_ptc_ci']:5.2f}  "
                     f"{c['difference']:>+7.2f} ± {c['difference_ci']:5.2f}")
    for group in GROUPS:
        summary = group_summary(rows, group)
        if summary is not None:
            lines.append(f"{group}: {summary['maps']} maps, {policy} {summary['ptc']:.2f} vs "
                         f"{baseline} {summary['baseline_ptc']:.2f}: paired difference "
                         f"{summary['difference']:+.2f} ± {summary['difference_ci']:.2f} "
                         f"(worst map {summary['worst_map_difference']:+.2f})")
    return "\n".join(lines)
