"""The harbour generator (sim/harbour.py): seeded, varied, every water cell reachable by the
simulator's own moves, launch cells on a shore, and usable by the env as it is."""

from __future__ import annotations

import time

import numpy as np
import pytest
from pydantic import ValidationError
from scipy.ndimage import label
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import breadth_first_order

from sim import CleanupEnv, Grid, WorldConfig
from sim.harbour import (
    HELDOUT_SEEDS,
    HELDOUT_SIZES,
    STYLES,
    TRAIN_SEEDS,
    HarbourError,
    HarbourSpec,
    generate_harbour,
    heldout_harbours,
    heldout_spec,
    keep_reachable_water,
    render_ascii,
    shore_cells,
)
from sim.moves import pick_random
from sim.water_paths import MAX_WATER_CELLS

from .conftest import grid_from_text

SAMPLE_SEEDS = range(1_000, 1_024)


@pytest.fixture(scope="module")
def sample() -> list[Grid]:
    """Maps of the default spec, all styles and sizes mixed."""
    return [generate_harbour(s) for s in SAMPLE_SEEDS]


@pytest.fixture(scope="module")
def heldout() -> list[Grid]:
    return heldout_harbours()


def reached_by_moves(grid: Grid, start: tuple[int, int]) -> np.ndarray:
    """(H, W) bool: cells a speed-1 vehicle reaches from ``start`` by the simulator's own
    move table (``Grid.move_table(1)``), not by a rule of this test's own."""
    table = grid.move_table(1)
    source, action = np.nonzero(table >= 0)
    graph = csr_matrix((np.ones(len(source)), (source, table[source, action])),
                       shape=(grid.n_cells, grid.n_cells))
    order = breadth_first_order(graph, int(grid.flat_of(np.asarray(start))), directed=True,
                                return_predecessors=False)
    reached = np.zeros(grid.n_cells, bool)
    reached[order] = True
    return reached.reshape(grid.shape)


def thin_land(mask: np.ndarray) -> int:
    """Land cells with water on both sides along a row or a column (piers, pontoons)."""
    water = np.pad(mask, 1, constant_values=False)
    core = ~water[1:-1, 1:-1]
    across = water[1:-1, :-2] & water[1:-1, 2:]
    along = water[:-2, 1:-1] & water[2:, 1:-1]
    return int((core & (across | along)).sum())


def islands(mask: np.ndarray) -> int:
    """Land bodies (4-connected) that touch no map edge."""
    labels, n = label(~mask)
    edge = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    return n - int((edge > 0).sum())


# -- the reachability check itself, on hand-made maps ------------------------------------------
def test_the_reachability_check_follows_the_simulators_corner_cutting_rule():
    corner = grid_from_text("..#\n..#\n##.")  # (2, 2) touches the rest at a corner only
    assert reached_by_moves(corner, (0, 0)).sum() == 5  # a diagonal step between land is a move
    cut = grid_from_text("..##\n..##\n###.")  # (2, 3) is two cells away: cut off
    reached = reached_by_moves(cut, (0, 0))
    assert reached.sum() == 4 and not reached[2, 3]


# -- determinism and variety -------------------------------------------------------------------
def test_the_same_seed_and_spec_give_the_same_map_whatever_the_global_random_state():
    spec = HarbourSpec(height=(40, 90), width=(40, 90), piers=2.0)
    np.random.seed(1)
    a = generate_harbour(1_234, spec)
    state = np.random.get_state()
    np.random.seed(2)
    np.random.random(17)
    b = generate_harbour(1_234, spec)
    np.testing.assert_array_equal(a.mask, b.mask)
    np.testing.assert_array_equal(a.deploy_cells, b.deploy_cells)
    assert a.name == b.name == "harbour-1234"
    np.random.seed(1)
    generate_harbour(1_234, spec)
    after = np.random.get_state()
    assert state[0] == after[0] and (state[1] == after[1]).all(), "the global state was used"
    other = generate_harbour(1_234, spec.model_copy(update={"piers": 0.0}))
    assert other.shape != a.shape or not np.array_equal(other.mask, a.mask)


def test_seeds_give_different_maps_of_sizes_from_small_to_large(sample):
    masks = {(g.shape, g.mask.tobytes()) for g in sample}
    assert len(masks) == len(sample)
    sides = np.array([g.shape for g in sample])
    assert sides.min() <= 60 and sides.max() >= 130, sides.tolist()
    assert ((sides >= 30) & (sides <= 160)).all()
    fractions = [g.mask.mean() for g in sample]
    assert max(fractions) - min(fractions) > 0.2  # open ports and narrow canal cities


@pytest.mark.parametrize("style", STYLES)
def test_each_style_draws_maps_that_keep_the_rules(style):
    spec = HarbourSpec(styles=(style,), height=(30, 90), width=(30, 90))
    for seed in range(2_000, 2_004):
        grid = generate_harbour(seed, spec)
        assert reached_by_moves(grid, tuple(grid.deploy_cells[0])).sum() == grid.mask.sum()
        assert spec.min_water_fraction <= grid.mask.mean() <= spec.max_water_fraction


def test_the_feature_knobs_add_piers_and_islands():
    def total(measure, style, **knobs):
        spec = HarbourSpec(styles=(style,), height=(60, 100), width=(60, 100), **knobs)
        return sum(measure(generate_harbour(s, spec).mask) for s in range(3_000, 3_006))

    assert total(thin_land, "port", piers=3.0, pontoons=0.0) > 1.5 * total(
        thin_land, "port", piers=0.0, pontoons=0.0)
    assert total(islands, "lake", islands=3.0) > total(islands, "lake", islands=0.0) + 6


def test_lanes_are_narrow_passages_of_one_to_three_cells():
    """Canal maps are mostly lanes: many water cells are 3 or fewer cells from land on both
    sides along a row or a column; turning lanes off leaves the river alone."""
    def lane_share(lanes):
        spec = HarbourSpec(styles=("canal",), height=80, width=80, lanes=lanes)
        shares = []
        for seed in range(4_000, 4_004):
            mask = generate_harbour(seed, spec).mask
            # width of each water run along rows and columns
            narrow = np.zeros_like(mask)
            for axis in (0, 1):
                m = mask if axis == 1 else mask.T
                out = narrow if axis == 1 else narrow.T
                for r, row in enumerate(m):
                    edges = np.flatnonzero(np.diff(np.r_[0, row.astype(int), 0]))
                    for a, b in zip(edges[::2], edges[1::2], strict=True):
                        if b - a <= 3 and (a > 0 and b < len(row)):
                            out[r, a:b] = True
            shares.append(narrow[mask].mean())
        return float(np.mean(shares))

    assert lane_share(2.0) > 0.3 and lane_share(2.0) > lane_share(0.0) + 0.15


# -- the map rules -----------------------------------------------------------------------------
def test_every_water_cell_is_reachable_by_the_simulators_moves(sample, heldout):
    for grid in [*sample, *heldout]:
        reached = reached_by_moves(grid, tuple(grid.deploy_cells[0]))
        assert (reached == grid.mask).all(), f"{grid.name}: {int((grid.mask & ~reached).sum())} cut off"


def test_water_stays_within_the_fraction_and_cell_bounds(sample, heldout):
    spec = HarbourSpec()
    for grid in [*sample, *heldout]:
        assert spec.min_water_fraction <= grid.mask.mean() <= spec.max_water_fraction, grid.name
        assert spec.min_water_cells <= grid.mask.sum() <= MAX_WATER_CELLS
    tight = HarbourSpec(height=50, width=50, min_water_fraction=0.5, max_water_fraction=0.6)
    for seed in range(5_000, 5_004):
        assert 0.5 <= generate_harbour(seed, tight).mask.mean() <= 0.6


def test_launch_cells_are_distinct_shore_cells_close_together(sample, heldout):
    for grid in [*sample, *heldout]:
        cells = grid.deploy_cells
        assert len({tuple(c) for c in cells.tolist()}) == len(cells) == 16 >= 12
        assert grid.mask[cells[:, 0], cells[:, 1]].all()
        assert shore_cells(grid.mask)[cells[:, 0], cells[:, 1]].all(), grid.name
        spread = np.abs(cells[:, None] - cells[None]).max()
        assert spread <= 2 * len(cells), f"{grid.name}: launch cells {spread} cells apart"
    few = generate_harbour(6_000, HarbourSpec(n_deploy=12, height=40, width=40))
    assert len(few.deploy_cells) == 12


def test_shore_cells_need_land_beside_them_not_the_map_edge():
    mask = grid_from_text("....\n.#..\n....").mask
    expected = np.zeros_like(mask)
    expected[[0, 1, 1, 2], [1, 0, 2, 1]] = True
    np.testing.assert_array_equal(shore_cells(mask), expected)


# -- the spec ----------------------------------------------------------------------------------
def test_exact_sizes_and_ranges_are_kept():
    assert generate_harbour(7_000, HarbourSpec(height=40, width=90)).shape == (40, 90)
    for seed in range(7_001, 7_005):
        h, w = generate_harbour(seed, HarbourSpec(height=(50, 60), width=(100, 120))).shape
        assert 50 <= h <= 60 and 100 <= w <= 120


@pytest.mark.parametrize("bad", [
    {"height": (10, 40)}, {"width": (90, 60)}, {"styles": ()}, {"styles": ("moat",)},
    {"roughness": 1.5}, {"piers": -1.0}, {"n_deploy": 0},
    {"min_water_fraction": 0.6, "max_water_fraction": 0.5},
    {"height": 20, "width": 20, "min_water_cells": 1_000},
])
def test_the_spec_refuses_bad_knobs(bad):
    with pytest.raises(ValidationError):
        HarbourSpec(**bad)


def test_an_unsatisfiable_spec_and_a_negative_seed_are_refused():
    spec = HarbourSpec(height=30, width=30, min_water_fraction=0.845, max_water_fraction=0.85,
                       max_attempts=2)
    with pytest.raises(HarbourError):
        generate_harbour(8_000, spec)
    with pytest.raises(ValueError):
        generate_harbour(-1)


# -- held-out maps -----------------------------------------------------------------------------
def test_the_heldout_set_is_fixed_disjoint_from_training_and_has_large_maps(heldout):
    assert len(HELDOUT_SEEDS) == len(HELDOUT_SIZES) == len(heldout) == 12
    assert not set(HELDOUT_SEEDS) & set(TRAIN_SEEDS[:10_000])
    assert all(s not in TRAIN_SEEDS for s in HELDOUT_SEEDS)
    assert all(s not in HELDOUT_SEEDS for s in SAMPLE_SEEDS) and SAMPLE_SEEDS[0] in TRAIN_SEEDS
    assert [g.name for g in heldout] == [f"harbour-{s}" for s in HELDOUT_SEEDS]
    assert [g.shape for g in heldout] == list(HELDOUT_SIZES)
    large = [g for g in heldout if max(g.shape) >= 150 and min(g.shape) >= 120]
    assert len(large) >= 2
    assert {heldout_spec(s).styles[0] for s in HELDOUT_SEEDS} == set(STYLES)
    again = generate_harbour(HELDOUT_SEEDS[5], heldout_spec(HELDOUT_SEEDS[5]))
    np.testing.assert_array_equal(again.mask, heldout[5].mask)
    np.testing.assert_array_equal(again.deploy_cells, heldout[5].deploy_cells)


# -- use ---------------------------------------------------------------------------------------
def test_a_generated_map_runs_in_the_env_with_a_fleet_of_twelve():
    grid = generate_harbour(9_000, HarbourSpec(height=(50, 70), width=(50, 70)))
    config = WorldConfig(n_scouts=4, n_cleaners=8, episode_length=6)
    env = CleanupEnv(grid, config, n_envs=2)
    env.reset([0, 1])
    deploy = set(grid.flat_of(grid.deploy_cells).tolist())
    assert all(set(row) <= deploy and len(set(row)) == 12 for row in env.positions.tolist())
    start = env.positions.copy()
    rng = np.random.default_rng(0)
    for _ in range(6):
        env.step(env.state.decide(lambda _a, allowed, _t: pick_random(allowed, rng)))
        assert grid.mask_flat[env.positions].all()
        assert all(len(set(row)) == 12 for row in env.positions.tolist())
    assert (env.positions != start).any() and env.done.all()
    assert (env.collected.sum(axis=1) + env.trash.remaining == env.trash.total).all()


def test_a_160_cell_map_takes_well_under_a_second():
    spec = HarbourSpec(height=160, width=160)
    best = min(_timed(lambda s=s: generate_harbour(s, spec)) for s in range(9_100, 9_103))
    assert best < 1.0


def _timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def test_the_ascii_view_shows_land_water_and_launch_cells():
    grid = generate_harbour(9_200, HarbourSpec(height=30, width=40))
    rows = render_ascii(grid).splitlines()
    assert len(rows) == 30 and {len(r) for r in rows} == {40}
    text = "".join(rows)
    assert text.count("D") == len(grid.deploy_cells)
    assert text.count(".") + text.count("D") == grid.mask.sum()


def test_only_water_the_moves_cannot_reach_becomes_land():
    mask = grid_from_text("..#..\n..#..\n###..\n.....\n#####\n#.###").mask
    kept = keep_reachable_water(mask)
    # (3, 0) joins the right-hand water along row 3; (0, 0)-(1, 1) and (5, 1) touch no water
    expected = mask.copy()
    expected[:2, :2] = False
    expected[5, 1] = False
    np.testing.assert_array_equal(kept, expected)
    corner = grid_from_text("..#\n..#\n##.").mask  # joined at a corner only: a valid move
    np.testing.assert_array_equal(keep_reachable_water(corner), corner)
