"""``trashfleet site show``: a site's summary as text and its grid as a picture.

The picture is drawn in the grid's own frame (UTM metres from the grid's south-west corner,
north up), so cells are exact squares; the area outline and holes are the same projected
polygons that built the mask.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from .site import Site, SiteConfigError, default_site_path, load_site

WATER_COLOUR = "#7fb3e0"
LAND_COLOUR = "#e3dccb"
HOLE_COLOUR = "#c0392b"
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
    """Write a PNG of the grid (water cells coloured) under the area outline, holes, deploy cells."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    geo = site.geo
    h, w = geo.shape
    s = geo.cell_size_m
    x0, y0 = geo.origin_utm
    south = y0 - h * s  # plot frame: metres east of the west edge, north of the south edge

    plot_w = 7.5  # inches for the map itself; the legend sits to its right
    fig, ax = plt.subplots(figsize=(plot_w + 2.5, min(11.0, max(3.5, plot_w * h / w + 1.6))))
    ax.imshow(geo.mask, cmap=ListedColormap([LAND_COLOUR, WATER_COLOUR]), vmin=0, vmax=1,
              origin="upper", extent=(0, w * s, 0, h * s), interpolation="nearest")
    if max(h, w) <= 150:  # cell edges, when they are still big enough to see
        ax.set_xticks(np.arange(0, w * s + 1e-6, s), minor=True)
        ax.set_yticks(np.arange(0, h * s + 1e-6, s), minor=True)
        ax.grid(which="minor", color="white", linewidth=0.3, alpha=0.6)
    for ring in _rings_xy(geo.area_utm, x0, south, interiors=False):
        ax.plot(*ring, color="black", linewidth=1.4)
    holes = [r for h in geo.holes_utm for r in _rings_xy(h, x0, south, interiors=False)]
    for ring in holes + list(_rings_xy(geo.area_utm, x0, south, interiors=True, exterior=False)):
        ax.fill(*ring, facecolor="none", edgecolor=HOLE_COLOUR, hatch="///", linewidth=1.0)
    ax.set_xlim(0, w * s)  # holes may reach past the grid (piers to the quay): clip to it
    ax.set_ylim(0, h * s)
    ax.set_aspect("equal")
    rows, cols = site.deploy_cells[:, 0], site.deploy_cells[:, 1]
    ax.scatter((cols + 0.5) * s, (h - rows - 0.5) * s, marker="s", s=_marker_size(fig, ax, s),
               facecolor=DEPLOY_COLOUR, edgecolor="black", linewidth=0.5, zorder=3)
    _decorate(ax, site, s, h)
    ax.legend(handles=[
        Patch(facecolor=WATER_COLOUR, label="water cell"),
        Patch(facecolor=LAND_COLOUR, label="land / outside"),
        Patch(facecolor="none", edgecolor="black", label="area outline"),
        Patch(facecolor="none", edgecolor=HOLE_COLOUR, hatch="///", label="hole (pier, pontoon)"),
        Patch(facecolor=DEPLOY_COLOUR, edgecolor="black", label="deploy cell"),
    ], loc="upper left", bbox_to_anchor=(1.1, 1.0), fontsize=8, frameon=False)
    png_out = Path(png_out)
    png_out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png_out, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return png_out


def _rings_xy(geom, x0: float, south: float, interiors: bool, exterior: bool = True):
    """(xs, ys) of the rings of a (multi)polygon, shifted into the plot frame."""
    polys = getattr(geom, "geoms", [geom])
    for poly in polys:
        rings = ([poly.exterior] if exterior else []) + (list(poly.interiors) if interiors else [])
        for ring in rings:
            xy = np.asarray(ring.coords)
            yield xy[:, 0] - x0, xy[:, 1] - south


def _marker_size(fig, ax, cell_m: float) -> float:
    """Scatter size (points^2) of about 70 % of a cell, so deploy cells read as cells."""
    fig.canvas.draw()
    x_span = np.diff(ax.get_xlim())[0]
    width_pt = ax.get_window_extent().width * 72.0 / fig.dpi
    return float((0.7 * cell_m / x_span * width_pt) ** 2)


def _decorate(ax, site: Site, s: float, h: int) -> None:
    from matplotlib.ticker import MaxNLocator

    geo = site.geo
    ax.set_xlabel(f"metres east (UTM {geo.utm_zone} grid, west edge = 0)")
    ax.set_ylabel("metres north (south edge = 0)")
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

    return save_grid(site.geo.grid(site.deploy_cells), csv_path, site=str(site.path),
                     cell_size_m=site.cell_size_m)
