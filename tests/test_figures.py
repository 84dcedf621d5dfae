"""Figures in the world's units: ``site show --png`` and ``mission.png``/replay draw on metres
east/north of the grid's south-west corner, over the water polygon, with a scale bar; a log
whose site file is gone falls back to grid cells and says so."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from matplotlib.axes import Axes
from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

from planner.mission_log import MissionLog, read_log
from planner.report import mission_figure, render_mission
from planner.site import Site, load_site
from planner.site_figure import nice_length
from planner.site_show import draw_site, site_figure

FIX = Path(__file__).parent / "fixtures_site"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def basin() -> Site:
    return load_site(FIX / "plan_site.yaml")  # 16 x 22 cells of 10 m with two holes


def _scale_bars(ax: Axes) -> list[AnchoredSizeBar]:
    return [a for a in ax.get_children() if isinstance(a, AnchoredSizeBar)]


def _assert_in_metres(ax: Axes, site: Site) -> None:
    h, w = site.geo.shape
    s = site.cell_size_m
    assert ax.get_xlim() == (0.0, w * s) and ax.get_ylim() == (0.0, h * s)
    assert ax.get_xlabel().startswith("metres east") and ax.get_ylabel().startswith("metres north")
    assert len(_scale_bars(ax)) == 1
    # the area outline: the polygon's projected exterior, in the figure frame
    x0, north = site.geo.origin_utm
    exterior = np.asarray(site.geo.area_utm.exterior.coords) - (x0, north - h * s)
    assert any(np.allclose(line.get_xydata(), exterior) for line in ax.get_lines())


def _write_log(path: Path, site: Site, site_file: str | None) -> list[list[int]]:
    """A two-boat mission log on the site's grid (what 'trashfleet sim' writes, cut down)."""
    nodes = [[[14, 1], [14, 3]], [[13, 2], [14, 4]], [[12, 3], [13, 5]]]
    with MissionLog(path, durable=False) as log:
        header = {"site": site.name, "steps": 3, "policy": "greedy",
                  "cell_size_m": site.cell_size_m, "shape": list(site.geo.shape),
                  "mask": ["".join("1" if x else "0" for x in row) for row in site.geo.mask],
                  "vehicles": [{"id": "s1", "team": "scout"}, {"id": "c1", "team": "cleaner"}]}
        if site_file is not None:
            header["site_file"] = site_file
        log.header(**header)
        for step, at in enumerate(nodes):
            log.step(step=step, nodes=at, present=[True, True], ptc=10.0 * step,
                     trash_cells=[[2, 2, 3], [10, 20, 1]])
        log.end(reason="completed")
    return [n[0] for n in nodes]


def test_nice_scale_lengths() -> None:
    assert [nice_length(t) for t in (44.0, 20.0, 9.9, 0.7, 1234.0)] == [20, 20, 5, 0.5, 1000]


def test_site_show_draws_in_metres_with_polygon_and_scale_bar(basin: Site, tmp_path: Path) -> None:
    png = draw_site(basin, tmp_path / "site.png")
    assert png.read_bytes()[:8] == PNG_MAGIC
    ax = site_figure(basin).axes[0]
    _assert_in_metres(ax, basin)
    assert "deploy cell" in [t.get_text() for t in ax.get_legend().get_texts()]


def test_mission_figure_draws_in_metres_from_the_logged_site_file(basin: Site,
                                                                  tmp_path: Path) -> None:
    log = tmp_path / "mission.jsonl"
    scout_cells = _write_log(log, basin, str(FIX / "plan_site.yaml"))
    png = render_mission(log, tmp_path / "mission.png")
    assert png.read_bytes()[:8] == PNG_MAGIC
    ax = mission_figure(read_log(log)).axes[0]
    _assert_in_metres(ax, basin)
    assert "grid cells" not in ax.get_title()
    # the scout's path runs through its cells' centres, in metres
    s, h = basin.cell_size_m, basin.geo.shape[0]
    expected = [((c + 0.5) * s, (h - r - 0.5) * s) for r, c in scout_cells]
    path = next(line for line in ax.get_lines() if line.get_label() == "s1 (scout)")
    assert np.allclose(path.get_xydata(), expected)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "trash left (ground truth)" in labels and "hole (pier, pontoon)" in labels


def test_mission_figure_takes_the_callers_site_and_falls_back_to_cells(basin: Site,
                                                                       tmp_path: Path) -> None:
    log = tmp_path / "mission.jsonl"
    _write_log(log, basin, str(tmp_path / "gone.yaml"))
    mission = read_log(log)
    _assert_in_metres(mission_figure(mission, basin).axes[0], basin)  # the caller's site wins
    h, w = basin.geo.shape
    for site_file, why in ((str(tmp_path / "gone.yaml"), "unavailable"),
                           (None, "names no site file")):
        _write_log(log, basin, site_file)
        ax = mission_figure(read_log(log)).axes[0]
        assert ax.get_xlim() == (0.0, w) and ax.get_ylim() == (0.0, h)
        assert "drawn in grid cells" in ax.get_title() and why in ax.get_title()
        assert not _scale_bars(ax)
    other = load_site(FIX / "mission_pond.yaml")  # a different grid than the logged one
    ax = mission_figure(mission, other).axes[0]
    assert "no longer matches the logged grid" in ax.get_title()
