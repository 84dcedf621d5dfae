"""Pictures of a mission from its log: the boats' paths over the site and the trash left.

Used at the end of ``trashfleet sim`` and by ``trashfleet replay LOG``. The figure is drawn in
metres east/north of the grid's south-west corner over the water polygon and its holes, with a
scale bar (the background is :mod:`planner.site_figure`'s, the same as ``site show``'s). The
geometry comes from the site: the one passed in, or the site file named in the log's header.
Where that file is missing, invalid, or no longer matches the grid in the log (the log carries
its mask), the figure falls back to grid cells and its title says why, so a log can still be
rendered anywhere.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .mission_log import LoggedMission, read_log

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from .site import Site
    from .site_figure import GridFrame
    from .site_grid import SiteGrid

TEAM_STYLE = {"scout": ("--", "^"), "cleaner": ("-", "o")}


def render_mission(log_path: str | Path, png: str | Path, site: Site | None = None) -> Path:
    """Write a PNG of the logged mission's paths (and, for simulated ones, the trash left).

    ``site``: the mission's site, when the caller has it; by default the site file named in
    the log's header is loaded (see the module doc for the fallback to grid cells).
    """
    fig = mission_figure(read_log(log_path), site)
    png = Path(png)
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    return png


def mission_figure(mission: LoggedMission, site: Site | None = None) -> Figure:
    """The mission picture as a matplotlib Figure (object API: no pyplot state to leak)."""
    from matplotlib.figure import Figure

    from .site_figure import background_legend, draw_cell_background, draw_site_background

    geo, why_not = _site_grid(mission, site)
    fig = Figure(figsize=(10, 7))
    ax = fig.add_subplot()
    if geo is not None:
        frame = draw_site_background(ax, geo)
        extra = background_legend()
    else:
        frame = draw_cell_background(ax, mission.mask)
        extra = []
    _draw_trash(ax, mission, frame)
    _draw_paths(ax, mission, frame)
    title = _title(mission)
    if why_not:
        title += f"\ndrawn in grid cells: {why_not}"
    ax.set_title(title, fontsize=10)
    handles, _labels = ax.get_legend_handles_labels()
    ax.legend(handles=[*handles, *extra], loc="upper left", bbox_to_anchor=(1.02, 1.0),
              fontsize=8)
    fig.tight_layout()
    return fig


def _site_grid(mission: LoggedMission, site: Site | None) -> tuple[SiteGrid | None, str]:
    """The site's grid when it is the grid the log was planned on; else None and why not."""
    if site is None:
        site_file = mission.header.get("site_file")
        if not site_file:
            return None, "the log names no site file"
        from .site import SiteConfigError, load_site

        try:
            site = load_site(site_file)
        except (SiteConfigError, OSError):  # a log copied off the machine it was flown from
            return None, f"site file {site_file} is unavailable or invalid"
    geo = site.geo
    if geo.mask.shape != mission.mask.shape or not np.array_equal(geo.mask, mission.mask):
        return None, f"site {site.path} no longer matches the logged grid"
    return geo, ""


def _draw_paths(ax: Axes, mission: LoggedMission, frame: GridFrame) -> None:
    colours = ["tab:green", "tab:olive", "tab:red", "tab:orange", "tab:purple", "tab:brown"]
    for i, vehicle in enumerate(mission.header["vehicles"]):
        nodes = np.array([s["nodes"][i] for s in mission.steps if s["present"][i]])
        if len(nodes) == 0:
            continue
        x, y = frame.cell_xy(nodes[:, 0], nodes[:, 1])  # the cells the planner had it in
        line, marker = TEAM_STYLE.get(vehicle["team"], ("-", "s"))
        colour = colours[i % len(colours)]
        ax.plot(x, y, line, color=colour, lw=1.4, label=f"{vehicle['id']} ({vehicle['team']})")
        ax.plot(x[0], y[0], marker, color=colour, ms=8, mec="black")
        ax.plot(x[-1], y[-1], "x", color=colour, ms=8, mew=2)


def _draw_trash(ax: Axes, mission: LoggedMission, frame: GridFrame) -> None:
    last: dict[str, Any] = mission.steps[-1] if mission.steps else {}
    cells = np.array(last.get("trash_cells") or [], dtype=float).reshape(-1, 3)
    if len(cells):
        x, y = frame.cell_xy(cells[:, 0], cells[:, 1])
        ax.scatter(x, y, s=12 + 18 * cells[:, 2], c="gold", marker="s", edgecolors="black",
                   linewidths=0.4, label="trash left (ground truth)", zorder=3)


def _title(mission: LoggedMission) -> str:
    h = mission.header
    steps = len(mission.steps)
    end = mission.end["reason"] if mission.end else "cut short (no end record)"
    text = f"{h['site']}: {steps}/{h['steps']} steps, {end}; policy {h['policy']}"
    if mission.steps and "ptc" in mission.steps[-1]:
        text += f"\nPTC {mission.steps[-1]['ptc']:.1f}% (simulated ground truth)"
    return text
