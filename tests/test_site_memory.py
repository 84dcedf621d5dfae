"""The site memory estimate and the loader's limit: too-big sites fail fast, with the cause."""

from __future__ import annotations

import argparse
import math
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from planner.site import SiteConfigError, estimate_site_memory, load_site, shipped_sites
from planner.site_memory import (
    DEFAULT_MEMORY_LIMIT,
    MEMORY_LIMIT_ENV,
    memory_limit,
    parse_bytes,
)
from planner.site_show import run_site
from sim.grid import Grid, disc_size

FIX = Path(__file__).parent / "fixtures_site"
LAT0, LON0 = 50.348, -4.146  # open water in Plymouth Sound, as minimal.yaml
MAX_TRACED = 200 * 2**20  # a refused site must not allocate anything big


def square_site(side_m: float, cell_m: float, scout_radius_m: float,
                policy: str = "greedy", cleaner_radius_m: float = 10.0) -> str:
    """A square of open water with one pier, two scouts and two cleaners (minimal.yaml's style)."""
    dlat = side_m / 111_320.0
    dlon = side_m / (111_320.0 * math.cos(math.radians(LAT0)))

    def at(u: float, v: float) -> str:
        return f"[{LON0 + u * dlon:.7f}, {LAT0 + v * dlat:.7f}]"

    d = min(0.1, 60.0 / side_m)  # a deployment zone of a few cells at any size
    return f"""# generated: {side_m} m square, {cell_m} m cells
name: big-basin
area:
  polygon:
    - {at(0, 0)}
    - {at(1, 0)}
    - {at(1, 1)}
    - {at(0, 1)}
  holes:
    - [{at(0.4, 0.3)}, {at(0.45, 0.3)}, {at(0.45, 0.6)}, {at(0.4, 0.6)}]
cell_size_m: {cell_m}
deploy:
  polygon:
    - {at(0.01, 0.01)}
    - {at(d, 0.01)}
    - {at(d, d)}
    - {at(0.01, d)}
fleet:
  - id: scout-a
    team: scout
    mavlink: "udpin:127.0.0.1:14550"
    sysid: 1
    speed_mps: 3.0
    camera_radius_m: {scout_radius_m}
  - id: scout-b
    team: scout
    mavlink: "udpin:127.0.0.1:14560"
    sysid: 2
    speed_mps: 3.0
    camera_radius_m: {scout_radius_m}
  - id: cleaner-a
    team: cleaner
    mavlink: "udpin:127.0.0.1:14570"
    sysid: 3
    speed_mps: 2.0
    camera_radius_m: {cleaner_radius_m}
  - id: cleaner-b
    team: cleaner
    mavlink: "udpin:127.0.0.1:14580"
    sysid: 4
    speed_mps: 2.0
    camera_radius_m: {cleaner_radius_m}
mission:
  steps: 50
  step_seconds: 60.0
policy:
  scout: {policy}
  cleaner: {policy}
"""


def write(tmp_path: Path, text: str, name: str = "site.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def refused(path: Path, **kwargs) -> tuple[SiteConfigError, int]:
    """The loader's error for a site, and the peak memory traced while it was found."""
    tracemalloc.start()
    try:
        with pytest.raises(SiteConfigError) as info:
            load_site(path, **kwargs)
        return info.value, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@pytest.fixture(autouse=True)
def _default_limit(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(MEMORY_LIMIT_ENV, raising=False)


# -- the two sites that used to crash ---------------------------------------------------------
def test_wide_camera_on_metre_cells_is_refused_fast(tmp_path: Path) -> None:
    """250 m x 250 m at 1 m with a 40 m camera: the vision discs alone are tens of GiB."""
    text = square_site(250, 1.0, 40.0)
    error, traced = refused(write(tmp_path, text))
    assert traced < MAX_TRACED
    (problem,) = error.problems
    assert problem.path == "fleet[0].camera_radius_m"  # the first scout, line of its camera
    assert problem.line == text.splitlines().index("    camera_radius_m: 40.0") + 1
    message = problem.message
    assert "vision discs" in message and "GiB" in message and "over the 2.0 GiB limit" in message
    assert "4,749-cell disc" in message  # what the table is made of (radius 40 - 1.06 cells)
    assert "camera_radius_m <= " in message and "cell_size_m >= " in message
    assert "(now 1)" in message and "a smaller area" in message


def test_all_pairs_water_paths_on_a_square_kilometre_are_refused_fast(tmp_path: Path) -> None:
    """~1 km^2 at 1 m cells with a network that reads sailing distances (explore hints)."""
    import policies.dddql.checkpoint  # noqa: F401  (torch, which the schema check loads, first)

    text = square_site(980, 1.0, 10.0, policy="dddql:scenario_B_greedy-guided")
    error, traced = refused(write(tmp_path, text))
    assert traced < MAX_TRACED
    (problem,) = error.problems
    assert problem.path == "cell_size_m"
    assert problem.line == text.splitlines().index("cell_size_m: 1.0") + 1
    assert "water path table" in problem.message and "water cells" in problem.message
    assert "use cell_size_m >= " in problem.message and "(now 1)" in problem.message


def test_the_same_square_kilometre_at_ten_metres_fits(tmp_path: Path) -> None:
    path = write(tmp_path, square_site(980, 10.0, 10.0))
    estimate = estimate_site_memory(load_site(path).config, tmp_path)
    assert estimate.peak_bytes < DEFAULT_MEMORY_LIMIT / 10


def test_site_show_refuses_with_the_one_line_error(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    path = write(tmp_path, square_site(250, 1.0, 40.0))
    args = argparse.Namespace(site_command="show", path=path, png=None)
    assert run_site(args) == 2
    err = capsys.readouterr().err
    assert "1 problem" in err and "vision discs" in err and "camera_radius_m <= " in err


# -- what still loads --------------------------------------------------------------------------
@pytest.mark.parametrize("path", [*shipped_sites(), *sorted(FIX.glob("*.yaml"))],
                         ids=lambda p: p.name)
def test_shipped_sites_and_fixtures_still_load(path: Path) -> None:
    site = load_site(path)
    estimate = estimate_site_memory(site.config, path.parent)
    assert estimate.shape == site.geo.shape
    assert 0.9 * estimate.n_water <= site.geo.mask.sum() <= 1.1 * estimate.n_water + 5
    assert estimate.peak_bytes < 100 * 2**20


def test_limit_from_argument_and_environment(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = FIX / "minimal.yaml"
    error, _ = refused(path, memory_limit_bytes=100_000)
    assert "over the 97.7 KiB limit" in str(error)
    monkeypatch.setenv(MEMORY_LIMIT_ENV, "100kB")
    assert "limit" in str(refused(path)[0])
    assert load_site(path, memory_limit_bytes="1GiB").name == "test-basin"  # argument wins
    monkeypatch.setenv(MEMORY_LIMIT_ENV, "off")
    assert load_site(path).name == "test-basin"
    monkeypatch.setenv(MEMORY_LIMIT_ENV, "lots")
    assert MEMORY_LIMIT_ENV in str(refused(path)[0])


def test_parse_bytes() -> None:
    assert parse_bytes("2GiB") == 2 * 2**30 and parse_bytes("512 MB") == 512 * 10**6
    assert parse_bytes("3e9") == 3 * 10**9 and parse_bytes("0") == 0 and parse_bytes("off") == 0
    assert memory_limit(None) == DEFAULT_MEMORY_LIMIT and memory_limit(123) == 123
    with pytest.raises(ValueError, match="expected a size"):
        parse_bytes("2 parsecs")


# -- the formulas against the real tables ------------------------------------------------------
@pytest.mark.parametrize("radius", [0.0, 0.5, 1.0, math.sqrt(2), 2.5, 3.0, 4.0, 5.000000001,
                                    6.999999999, 12.3, 40.0])
def test_disc_size_counts_the_disc_offsets(radius: float) -> None:
    assert disc_size(radius) == len(Grid.disc_offsets(None, radius))  # type: ignore[arg-type]


def test_estimate_is_close_to_the_real_tables_of_a_medium_site(tmp_path: Path) -> None:
    """Build every table a simulated mission builds and compare their nbytes with the parts."""
    from planner.core import PlannerCore
    from policies.greedy import GreedyPolicy

    site = load_site(write(tmp_path, square_site(300, 5.0, 20.0)))
    estimate = estimate_site_memory(site.config, tmp_path)
    core = PlannerCore(site, GreedyPolicy(seed=0))
    grid, belief = core.grid, core.belief
    real = {
        "move tables": sum(t.nbytes for t in grid.__dict__["_move_cache"].values())
        + core.moves._stacked.nbytes,
        "vision discs": sum(t.nbytes for t in grid.__dict__["_disc_cache"].values())
        + belief._disc_table.nbytes,
        "belief": belief._models.nbytes + belief.coverage.nbytes + belief._water.nbytes,
        "water path table": grid.water_paths[0].nbytes,
        "simulated world": grid.distance_to_water.nbytes + grid.cell_coords.nbytes
        + sum(a.nbytes for a in grid.shore_lookup) + grid.shore_candidates.nbytes
        + grid.shore_candidate_coords.nbytes + grid.shore_candidate_count.nbytes,
    }
    paths = estimate_site_memory(  # the same site with a policy that reads sailing distances
        site.config.model_copy(update={"policy": site.config.policy.model_copy(
            update={"scout": "dddql:scenario_B_greedy-guided"})}), tmp_path)
    parts = {**estimate.parts, "water path table": paths.parts["water path table"]}
    for name, nbytes in real.items():
        assert 0.5 <= parts[name] / nbytes <= 2.0, (name, parts[name], nbytes)
    total = sum(real.values())
    assert 0.5 <= sum(parts[k] for k in real) / total <= 2.0
    assert np.isclose(estimate.n_water, grid.mask.sum(), rtol=0.05)
