"""``trashfleet site show``: a site's summary as text and its grid as a picture.

The picture is drawn in the grid's own frame (UTM metres from the grid's south-west corner,
north up), so cells are exact squares; the area outline and holes are the same projected
polygons that built the mask. The background and its scale bar are :mod:`planner.site_figure`'s,
shared with ``mission.png`` and ``trashfleet replay``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .site import Site, SiteConfigError, default_site_path, load_site

if TYPE_CHECKING:
    from matplotlib.figure import Figure

DEPLOY_COLOUR = "#f39c12"


def show_site(path: str | Path, png_out: str | Path | None = None) -> str:
    """Load a site; return a printable summary and, if ``png_out`` is given, draw the grid there.

    Raises :class:`planner.site.SiteConfigError` for an invalid file.
    """
    site = load_site(path)
    if png_out is not None:
        draw_site(site, png_out)
    return summarize(site)


def summarize(site: Site) -> str:
    """Name, grid size, cell size, water cells, deployment, mission, bus and the fleet table."""
    geo, cfg = site.geo, site.config
    h, w = geo.shape
    s = geo.cell_size_m
    nw_lat, nw_lon = geo.cell_to_latlon(-0.5, -0.5)
    policies = ", ".join(
        f"{team}: {ref}" for team, ref in site.policy.items()
    )
    lines = [f"Site      {site.name}  ({site.path})"]
    if cfg.description:
        lines.append(f"          {cfg.description}")
    lines += [
        f"Grid      {h} x {w} cells (rows x cols) of {s:g} m = {h * s:.0f} m x {w * s:.0f} m",
        f"Frame     UTM zone {geo.utm_zone} (EPSG:{geo.epsg}), north-up, "
        + f"NW corner {_deg(nw_lat, 'N', 'S')} {_deg(nw_lon, 'E', 'W')}",
        f"Water     {int(geo.mask.sum())} cells = {100 * geo.water_share:.1f} % of the grid, "
        + f"{geo.n_holes} hole(s)",
        f"Deploy    {len(site.deploy_cells)} cells",
        f"Mission   {site.mission_steps} steps x {site.step_seconds:g} s "
        + f"(timeout {site.step_timeout_s:g} s), return home: {'yes' if site.return_home else 'no'}",
        f"Zenoh     {site.zenoh.mode}, connect {', '.join(site.zenoh.connect) or '-'}, "
        + f"key prefix {site.key_prefix}",
        f"Policy    {policies}",
        "Fleet",
        *_fleet_table(site),
    ]
    lines += [f"Warning   {w}" for w in site.warnings]
    return "\n".join(lines)


def _deg(value: float, pos: str, neg: str) -> str:
    return f"{abs(value):.5f} {pos if value >= 0 else neg}"


def _fleet_table(site: Site) -> list[str]:
    header = ("agent", "id", "team", "sysid", "mavlink", "speed m/s", "cells/step",
              "camera m", "radius cells")
    rows = [
        (str(v.index), v.id, v.team, str(v.sysid), v.mavlink, f"{v.speed_mps:g}",
         str(v.cells_per_step), f"{v.camera_radius_m:g}", f"{v.radius_cells:g}")
        for v in site.vehicles
    ]
    widths = [max(len(r[i]) for r in (header, *rows)) for i in range(len(header))]
    return ["  " + "  ".join(c.ljust(wd) for c, wd in zip(r, widths, strict=True)).rstrip()
            for r in (header, *rows)]


# -- the picture ---------------------------------------------------------------------------------
def draw_site(site: Site, png_out: str | Path) -> Path:
    """Write a PNG of the grid in metres (see :mod:`planner.site_figure`) with the deploy cells."""
    fig = site_figure(site)
    png_out = Path(png_out)
    png_out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png_out, dpi=110, bbox_inches="tight")
    return png_out


def site_figure(site: Site) -> Figure:
    """The site picture as a matplotlib Figure (object API: no pyplot state to leak)."""
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    from .site_figure import background_legend, draw_site_background

    geo = site.geo
    h, w = geo.shape
    s = geo.cell_size_m
    plot_w = 7.5  # inches for the map itself; the legend sits to its right
    fig = Figure(figsize=(plot_w + 2.5, min(11.0, max(3.5, plot_w * h / w + 1.6))))
    ax = fig.add_subplot()
    frame = draw_site_background(ax, geo)
    x, y = frame.cell_xy(site.deploy_cells[:, 0], site.deploy_cells[:, 1])
    ax.scatter(x, y, marker="s", s=_marker_size(fig, ax, s), facecolor=DEPLOY_COLOUR,
               edgecolor="black", linewidth=0.5, zorder=3)
    _decorate(ax, site, s, h)
    ax.legend(handles=[*background_legend(),
                       Patch(facecolor=DEPLOY_COLOUR, edgecolor="black", label="deploy cell")],
              loc="upper left", bbox_to_anchor=(1.1, 1.0), fontsize=8, frameon=False)
    return fig


def _marker_size(fig: Figure, ax: Any, cell_m: float) -> float:
    """Scatter size (points^2) of about 70 % of a cell, so deploy cells read as cells."""
    fig.draw_without_rendering()  # applies the equal aspect, which shrinks the axes box
    x_span = np.diff(ax.get_xlim())[0]
    width_pt = ax.get_window_extent().width * 72.0 / fig.dpi
    return float((0.7 * cell_m / x_span * width_pt) ** 2)


def _decorate(ax: Any, site: Site, s: float, h: int) -> None:
    from matplotlib.ticker import MaxNLocator

    geo = site.geo
    top = ax.secondary_xaxis("top", functions=(lambda m: m / s, lambda c: c * s))
    top.set_xlabel("col")
    top.xaxis.set_major_locator(MaxNLocator(integer=True))
    right = ax.secondary_yaxis("right", functions=(lambda m: h - m / s, lambda r: (h - r) * s))
    right.set_ylabel("row (0 = north)")
    right.yaxis.set_major_locator(MaxNLocator(integer=True))
    nw_lat, nw_lon = geo.cell_to_latlon(-0.5, -0.5)
    se_lat, se_lon = geo.cell_to_latlon(h - 0.5, geo.shape[1] - 0.5)
    ax.set_title(
        f"{site.name}: {h} x {geo.shape[1]} cells of {s:g} m, "
        f"{int(geo.mask.sum())} water ({100 * geo.water_share:.0f} %), "
        f"{len(site.deploy_cells)} deploy\n"
        f"NW {_deg(nw_lat, 'N', 'S')} {_deg(nw_lon, 'E', 'W')}   "
        f"SE {_deg(se_lat, 'N', 'S')} {_deg(se_lon, 'E', 'W')}   (N up)",
        fontsize=10,
    )


# -- CLI -----------------------------------------------------------------------------------------
SITE_HELP = "inspect a field site config"


def configure_site_parser(parser: argparse.ArgumentParser) -> None:
    """Declare ``site show [PATH] [--png OUT]`` on the ``site`` command's parser."""
    commands = parser.add_subparsers(dest="site_command", metavar="COMMAND", required=True)
    show = commands.add_parser("show", help="validate a site, print its summary, draw its grid")
    show.add_argument("path", nargs="?", type=Path, default=None,
                      help="site YAML (default: the shipped default site)")
    show.add_argument("--png", type=Path, default=None, metavar="OUT",
                      help="write a picture of the grid to this PNG file")
    export = commands.add_parser(
        "export", help="write a site's grid as a training map (0/1 CSV + YAML sidecar)")
    export.add_argument("path", nargs="?", type=Path, default=None,
                        help="site YAML (default: the shipped default site)")
    export.add_argument("--out", type=Path, required=True, metavar="CSV",
                        help="the CSV to write (its sidecar goes beside it, same stem)")
    parser.set_defaults(func=run_site)


def add_site_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register the ``site`` command on a sub-parsers action; its handler is ``args.func``."""
    parser = subparsers.add_parser("site", help=SITE_HELP, description=SITE_HELP)
    configure_site_parser(parser)
    return parser


def run_site(args: argparse.Namespace) -> int:
    """Run a ``site`` sub-command: 0 when the site is valid, 2 (errors on stderr) when not."""
    path = args.path or default_site_path()
    try:
        if args.site_command == "export":
            print(f"Map       {export_site_grid(load_site(path), args.out)}")
            return 0
        print(show_site(path, args.png))
    except SiteConfigError as exc:
        print(exc, file=sys.stderr)
        return 2
    if args.png is not None:
        print(f"Picture   {args.png}")
    return 0


def export_site_grid(site: Site, csv_path: str | Path) -> Path:
    """Write the site's grid and deployment cells as a map for ``trashfleet train``/``eval``."""
    from sim.grid import save_grid

    return save_grid(site.grid, csv_path, site=str(site.path),
                     cell_size_m=site.cell_size_m)
