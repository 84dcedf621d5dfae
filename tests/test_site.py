"""Site configs: validation messages, GeoJSON / .plan import, geo round trips, shipped sites."""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from pyproj import Geod
from shapely.geometry import Polygon

from planner.site import (
    Site,
    SiteConfigError,
    SiteGrid,
    default_site_path,
    load_site,
    shipped_sites,
)
from planner.site_show import SITE_HELP, add_site_parser, configure_site_parser, run_site, show_site
from sim.grid import Grid
from sim.team import CLEANER, SCOUT

FIX = Path(__file__).parent / "fixtures_site"
MINIMAL = (FIX / "minimal.yaml").read_text()
GEOD = Geod(ellps="WGS84")
FIELD = Path(__file__).resolve().parents[1] / "field_configs"


def write(tmp_path: Path, text: str, name: str = "site.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def line_no(text: str, needle: str | tuple[str, int]) -> int:
    """1-based number of the line of ``text`` holding ``needle`` (or its n-th occurrence)."""
    needle, nth = (needle, 1) if isinstance(needle, str) else needle
    hits = [i for i, line in enumerate(text.splitlines(), start=1) if needle in line]
    assert len(hits) >= nth, f"{needle!r} not {nth}x in text"
    return hits[nth - 1]


def replace_once(old: str, new: str) -> Callable[[str], str]:
    def mutate(text: str) -> str:
        assert old in text, old
        return text.replace(old, new, 1)

    return mutate


def load_error(path: Path) -> SiteConfigError:
    with pytest.raises(SiteConfigError) as info:
        load_site(path)
    return info.value


@pytest.fixture(scope="module")
def minimal() -> Site:
    return load_site(FIX / "minimal.yaml")


@pytest.fixture(scope="module")
def plymouth() -> Site:
    return load_site(FIELD / "plymouth_sound.yaml")


@pytest.fixture(scope="module")
def marina() -> Site:
    return load_site(FIELD / "antibes_port_vauban.yaml")


# -- a valid file ------------------------------------------------------------------------------
def test_minimal_site_loads_with_scouts_first(minimal: Site) -> None:
    assert minimal.name == "test-basin"
    assert minimal.vehicle_ids == ("scout-a", "scout-b", "cleaner-a", "cleaner-b")
    fleet = minimal.fleet()
    assert fleet.team.tolist() == [SCOUT, SCOUT, CLEANER, CLEANER]
    assert fleet.speed.tolist() == [2, 3, 1, 1]  # paper defaults, scout-b overrides
    # cameras of 40, 35, 10 and 10 m on 10 m cells, less the arrival radius and half a diagonal
    assert fleet.radius.tolist() == pytest.approx([2.942893219, 2.442893219, 0.0, 0.0])
    assert minimal.vehicle("cleaner-a").sysid == 3 and minimal.vehicle("cleaner-a").index == 2
    assert minimal.step_timeout_s == 60.0  # default: twice the step
    assert minimal.key_prefix == "trashfleet/test-basin"
    assert minimal.policy["scout"].name == "greedy"
    assert minimal.policy["cleaner"].path == (FIX / "checkpoints" / "cleaner.pt").resolve()
    assert minimal.warnings == ()


def test_a_team_can_fly_a_shipped_checkpoint_by_name(tmp_path: Path) -> None:
    from planner.site_policy import site_policy
    from policies.dddql import DDDQLPolicy
    from policies.teams import TeamPolicies

    text = MINIMAL.replace("  scout: greedy", "  scout: dddql:scenario_B_greedy-guided", 1)
    text = text.replace("  cleaner: checkpoints/cleaner.pt", "  cleaner: greedy", 1)
    site = load_site(write(tmp_path, text))
    assert str(site.policy["scout"]) == "dddql:scenario_B_greedy-guided"
    assert site.policy["scout"].shipped == "scenario_B_greedy-guided"
    policy = site_policy(site, seed=0)
    assert isinstance(policy, TeamPolicies)
    assert isinstance(policy.by_team[SCOUT], DDDQLPolicy)
    assert policy.by_team[SCOUT].metadata["name"] == "scenario_B_greedy-guided"


def test_a_team_the_site_leaves_unset_flies_the_generalist_and_the_shipped_sites_do(tmp_path: Path) -> None:
    from planner.site import shipped_sites

    text = MINIMAL.replace("  cleaner: checkpoints/cleaner.pt\n", "", 1)
    site = load_site(write(tmp_path, text))
    assert site.policy["scout"].name == "greedy" and site.policy["cleaner"].shipped == "generalist"
    for path in shipped_sites():
        assert {str(ref) for ref in load_site(path).policy.values()} == {"dddql:generalist"}


def test_site_grid_is_the_simulator_grid(minimal: Site) -> None:
    grid = minimal.grid
    assert isinstance(grid, Grid)
    assert grid.name == "test-basin" and grid.shape == minimal.geo.shape
    assert len(grid.deploy_cells) >= len(minimal.vehicles)
    assert grid.mask[tuple(grid.deploy_cells.T)].all()
    assert grid.move_table(2).shape == (grid.n_cells, 8)
    # the hole is land: its centre cell is not water
    assert minimal.geo.latlon_to_cell(50.34865, -4.14460) is not None
    assert not grid.mask[minimal.geo.latlon_to_cell(50.34865, -4.14460)]


def test_a_site_grid_offers_no_move_whose_track_leaves_the_water(marina: Site) -> None:
    """Antibes' pontoons are thinner than its 10 m cells: the mask alone would send boats
    straight across them. Every move the grid offers runs over water; the closed ones do not."""
    import shapely

    grid, geo, w = marina.grid, marina.geo, marina.grid.shape[1]
    water = geo.water_utm

    def tracks(cells: np.ndarray, targets: np.ndarray):
        start = np.stack(geo.cell_to_utm(*np.divmod(cells, w)), axis=-1)
        end = np.stack(geo.cell_to_utm(*np.divmod(targets, w)), axis=-1)
        return shapely.linestrings(np.stack([start, end], axis=1))

    closed = grid.closed_moves
    assert len(closed) > 20 and set(closed[:, 1]) == {1, 2}  # cleaners' and scouts' moves
    for speed in (1, 2):
        table = grid.move_table(speed)
        cells, actions = np.nonzero(table >= 0)
        assert shapely.contains(water, tracks(cells, table[cells, actions])).all()
        shut = closed[closed[:, 1] == speed]
        assert (table[shut[:, 0], shut[:, 2]] == -1).all()
        by_mask = Grid(mask=grid.mask).move_table(speed)[shut[:, 0], shut[:, 2]]
        assert (by_mask >= 0).all() and not shapely.contains(water, tracks(shut[:, 0], by_mask)).any()


def test_slow_vehicle_gets_a_warning(tmp_path: Path) -> None:
    text = MINIMAL.replace("speed_mps: 1.5", "speed_mps: 0.2", 1)
    site = load_site(write(tmp_path, text))
    assert any("scout-a" in w and "m/s" in w for w in site.warnings)


def test_hole_reaching_over_the_edge_is_accepted(tmp_path: Path) -> None:
    pier = "[[-4.14620, 50.34900], [-4.14560, 50.34900], [-4.14560, 50.34910], [-4.14620, 50.34910]]"
    text = MINIMAL.replace("  holes:\n", f"  holes:\n    - {pier}\n", 1)
    site = load_site(write(tmp_path, text))
    assert site.geo.n_holes == 2
    assert not site.fence.contains(50.34905, -4.14580)


# -- broken files --------------------------------------------------------------------------------
SCOUT_B = "  - id: scout-b"
BROKEN = {
    "missing_field": (
        replace_once("cell_size_m: 10.0\n", ""),
        "cell_size_m", "name: test-basin", "required field is missing",
    ),
    "missing_nested_field": (
        replace_once("    sysid: 2\n", ""),
        "fleet[2].sysid", SCOUT_B, "required field is missing",
    ),
    "self_intersecting_polygon": (
        replace_once("    - [-4.14300, 50.34800]\n    - [-4.14300, 50.34940]\n",
                     "    - [-4.14300, 50.34940]\n    - [-4.14300, 50.34800]\n"),
        "area.polygon", "  polygon:", "Self-intersection",
    ),
    "hole_outside_area": (
        replace_once("[[-4.14480, 50.34850], [-4.14440, 50.34850], [-4.14440, 50.34880], "
                     "[-4.14480, 50.34880]]",
                     "[[-4.13480, 50.34850], [-4.13440, 50.34850], [-4.13440, 50.34880], "
                     "[-4.13480, 50.34880]]"),
        "area.holes[0]", "[-4.13480", "outside the water area",
    ),
    "zero_water_cells": (
        replace_once("cell_size_m: 10.0", "cell_size_m: 400.0"),
        "area", "area:", "no cell centre lies on water",
    ),
    "wrong_type_int": (
        replace_once("sysid: 1", 'sysid: "one"'),
        "fleet[1].sysid", 'sysid: "one"', "valid integer",
    ),
    "wrong_type_float": (
        replace_once("speed_mps: 1.5", "speed_mps: fast"),
        "fleet[1].speed_mps", "speed_mps: fast", "valid number",
    ),
    "unknown_policy": (
        replace_once("  scout: greedy", "  scout: greedyy"),
        "policy.scout", "scout: greedyy", "expected a policy name (one of: greedy, greedy_authors_code, lawn_mower",
    ),
    "unknown_shipped_checkpoint": (
        replace_once("  scout: greedy", "  scout: dddql:no-such-run"),
        "policy.scout", "scout: dddql:no-such-run", "a shipped DDDQL checkpoint (one of: ",
    ),
    "wrong_team": (
        replace_once("team: cleaner", "team: boat"),
        "fleet[0].team", "team: boat", "'scout' or 'cleaner'",
    ),
    "bad_mavlink_port": (
        replace_once("udpin:127.0.0.1:14570", "udpin:127.0.0.1:99999"),
        "fleet[0].mavlink", "99999", "MAVLink connection string",
    ),
    "sysid_out_of_range": (
        replace_once("sysid: 3", "sysid: 300"),
        "fleet[0].sysid", "sysid: 300", "less than or equal to 255",
    ),
    "duplicate_vehicle_id": (
        replace_once("id: scout-b", "id: scout-a"),
        "fleet[2].id", ("  - id: scout-a", 2), "already used by fleet[1]",
    ),
    "duplicate_sysid": (
        replace_once("sysid: 4", "sysid: 1"),
        "fleet[3].sysid", ("sysid: 1", 2), "already used by fleet[1]",
    ),
    "unknown_key": (
        replace_once("cell_size_m: 10.0\n", "cell_size_m: 10.0\ncolour: blue\n"),
        "colour", "colour: blue", "unknown field (expected one of: name, description, area",
    ),
    "unknown_nested_key": (
        replace_once("    camera_radius_m: 35.0", "    camera_radius: 35.0"),
        "fleet[2].camera_radius", "camera_radius: 35.0", "unknown field",
    ),
    "latitude_out_of_range": (
        replace_once("    - [-4.14300, 50.34940]", "    - [-4.14300, 95.0]"),
        "area.polygon[2]", "[-4.14300, 95.0]", "longitude first",
    ),
    "two_area_sources": (
        replace_once("area:\n", "area:\n  geojson: area.geojson\n"),
        "area", "area:", "exactly one of polygon, geojson or qgc_plan",
    ),
    "deploy_zone_off_the_water": (
        lambda t: t.replace("    - [-4.1459", "    - [-4.1359").replace("    - [-4.1454", "    - [-4.1354"),
        "deploy.polygon", ("  polygon:", 2), "0 distinct water cell",
    ),
    "deploy_point_on_land": (
        replace_once("deploy:\n  polygon:\n    - [-4.14590, 50.34805]\n    - [-4.14540, 50.34805]"
                     "\n    - [-4.14540, 50.34840]\n    - [-4.14590, 50.34840]\n",
                     "deploy:\n  points:\n    - {lat: 50.34865, lon: -4.14460}\n"),
        "deploy.points[0]", "{lat: 50.34865", "land cell",
    ),
    "timeout_shorter_than_step": (
        replace_once("  step_seconds: 30.0\n", "  step_seconds: 30.0\n  step_timeout_s: 10.0\n"),
        "mission", "mission:", ">= step_seconds",
    ),
    "bad_zenoh_endpoint": (
        replace_once('"tcp/127.0.0.1:7447"', '"tcp/localhost"'),
        "zenoh.connect[0]", "tcp/localhost", "Zenoh endpoint",
    ),
    "wildcard_key_prefix": (
        replace_once("  mode: peer\n", "  mode: peer\n  key_prefix: trashfleet/*\n"),
        "zenoh.key_prefix", "key_prefix:", "wildcards",
    ),
    "duplicate_yaml_key": (
        replace_once("cell_size_m: 10.0\n", "cell_size_m: 10.0\ncell_size_m: 5.0\n"),
        "cell_size_m", "cell_size_m: 5.0", "appears twice",
    ),
    "bad_site_name": (
        replace_once("name: test-basin", "name: test basin!"),
        "name", "name: test basin!", "letters, digits",
    ),
}


@pytest.mark.parametrize("case", list(BROKEN))
def test_broken_file_names_field_line_and_expectation(tmp_path: Path, case: str) -> None:
    mutate, field, needle, fragment = BROKEN[case]
    text = mutate(MINIMAL)
    err = load_error(write(tmp_path, text))
    matches = [p for p in err.problems if p.path == field]
    assert matches, f"no problem at {field}: {err}"
    problem = matches[0]
    assert fragment in problem.message, str(err)
    assert problem.line == line_no(text, needle), str(err)
    assert f"{field} (line {problem.line})" in str(err)  # the printed message names both


def test_all_problems_are_reported_at_once(tmp_path: Path) -> None:
    text = MINIMAL.replace("sysid: 1", 'sysid: "one"', 1)
    text = text.replace("cell_size_m: 10.0\n", "cell_size_m: 10.0\ncolour: blue\n", 1)
    text = text.replace("team: cleaner", "team: boat", 1)
    err = load_error(write(tmp_path, text))
    assert {p.path for p in err.problems} == {"fleet[1].sysid", "colour", "fleet[0].team"}
    assert "3 problems" in str(err)


def test_geometry_is_checked_even_when_the_fleet_is_wrong(tmp_path: Path) -> None:
    text = MINIMAL.replace("id: scout-b", "id: scout-a", 1).replace("cell_size_m: 10.0",
                                                                     "cell_size_m: 400.0", 1)
    err = load_error(write(tmp_path, text))
    assert [p.path for p in err.problems] == ["area", "fleet[2].id"]  # sorted by line


def test_yaml_syntax_error_gives_a_line(tmp_path: Path) -> None:
    text = MINIMAL.replace("name: test-basin", "name: [test-basin", 1)
    err = load_error(write(tmp_path, text))
    assert err.problems[0].line is not None and "not valid YAML" in str(err)


def test_missing_geojson_file_is_named(tmp_path: Path) -> None:
    text = MINIMAL.replace("  polygon:\n    - [-4.14600", "  geojson: nope.geojson\n"
                           "  old_polygon:\n    - [-4.14600", 1)
    err = load_error(write(tmp_path, text))
    paths = {p.path for p in err.problems}
    assert "area.old_polygon" in paths  # schema errors come first, geometry is not tried
    text = MINIMAL.replace("  polygon:\n    - [-4.14600, 50.34800]\n    - [-4.14300, 50.34800]\n"
                           "    - [-4.14300, 50.34940]\n    - [-4.14600, 50.34940]\n",
                           "  geojson: nope.geojson\n", 1)
    err = load_error(write(tmp_path, text))
    assert [p.path for p in err.problems] == ["area.geojson"]
    assert "nope.geojson does not exist" in str(err)
    assert err.problems[0].line == line_no(text, "geojson: nope")


def test_not_a_mapping(tmp_path: Path) -> None:
    err = load_error(write(tmp_path, "- just\n- a list\n"))
    assert "expected a mapping" in str(err)


# -- GeoJSON ----------------------------------------------------------------------------------------
def test_geojson_area_with_interior_hole_matches_inline(minimal: Site) -> None:
    site = load_site(FIX / "geojson_site.yaml")
    assert site.geo.shape == minimal.geo.shape
    np.testing.assert_array_equal(site.geo.mask, minimal.geo.mask)
    assert site.geo.n_holes == 1


def _geojson_site(tmp_path: Path, obj: object) -> Path:
    (tmp_path / "a.geojson").write_text(json.dumps(obj))
    text = MINIMAL.replace("  polygon:\n    - [-4.14600, 50.34800]\n    - [-4.14300, 50.34800]\n"
                           "    - [-4.14300, 50.34940]\n    - [-4.14600, 50.34940]\n",
                           "  geojson: a.geojson\n", 1)
    return write(tmp_path, text)


RING = [[-4.146, 50.348], [-4.143, 50.348], [-4.143, 50.3494], [-4.146, 50.3494], [-4.146, 50.348]]


@pytest.mark.parametrize("wrap", ["geometry", "feature", "multipolygon"])
def test_geojson_forms_accepted(tmp_path: Path, wrap: str) -> None:
    geometry = {"type": "Polygon", "coordinates": [RING]}
    obj = {
        "geometry": geometry,
        "feature": {"type": "Feature", "properties": {}, "geometry": geometry},
        "multipolygon": {"type": "MultiPolygon", "coordinates": [[RING]]},
    }[wrap]
    site = load_site(_geojson_site(tmp_path, obj))
    assert site.geo.mask.sum() > 300


def test_geojson_errors_name_the_feature(tmp_path: Path) -> None:
    bowtie = [RING[0], RING[2], RING[1], RING[3], RING[0]]
    obj = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "geometry": {"type": "Point", "coordinates": [-4.145, 50.348]}},
        {"type": "Feature", "geometry": {"type": "Polygon", "coordinates": [bowtie]}},
    ]}
    err = load_error(_geojson_site(tmp_path, obj))
    text = str(err)
    assert "area.geojson" in text and "feature 0 is Point" in text
    assert "feature 1" in text and "Self-intersection" in text


# -- QGroundControl .plan -----------------------------------------------------------------------------
def test_plan_geofence_inclusion_is_area_exclusions_are_holes(minimal: Site) -> None:
    site = load_site(FIX / "plan_site.yaml")
    assert site.geo.shape == minimal.geo.shape
    assert site.geo.n_holes == 2  # exclusion polygon + exclusion circle
    # same water as the inline site, minus the circle
    assert not (site.geo.mask & ~minimal.geo.mask).any()
    centre = site.geo.latlon_to_cell(50.34900, -4.14360)  # circle centre, [lat, lon] in the file
    assert minimal.geo.mask[centre] and not site.geo.mask[centre]
    assert not site.fence.contains(50.34900, -4.14360)
    assert site.fence.contains(50.34820, -4.14500)


def _plan_site(tmp_path: Path, fence: dict) -> Path:
    (tmp_path / "f.plan").write_text(json.dumps({"fileType": "Plan", "geoFence": fence,
                                                 "mission": {"items": []}, "version": 1}))
    text = (FIX / "plan_site.yaml").read_text().replace("fence.plan", "f.plan")
    return write(tmp_path, text)


def test_plan_legacy_version_1_polygon(tmp_path: Path, minimal: Site) -> None:
    latlon = [[lat, lon] for lon, lat in RING[:-1]]
    site = load_site(_plan_site(tmp_path, {"polygon": latlon, "version": 1}))
    assert site.geo.mask.sum() > minimal.geo.mask.sum()  # no holes this time


def test_plan_without_inclusion_fence_is_an_error(tmp_path: Path) -> None:
    latlon = [[lat, lon] for lon, lat in RING[:-1]]
    fence = {"polygons": [{"inclusion": False, "polygon": latlon, "version": 1}], "version": 2}
    err = load_error(_plan_site(tmp_path, fence))
    assert err.problems[0].path == "area.qgc_plan" and "no inclusion" in str(err)


def test_plan_that_is_not_a_plan(tmp_path: Path) -> None:
    (tmp_path / "f.plan").write_text(json.dumps({"fileType": "Mission"}))
    text = (FIX / "plan_site.yaml").read_text().replace("fence.plan", "f.plan")
    err = load_error(write(tmp_path, text))
    assert "fileType 'Plan'" in str(err)


# -- geo round trips ------------------------------------------------------------------------------------
@pytest.mark.parametrize("which", ["minimal", "plymouth", "marina"])
def test_every_cell_round_trips_exactly(which: str, request: pytest.FixtureRequest) -> None:
    geo = request.getfixturevalue(which).geo
    rows, cols = np.indices(geo.shape)
    lat, lon = geo.cell_to_latlon(rows.ravel(), cols.ravel())
    back_r, back_c = geo.latlon_to_cell(lat, lon)
    np.testing.assert_array_equal(back_r, rows.ravel())
    np.testing.assert_array_equal(back_c, cols.ravel())
    # the fence agrees with the mask at every cell centre
    np.testing.assert_array_equal(geo.fence.contains(lat, lon), geo.mask.ravel())


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(u=st.floats(0.0, 1.0), v=st.floats(0.0, 1.0))
def test_latlon_to_cell_to_latlon_within_half_a_diagonal(u: float, v: float, marina: Site) -> None:
    geo = marina.geo
    minx, miny, maxx, maxy = geo.area_lonlat.bounds
    lat, lon = miny + v * (maxy - miny), minx + u * (maxx - minx)
    cell = geo.latlon_to_cell(lat, lon)
    assume(cell is not None)
    c_lat, c_lon = geo.cell_to_latlon(*cell)
    _, _, dist = GEOD.inv(lon, lat, c_lon, c_lat)
    # UTM metres differ from ground metres by the scale factor (< 0.1 % here)
    assert dist <= geo.cell_size_m * math.sqrt(2) / 2 * 1.001


@settings(max_examples=40, deadline=None)
@given(
    lon=st.floats(-179.0, 179.0),
    lat=st.floats(-79.0, 79.0),
    size_m=st.floats(60.0, 600.0),
    cell_m=st.floats(3.0, 25.0),
    u=st.floats(0.0, 1.0),
    v=st.floats(0.0, 1.0),
)
def test_round_trips_anywhere_on_earth(lon: float, lat: float, size_m: float, cell_m: float,
                                       u: float, v: float) -> None:
    dlat = size_m / 111_000.0
    dlon = size_m / (111_000.0 * math.cos(math.radians(lat)))
    area = Polygon([(lon, lat), (lon + dlon, lat), (lon + dlon, lat + dlat), (lon, lat + dlat)])
    geo = SiteGrid(area, [], cell_m)
    assert (geo.epsg // 100, geo.epsg % 100) == (326 if lat + dlat / 2 >= 0 else 327,
                                                 int((lon + dlon / 2 + 180) // 6) + 1)
    rows, cols = np.indices(geo.shape)
    back_r, back_c = geo.latlon_to_cell(*geo.cell_to_latlon(rows.ravel(), cols.ravel()))
    assert (back_r == rows.ravel()).all() and (back_c == cols.ravel()).all()
    p_lat, p_lon = lat + v * dlat, lon + u * dlon
    cell = geo.latlon_to_cell(p_lat, p_lon)
    assert cell is not None  # every point of the area lies on the grid
    c_lat, c_lon = geo.cell_to_latlon(*cell)
    _, _, dist = GEOD.inv(p_lon, p_lat, c_lon, c_lat)
    assert dist <= cell_m * math.sqrt(2) / 2 * 1.002  # UTM scale error < 0.2 % inside a zone


def test_scalar_and_array_forms(minimal: Site) -> None:
    geo = minimal.geo
    lat, lon = geo.cell_to_latlon(3, 4)
    assert isinstance(lat, float) and isinstance(lon, float)
    assert geo.latlon_to_cell(lat, lon) == (3, 4)
    assert geo.latlon_to_cell(51.0, -4.0) is None
    rows, cols = geo.latlon_to_cell(np.array([lat, 51.0]), np.array([lon, -4.0]))
    assert rows.tolist() == [3, -1] and cols.tolist() == [4, -1]
    assert isinstance(minimal.fence.contains(lat, lon), bool)


def test_nearest_water_cell_snaps_to_water(minimal: Site) -> None:
    geo = minimal.geo
    land = np.argwhere(~geo.mask)[0]
    snapped = geo.nearest_water_cell(*geo.cell_to_latlon(*land))
    assert geo.mask[snapped]
    assert abs(snapped[0] - land[0]) + abs(snapped[1] - land[1]) <= 2
    water = tuple(int(i) for i in np.argwhere(geo.mask)[5])
    assert geo.nearest_water_cell(*geo.cell_to_latlon(*water)) == water


def test_fence_margin_and_rings(minimal: Site) -> None:
    fence = minimal.fence
    lat, lon = minimal.geo.cell_to_latlon(*minimal.deploy_cells[0])
    assert fence.contains(lat, lon) and fence.contains(lat, lon, margin_m=2.0)
    assert not fence.contains(lat, lon, margin_m=100.0)
    assert fence.inclusion_rings == [[(50.348, -4.146), (50.348, -4.143), (50.3494, -4.143),
                                      (50.3494, -4.146)]]
    assert len(fence.exclusion_rings) == 1


# -- shipped sites --------------------------------------------------------------------------------------
@pytest.mark.parametrize("which, zone", [("plymouth", "30N"), ("marina", "32N")])
def test_shipped_sites_have_plausible_grids(which: str, zone: str,
                                            request: pytest.FixtureRequest) -> None:
    site = request.getfixturevalue(which)
    h, w = site.geo.shape
    assert 30 <= h <= 120 and 30 <= w <= 120, (h, w)
    assert 0.5 <= site.geo.water_share <= 1.0
    assert site.geo.utm_zone == zone
    fleet = site.fleet()
    assert (fleet.is_scout.sum(), fleet.is_cleaner.sum()) == (2, 2)
    assert len(site.deploy_cells) >= fleet.n
    assert site.warnings == ()
    assert site.zenoh.listen == ["tcp/127.0.0.1:7447"] and site.zenoh.mode == "peer"
    assert all(v.mavlink.startswith("udpin:127.0.0.1:145") for v in site.vehicles)
    assert site.grid.move_table(2).shape[0] == h * w


def _narrow_runs(mask: np.ndarray, max_width: int) -> int:
    """Horizontal runs of water of width <= max_width with land on both sides."""
    count = 0
    for row in mask:
        padded = np.concatenate([[False], row, [False]]).astype(np.int8)
        starts = np.flatnonzero(np.diff(padded) == 1)
        ends = np.flatnonzero(np.diff(padded) == -1)
        inner = (starts > 0) & (ends < len(row))  # bounded by land, not by the grid edge
        count += int(((ends - starts <= max_width) & inner).sum())
    return count


def test_marina_has_narrow_lanes_and_the_basin_has_none(marina: Site, plymouth: Site) -> None:
    assert _narrow_runs(marina.geo.mask, max_width=5) >= 40  # lanes between pontoons
    assert marina.geo.n_holes == 16
    assert _narrow_runs(plymouth.geo.mask, max_width=5) == 0  # open, convex


def test_default_site_is_shipped_and_loads() -> None:
    path = default_site_path()
    assert path.is_file() and path in shipped_sites()
    assert {p.name for p in shipped_sites()} >= {"plymouth_sound.yaml", "antibes_port_vauban.yaml"}
    assert load_site(path).name == "plymouth-sound"


# -- site show ------------------------------------------------------------------------------------------
def test_show_site_writes_png_and_summary(tmp_path: Path) -> None:
    png = tmp_path / "out" / "site.png"
    text = show_site(FIX / "plan_site.yaml", png)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for part in ("test-basin", "16 x 22 cells", "UTM zone 30N", "Water", "scout-a", "2 hole(s)"):
        assert part in text, text


def test_site_show_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    parser = argparse.ArgumentParser(prog="trashfleet")
    add_site_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["site", "show", str(FIX / "minimal.yaml")])
    assert args.func(args) == 0
    assert "test-basin" in capsys.readouterr().out
    bad = write(tmp_path, MINIMAL.replace("sysid: 3", "sysid: 0", 1))
    args = parser.parse_args(["site", "show", str(bad), "--png", str(tmp_path / "x.png")])
    assert args.func(args) == 2
    assert "fleet[0].sysid" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


def test_a_site_grid_exports_as_a_training_map(tmp_path: Path, minimal: Site) -> None:
    from planner import cli
    from sim.grid import load_grid

    out = tmp_path / "maps" / "basin.csv"
    assert cli.main(["site", "export", str(FIX / "minimal.yaml"), "--out", str(out)]) == 0
    grid = load_grid(out)
    np.testing.assert_array_equal(grid.mask, minimal.geo.mask)
    np.testing.assert_array_equal(grid.deploy_cells, minimal.deploy_cells)
    assert grid.name == "test-basin" and out.with_suffix(".yaml").is_file()
    # a harbour with pontoons keeps its closed moves through the file
    assert cli.main(["site", "export", str(FIELD / "antibes_port_vauban.yaml"), "--out", str(out)]) == 0
    marina = load_site(FIELD / "antibes_port_vauban.yaml").grid
    np.testing.assert_array_equal(load_grid(out).closed_moves, marina.closed_moves)
    np.testing.assert_array_equal(load_grid(out).move_table(2), marina.move_table(2))


def test_site_command_fits_the_cli_dispatch_table() -> None:
    # planner.cli registers commands as (name, help, configure(parser), run(args))
    parser = argparse.ArgumentParser(prog="trashfleet")
    configure_site_parser(parser.add_subparsers(dest="command").add_parser("site", help=SITE_HELP))
    args = parser.parse_args(["site", "show", str(FIX / "minimal.yaml")])
    assert run_site(args) == 0
    with pytest.raises(SystemExit):
        parser.parse_args(["site"])  # a sub-command is required


def test_the_fence_is_the_one_on_water_test(minimal: Site) -> None:
    lat, lon = minimal.geo.cell_to_latlon(*minimal.deploy_cells[0])
    assert minimal.fence.contains(lat, lon) is True
    assert minimal.fence.contains(51.0, -4.0) is False


@pytest.mark.parametrize(("text", "kind"), [
    ("greedy", "name"), ("dddql:scenario_B_greedy-guided", "shipped"),
    ("runs/x/fleet.pt", "path"), ("fleet.ckpt", "path"), ("sub\\fleet", "path")])
def test_one_parser_reads_every_policy_reference(text: str, kind: str) -> None:
    from policies.registry import parse_policy_ref

    ref = parse_policy_ref(text)
    assert getattr(ref, kind) is not None
    assert ref.learned == (kind != "name")
    assert str(ref) == text


@pytest.mark.parametrize(("text", "says"), [
    ("", "policy name"), ("no such", "letters, digits"), ("telepathy", "one of: "),
    ("dddql:nope", "shipped DDDQL checkpoint")])
def test_a_bad_policy_reference_says_what_was_expected(text: str, says: str) -> None:
    from policies.registry import parse_policy_ref

    with pytest.raises(ValueError, match=says):
        parse_policy_ref(text)
