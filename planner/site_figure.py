"""The site as a figure background, shared by ``site show --png`` and ``mission.png``/replay.

Both draw in one frame: metres east and north of the grid's south-west corner (the UTM frame
the grid was laid in, shifted so the numbers stay small), north up, cells exact squares. The
water mask, the area outline, the holes (hatched), the cell edges and a scale bar are drawn
here once, so the two figures cannot drift apart. Where no site is at hand (a log replayed
without its site file) :func:`draw_cell_background` draws the mask alone in grid cells.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from matplotlib.artist import Artist
from matplotlib.axes import Axes
from matplotlib.colors import ListedColormap
from matplotlib.patches import Patch

from .site_grid import SiteGrid

WATER_COLOUR = "#7fb3e0"
LAND_COLOUR = "#e3dccb"
HOLE_COLOUR = "#c0392b"


@dataclass(frozen=True)
class GridFrame:
    """Where cells fall in the figure: ``unit`` per cell (metres, or 1 for grid cells)."""

    shape: tuple[int, int]
    cell: float
    unit: str  # "m" or "cells": for the axis labels and the scale bar

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(left, right, bottom, top) of the whole grid, for imshow and the axis limits."""
        h, w = self.shape
        return 0.0, w * self.cell, 0.0, h * self.cell

    def cell_xy(self, rows: Any, cols: Any) -> tuple[np.ndarray, np.ndarray]:
        """Figure (x, y) of cell centres; rows count down from the north edge, y counts up."""
        h = self.shape[0]
        x = (np.asarray(cols, float) + 0.5) * self.cell
        y = (h - np.asarray(rows, float) - 0.5) * self.cell
        return x, y


def draw_site_background(ax: Axes, geo: SiteGrid) -> GridFrame:
    """Draw the site's grid in metres: mask, outline, holes, cell edges, labels, scale bar."""
    h, w = geo.shape
    frame = GridFrame(shape=(h, w), cell=geo.cell_size_m, unit="m")
    _draw_mask(ax, geo.mask, frame)
    x0, north = geo.origin_utm
    south = north - h * geo.cell_size_m
    for xs, ys in rings_xy(geo.area_utm, x0, south, interiors=False):
        ax.plot(xs, ys, color="black", linewidth=1.4)
    holes = [r for hole in geo.holes_utm for r in rings_xy(hole, x0, south, interiors=False)]
    holes += list(rings_xy(geo.area_utm, x0, south, interiors=True, exterior=False))
    for xs, ys in holes:
        ax.fill(xs, ys, facecolor="none", edgecolor=HOLE_COLOUR, hatch="///", linewidth=1.0)
    _limit(ax, frame)  # holes may reach past the grid (piers to the quay): clip to it
    ax.set_xlabel(f"metres east (UTM {geo.utm_zone} grid, west edge = 0)")
    ax.set_ylabel("metres north (south edge = 0)")
    add_scale_bar(ax, frame)
    return frame


def draw_cell_background(ax: Axes, mask: np.ndarray) -> GridFrame:
    """The mask alone, in grid cells (no site geometry known): the same orientation, no scale."""
    frame = GridFrame(shape=(int(mask.shape[0]), int(mask.shape[1])), cell=1.0, unit="cells")
    _draw_mask(ax, mask, frame)
    _limit(ax, frame)
    ax.set_xlabel("cells east (column)")
    ax.set_ylabel("cells north of the south edge")
    return frame


def background_legend() -> list[Artist]:
    """Legend entries for what :func:`draw_site_background` draws."""
    return [
        Patch(facecolor=WATER_COLOUR, label="water cell"),
        Patch(facecolor=LAND_COLOUR, label="land / outside"),
        Patch(facecolor="none", edgecolor="black", label="area outline"),
        Patch(facecolor="none", edgecolor=HOLE_COLOUR, hatch="///", label="hole (pier, pontoon)"),
    ]


def add_scale_bar(ax: Axes, frame: GridFrame) -> float:
    """A round-length bar (1, 2 or 5 x 10^k) of about a fifth of the grid's width, lower left
    and boxed so it reads over water or land; -> its length in the frame's unit."""
    from mpl_toolkits.axes_grid1.anchored_artists import (  # type: ignore[import-untyped]
        AnchoredSizeBar,
    )

    length = nice_length(frame.extent[1] / 5.0)
    bar = AnchoredSizeBar(ax.transData, length, f"{length:g} {frame.unit}", "lower left",
                          pad=0.4, borderpad=0.6, sep=3, frameon=True, size_vertical=0,
                          fontproperties={"size": 8})
    bar.patch.set_alpha(0.8)
    ax.add_artist(bar)
    return length


def nice_length(target: float) -> float:
    """The largest 1, 2 or 5 x 10^k not above ``target`` (``target`` > 0)."""
    power = 10.0 ** np.floor(np.log10(target))
    return float(max(m * power for m in (1.0, 2.0, 5.0) if m * power <= target * (1 + 1e-9)))


def rings_xy(geom: Any, x0: float, south: float, interiors: bool,
             exterior: bool = True) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """(xs, ys) of the rings of a UTM (multi)polygon, shifted into the figure frame."""
    for poly in getattr(geom, "geoms", [geom]):
        rings = ([poly.exterior] if exterior else []) + (list(poly.interiors) if interiors else [])
        for ring in rings:
            xy = np.asarray(ring.coords)
            yield xy[:, 0] - x0, xy[:, 1] - south


def _draw_mask(ax: Axes, mask: np.ndarray, frame: GridFrame) -> None:
    h, w = frame.shape
    ax.imshow(mask, cmap=ListedColormap([LAND_COLOUR, WATER_COLOUR]), vmin=0, vmax=1,
              origin="upper", extent=frame.extent, interpolation="nearest")
    if max(h, w) <= 150:  # cell edges, while they are still big enough to see
        ax.set_xticks(np.arange(0, w * frame.cell + 1e-6, frame.cell), minor=True)
        ax.set_yticks(np.arange(0, h * frame.cell + 1e-6, frame.cell), minor=True)
        ax.grid(which="minor", color="white", linewidth=0.3, alpha=0.6)


def _limit(ax: Axes, frame: GridFrame) -> None:
    left, right, bottom, top = frame.extent
    ax.set_xlim(left, right)
    ax.set_ylim(bottom, top)
    ax.set_aspect("equal")
