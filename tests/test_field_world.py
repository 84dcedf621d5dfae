"""The field trash world on the shipped default site: docs/world.md trash, time scaling, cameras."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import distance_transform_edt

from planner.site import default_site_path, load_site
from sim import WorldConfig, episode_rng
from sim.field_world import CameraModel, FieldWorld
from sim.trash import TrashField


@pytest.fixture(scope="module")
def site():
    return load_site(default_site_path())


def world(site, seed: int = 3, **camera) -> FieldWorld:
    w = FieldWorld.for_site(site, camera=CameraModel(**camera) if camera else None)
    w.reset(seed)
    return w


def on_water(w: FieldWorld, rc: np.ndarray) -> bool:
    cells = np.rint(rc).astype(int)
    return bool(w.grid.mask[cells[:, 0], cells[:, 1]].all())


def test_reset_gives_k_items_on_water_and_matches_grid_sim(site):
    w = world(site, seed=3)
    ref = TrashField(site.grid, WorldConfig(episode_length=site.mission_steps), n_envs=1)
    ref.reset(np.array([0]), [episode_rng(3)])
    assert w.total == w.remaining == ref.total[0] and w.collected == 0
    assert on_water(w, w.item_cells())
    np.testing.assert_array_equal(w.item_cells(), ref.pos[0, : w.total])
    assert w.counts().shape == site.grid.shape and w.counts().sum() == w.total
    lo, hi = np.array([0.01, -0.10]), np.array([0.10, 0.10])
    assert np.all((w.wind >= lo) & (w.wind <= hi))


def test_one_step_of_time_is_one_spec_step(site):
    w = world(site, seed=5)
    ref = TrashField(site.grid, WorldConfig(episode_length=site.mission_steps), n_envs=1)
    ref.reset(np.array([0]), [episode_rng(5)])
    before = w.item_cells()
    w.advance(site.step_seconds)
    ref.drift(np.array([0]))
    np.testing.assert_array_equal(w.item_cells(), ref.pos[0, : w.total])
    # statistics of the free (not pushed back) items: |d - wind| <= f, mean d ~ wind
    dev = w.item_cells() - before - w.wind
    free = np.abs(dev).max(axis=1) <= 0.08 + 1e-9
    assert free.mean() > 0.8
    np.testing.assert_allclose(dev[free].mean(axis=0), 0.0, atol=0.04)
    assert w.time_s == site.step_seconds and w.steps_elapsed == 1.0


def test_chopping_time_does_not_change_open_water_drift(site):
    whole, chopped = world(site, seed=7), world(site, seed=7)
    whole.advance(3 * site.step_seconds)
    for dt in (7.0, 30.0, 11.5, 41.5):  # 90 s with boundaries crossed mid-call
        chopped.advance(dt)
    # a push-back mid-step may differ; items two cells or more from land never had one
    inland = distance_transform_edt(site.grid.mask) >= 2.5
    cells = np.rint(whole.item_cells()).astype(int)
    free = inland[cells[:, 0], cells[:, 1]]
    assert free.mean() > 0.5
    np.testing.assert_allclose(chopped.item_cells()[free], whole.item_cells()[free], atol=1e-9)
    assert chopped.time_s == pytest.approx(90.0)


def test_items_never_on_land_under_strong_wind(site):
    config = WorldConfig(episode_length=20, wind_row=(0.8, 1.0), wind_col=(0.5, 0.8))
    w = FieldWorld(site.grid, site.geo, site.step_seconds, config)
    w.reset(11)
    for dt in np.random.default_rng(0).uniform(0.0, 2.5, 120) * site.step_seconds:
        w.advance(float(dt))  # runs past the 20 drawn steps: later ones drawn on demand
        assert on_water(w, w.item_cells())
    assert w.steps_elapsed > 100 and w.remaining == w.total


def test_fractional_latlon_round_trip(site):
    w = world(site)
    rc = np.array([[0.0, 0.0], [10.3, 20.7], [61.9, 46.2]])
    lat, lon = w.cell_to_latlon(rc[:, 0], rc[:, 1])
    np.testing.assert_allclose(w.latlon_to_cell(lat, lon), rc, atol=1e-6)
    assert site.geo.latlon_to_cell(float(lat[1]), float(lon[1])) == (10, 21)


def test_detections_within_radius_and_near_truth(site):
    w = world(site, seed=3)
    src = w.source
    lat, lon = site.geo.cell_to_latlon(int(src[0]), int(src[1]))
    dets = w.detect(lat, lon, 40.0, np.random.default_rng(1))
    rc = w.item_cells()
    dist = np.hypot(*(rc - src).T) * site.cell_size_m
    assert len(dets) == int((dist <= 40.0).sum()) > 0
    det_rc = w.latlon_to_cell([d.lat for d in dets], [d.lon for d in dets])
    truth = rc[dist <= 40.0]
    err_m = np.hypot(*(det_rc - truth).T) * site.cell_size_m  # same order: item index
    assert err_m.max() < 3.0 and 0.1 < err_m.mean() < 1.5  # 0.5 m noise per axis
    conf = np.array([d.confidence for d in dets])
    assert np.all((conf >= 0.8 - 1e-9) & (conf <= 0.95))
    # exact camera, and one that misses everything
    exact = world(site, seed=3, position_noise_m=0.0).detect(lat, lon, 40.0, np.random.default_rng(1))
    np.testing.assert_allclose(w.latlon_to_cell([d.lat for d in exact], [d.lon for d in exact]),
                               truth, atol=1e-6)
    blind = world(site, seed=3, false_negative_rate=1.0)
    assert blind.detect(lat, lon, 40.0, np.random.default_rng(1)) == []


def disc_corner_items(centre: np.ndarray, radius: float) -> np.ndarray:
    """(K, 2) items at the four far corners (just inside) of every cell of a disc."""
    r = int(np.floor(radius))
    offsets = [(dr, dc) for dr in range(-r, r + 1) for dc in range(-r, r + 1)
               if dr * dr + dc * dc <= radius * radius]
    corners = np.array([(a, b) for a in (-0.499, 0.499) for b in (-0.499, 0.499)])
    return np.array([centre + off + c for off in offsets for c in corners])


@pytest.mark.parametrize("team", ["scout", "cleaner"])
def test_a_camera_sees_every_item_of_the_cells_it_is_fused_over(site, team):
    from planner.site_grid import ARRIVAL_CELLS

    vehicle = next(v for v in site.vehicles if v.team == team)
    w = world(site, seed=3, position_noise_m=0.0)
    node = np.array([31.0, 23.0])  # open water, a disc's width from every shore
    snapshot = w.snapshot()
    for angle in np.linspace(0, 2 * np.pi, 8, endpoint=False):  # the boat anywhere it "arrived"
        boat = node + ARRIVAL_CELLS * np.array([np.cos(angle), np.sin(angle)])
        lat, lon = w.cell_to_latlon(boat[0], boat[1])
        for radius, all_seen in ((vehicle.radius_cells, True),  # the disc the planner fuses
                                 (vehicle.camera_radius_m / site.cell_size_m, False)):  # reach
            items = disc_corner_items(node, radius)
            w.restore({**snapshot, "pos": items, "alive": np.ones(len(items), bool),
                       "fluct": np.zeros((snapshot["fluct"].shape[0], len(items), 2))})
            seen = len(w.detect(lat, lon, vehicle.camera_radius_m, np.random.default_rng(0)))
            assert (seen == len(items)) is all_seen, (team, angle, radius, seen, len(items))


def test_cleaner_collects_items_under_it(site):
    w = world(site, seed=3)
    target = w.item_cells()[0]
    lat, lon = w.cell_to_latlon(target[0], target[1])
    got = w.collect(lat, lon)
    assert got >= 1 and w.collected == got and w.remaining == w.total - got
    assert w.counts().sum() == w.remaining
    assert w.collect(lat, lon) == 0  # nothing left there
    assert w.detect(lat, lon, 1.0, np.random.default_rng(0)) == []
    far = w.collect(lat, lon, radius_m=1e5)  # a huge net takes the rest
    assert far == w.total - got and w.remaining == 0 and w.counts().sum() == 0


def test_a_cleaner_collects_its_whole_cell_and_nothing_beyond(site):
    """Corners and edges of the cleaner's cell (where the shore leaves pushed-back items) are
    collected from the node's centre; the neighbouring cell's items are not."""
    w = world(site, seed=3)
    snapshot = w.snapshot()
    node = np.array([31.0, 23.0])
    mine = node + np.array([[0.49, 0.49], [-0.49, 0.49], [0.49, -0.49], [-0.49, -0.49], [0.0, 0.49]])
    beyond = node + np.array([[0.51, 0.0], [0.0, -0.51], [1.0, 1.0]])
    items = np.concatenate([mine, beyond])
    w.restore({**snapshot, "pos": items, "alive": np.ones(len(items), bool),
               "fluct": np.zeros((snapshot["fluct"].shape[0], len(items), 2))})
    lat, lon = w.cell_to_latlon(node[0] + 0.2, node[1] - 0.2)  # the boat a little off its node
    assert w.collect(lat, lon) == len(mine)
    np.testing.assert_allclose(w.item_cells(), beyond)


def test_determinism_by_seed(site):
    runs = []
    for seed in (21, 21, 22):
        w = world(site, seed=seed)
        for _ in range(5):
            w.advance(17.0)
        runs.append(w.item_cells())
    np.testing.assert_array_equal(runs[0], runs[1])
    assert runs[0].shape != runs[2].shape or not np.array_equal(runs[0], runs[2])


def test_bad_arguments(site):
    w = world(site)
    with pytest.raises(ValueError):
        w.advance(-1.0)
    with pytest.raises(ValueError):
        CameraModel(false_negative_rate=1.5)
    with pytest.raises(ValueError):
        FieldWorld(site.grid, site.geo, 0.0)


def test_an_int_seed_is_the_trash_field_s_draw_not_the_grid_episode_s(site):
    """The limit of the docstring's promise (the promise: the test above): the grid episode
    of the same seed draws its start cells first, so it holds other trash."""
    from sim import CleanupEnv

    w = world(site, seed=3)
    env = CleanupEnv(site.grid, WorldConfig(episode_length=site.mission_steps), 1, with_rewards=False)
    env.reset([3])
    assert env.trash.total[0] != w.total or not np.array_equal(env.trash.pos[0, : w.total], w.item_cells())
