"""Figures of an evaluation: metric curves with 95% CI bands, and one episode's paths on the map.

Figures are built with matplotlib's object API (``Figure`` saved through the Agg canvas), never
pyplot: no display is needed, and the process-wide backend of whoever imports this is untouched.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TypedDict

import numpy as np
from matplotlib.axes import Axes
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from sim import Grid
from sim.config import SCOUT
from sim.metrics import mean_ci

from .evaluation import EvalResult
from .suite import SuiteRow

_PANELS = (
    ("ptc", "PTC (% of trash collected)", "Percentage of trash cleaned"),
    ("mse_paper", "MSE, paper convention", "Paper's 'MSE': column mean of row-RMSE of G(Y)-G(Ŷ)"),
    ("mse_plain", "plain MSE", "Plain MSE of G(Y) - G(Ŷ)"),
)
_LAND, _WATER = "#3b3b3b", "#d6eaf8"


class _PathStyle(TypedDict):
    """Line keywords of a vehicle's path (typed, so the ``**style`` calls check)."""

    ls: str
    lw: float


_SCOUT_STYLE: _PathStyle = {"ls": "--", "lw": 1.3}  # scouts: thin dashed paths, triangle at the start
_CLEANER_STYLE: _PathStyle = {"ls": "-", "lw": 2.2}  # cleaners: thick solid paths, dot at the start


def safe_name(text: str) -> str:
    """A file-name-safe version of a label."""
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in text)


def plot_curves(results: Sequence[EvalResult], path: str | Path) -> Path:
    """PTC(t), paper MSE(t) and plain MSE(t): mean and 95% CI band, one line per policy."""
    fig = Figure(figsize=(16, 4.8), layout="constrained")
    axes = fig.subplots(1, len(_PANELS))
    for ax, (metric, ylabel, title) in zip(axes, _PANELS, strict=True):
        for i, result in enumerate(results):
            curve = getattr(result, metric)
            mean, ci = mean_ci(curve, axis=0)
            steps = np.arange(curve.shape[1])
            colour = f"C{i % 10}"
            ax.plot(steps, mean, color=colour, lw=2, label=result.policy)
            ax.fill_between(steps, mean - ci, mean + ci, color=colour, alpha=0.2, lw=0)
        ax.set(xlabel="step", ylabel=ylabel, title=title, xlim=(0, steps[-1]))
        ax.grid(alpha=0.3)
    axes[0].set_ylim(0, 100)
    axes[0].legend(title="policy (band: 95% CI)", loc="upper left")
    first = results[0]
    fig.suptitle(
        f"{first.map_name}: {first.episodes} episodes, evaluation seed {first.seed}", fontsize=13
    )
    return _save(fig, path)


def plot_paths(grid: Grid, result: EvalResult, path: str | Path) -> Path:
    """The recorded episode over the map: each vehicle's path and the trash left at the end."""
    h, w = grid.shape
    map_width = 5.5  # inches; the legend sits to the right of the map
    fig = Figure(figsize=(map_width + 3.6, map_width * h / w + 1.3), layout="constrained")
    ax = fig.subplots()
    ax.imshow(grid.mask.astype(int), cmap=ListedColormap([_LAND, _WATER]), vmin=0, vmax=1)
    _draw_trash(ax, result.final_truth)
    for agent in range(result.paths.shape[1]):
        _draw_vehicle(ax, grid, result, agent)
    ep = result.recorded_episode
    ax.set(
        title=(
            f"{result.policy} on {result.map_name}: episode {ep} of evaluation seed {result.seed}\n"
            f"PTC {result.ptc[ep, -1]:.1f}% of K={result.totals[ep]}, "
            f"{int(result.final_truth.sum())} items left, {result.paths.shape[0] - 1} steps"
        ),
        xlabel="column",
        ylabel="row",
        xlim=(-0.5, w - 0.5),
        ylim=(h - 0.5, -0.5),
    )
    ax.legend(handles=_legend_handles(result), loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return _save(fig, path)


def _draw_trash(ax: Axes, counts: np.ndarray) -> None:
    rows, cols = np.nonzero(counts)
    sizes = 25 + 25 * np.sqrt(counts[rows, cols])  # area grows with the items in the cell
    ax.scatter(cols, rows, s=sizes, marker="s", c="gold", edgecolors="black", lw=0.5, zorder=3)


def _draw_vehicle(ax: Axes, grid: Grid, result: EvalResult, agent: int) -> None:
    rc = grid.cell_of(result.paths[:, agent])
    scout = result.teams[agent] == SCOUT
    colour = f"C{agent % 10}"
    style = _SCOUT_STYLE if scout else _CLEANER_STYLE
    ax.plot(rc[:, 1], rc[:, 0], color=colour, alpha=0.9, zorder=4, **style)
    marker = "^" if scout else "o"
    ax.scatter(rc[0, 1], rc[0, 0], marker=marker, s=110, c=colour, edgecolors="white", zorder=5)
    ax.scatter(rc[-1, 1], rc[-1, 0], marker="X", s=90, c=colour, edgecolors="black", zorder=5)


def _legend_handles(result: EvalResult) -> list[Line2D]:
    handles = []
    for agent, team in enumerate(result.teams):
        scout = team == SCOUT
        label = f"vehicle {agent} ({'scout' if scout else 'cleaner'})"
        style = _SCOUT_STYLE if scout else _CLEANER_STYLE
        marker = "^" if scout else "o"
        handles.append(Line2D([], [], color=f"C{agent % 10}", label=label, marker=marker, **style))
    handles += [
        Line2D([], [], ls="", marker="^", color="grey", label="start (scout: ▲, cleaner: ●)"),
        Line2D([], [], ls="", marker="X", color="grey", label="end"),
        Line2D([], [], ls="", marker="s", mfc="gold", mec="black", label="trash left (cell)"),
        Line2D([], [], ls="", marker="s", mfc=_LAND, mec=_LAND, label="land"),
        Line2D([], [], ls="", marker="s", mfc=_WATER, mec="grey", label="water"),
    ]
    return handles


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def write_plots(grid: Grid, results: Sequence[EvalResult], out_dir: str | Path) -> list[Path]:
    """All figures of an evaluation into ``out_dir``; returns the PNG paths."""
    out_dir = Path(out_dir)
    stem = safe_name(results[0].map_name)
    paths = [plot_curves(results, out_dir / f"{stem}_curves.png")]
    for result in results:
        name = safe_name(result.policy)
        paths.append(plot_paths(grid, result, out_dir / f"{stem}_{name}_paths.png"))
    return paths


def plot_suite(rows: Sequence[SuiteRow], path: str | Path) -> Path:
    """The suite's paired differences (policy minus baseline, final PTC) per map, with 95% CI
    bars, grouped as the table is."""
    cells = [r.cells() for r in rows]
    fig = Figure(figsize=(8, 0.35 * len(cells) + 1.6))
    ax = fig.add_subplot()
    y = np.arange(len(cells))[::-1]
    colours = {"heldout": "#2e86c1", "paper": "#ca6f1e", "sites": "#239b56"}
    ax.barh(y, [c["difference"] for c in cells], xerr=[c["difference_ci"] for c in cells],
            color=[colours.get(str(c["group"]), "grey") for c in cells], capsize=3)
    ax.set_yticks(y, [f"{c['group']}: {c['map']} ({c['rows']}x{c['cols']})" for c in cells],
                  fontsize=8)
    ax.axvline(0.0, color="black", lw=0.8)
    ax.set_xlabel(f"final PTC, {rows[0].policy.policy} minus {rows[0].baseline.policy} "
                  "(points, paired episodes, 95% CI)")
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    return _save(fig, path)
