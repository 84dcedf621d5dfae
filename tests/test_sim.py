"""The simulator's rules (docs/world.md) checked on hand-made maps and random rollouts."""

from __future__ import annotations

from functools import partial

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from sim import STAY, CleanupEnv, Fleet, SharedBelief, WorldConfig
from sim.grid import SHORE_LOOKUP_SIDE
from sim.metrics import mean_ci, mse_paper, mse_plain, ptc
from sim.moves import MoveTables, pick_best, pick_random, resolve_moves
from sim.team import CLEANER
from sim.trash import SHORE_INSET, _nearest_water, _push_back, keep_on_water
from sim.water_paths import flagged_path_distance

from .conftest import grid_from_text

STRIP = """
.....
..#..
.....
"""


def test_scout_cannot_hop_over_land_but_cleaner_moves_one():
    grid = grid_from_text(STRIP)
    w = grid.shape[1]
    scout, cleaner = grid.move_table(2), grid.move_table(1)
    start = 1 * w + 0  # (1, 0); land at (1, 2)
    assert scout[start, 2] == -1  # +col over the land cell
    assert scout[0 * w + 0, 2] == 0 * w + 2  # row 0 is all water: two cells along
    assert cleaner[start, 2] == 1 * w + 1
    assert cleaner[start, 6] == -1  # off the map
    assert scout[0, 4] == -1  # -row from row 0 leaves the map
    assert scout[0, 1] == 2 * w + 2  # diagonal two cells: (0,0) -> (2,2) over (1,1)


PIER = """
..#..
..#..
..#..
..#..
.....
#...#
"""


def test_sailing_distance_goes_round_the_pier_and_is_inf_where_cut_off():
    grid = grid_from_text(PIER.strip() + "\n#####\n..###")  # two last water cells cut off
    table, index = grid.water_paths
    w = grid.shape[1]
    a, b = index[0 * w + 1], index[0 * w + 3]  # (0, 1) and (0, 3), land between them
    # down to (3, 1), diagonally under the pier's end to (4, 2) and up to (3, 3), then to (0, 3)
    assert float(table[a, b]) == pytest.approx(6 + 2 * np.sqrt(2), rel=1e-3)
    assert float(table[a, b]) == float(table[b, a])
    assert table[a, a] == 0 and table[a, index[0 * w]] == 1
    assert np.isinf(table[a, index[7 * w]])  # (7, 0) is not connected to the rest
    nowhere = len(grid.water_flat)  # land, and the belief's sentinel column
    assert index[2] == nowhere and index[-1] == nowhere
    assert np.isinf(table[nowhere]).all() and np.isinf(table[:, nowhere]).all()
    flags = np.zeros((2, grid.n_cells + 1), bool)
    flags[0, 0 * w + 3] = True  # a known item across the pier; episode 1 knows nothing
    query = np.array([[0 * w + 1, 7 * w], [0 * w + 1, 7 * w]])
    got = flagged_path_distance(table, index, flags, query)
    assert got[0, 0] == pytest.approx(6 + 2 * np.sqrt(2), rel=1e-3) and np.isinf(got[0, 1])
    assert (got[1] == 0).all()
    np.testing.assert_array_equal(flagged_path_distance(table, index, flags[:1], query[:1]), got[:1])
    on_land = np.zeros((1, grid.n_cells + 1), bool)
    on_land[0, 2] = True  # a known item on land is unreachable, not "nothing known"
    assert np.isinf(flagged_path_distance(table, index, on_land, query[:1])).all()


def test_unexplored_sailing_distance_goes_round_the_pier_and_ignores_covered_water():
    grid = grid_from_text(PIER.strip() + "\n#####\n..###")  # two last water cells cut off
    w = grid.shape[1]
    belief = SharedBelief(grid, WorldConfig(n_scouts=1, n_cleaners=1).fleet(), n_envs=3)
    cut_off = [7 * w, 7 * w + 1]
    belief.coverage[0, grid.water_flat] = True
    belief.coverage[0, 0 * w + 3] = False  # only (0, 3), across the pier, is left to explore
    belief.coverage[1, grid.water_flat] = True  # everything explored
    belief.coverage[2, grid.water_flat] = True
    belief.coverage[2, cut_off] = False  # only the cut-off cells are left
    query = np.tile([0 * w + 1, 0 * w + 3, 7 * w], (3, 1))  # (0, 1), (0, 3), (7, 0)
    got = belief.unexplored_path_distance(query)
    assert got[0, 0] == pytest.approx(6 + 2 * np.sqrt(2), rel=1e-3)  # round the pier
    assert got[0, 1] == 0 and np.isinf(got[0, 2])  # on it; cannot sail to it
    assert (got[1] == 0).all()  # nothing left: no pull anywhere
    assert np.isinf(got[2, :2]).all() and got[2, 2] == 0
    alone = SharedBelief(grid, belief.fleet, n_envs=1)  # one episode reads as in a batch
    alone.coverage[0] = belief.coverage[0]
    np.testing.assert_array_equal(alone.unexplored_path_distance(query[:1]), got[:1])


def test_one_episode_pick_best_chooses_as_the_batched_one_with_the_same_draws():
    """pick_best's one-episode path (plain Python) against its batched path: a batch's first
    row draws the same 8 tie-breaking keys as a one-row call from the same generator."""
    rng = np.random.default_rng(5)
    for trial in range(3000):
        scores = rng.integers(0, 3, (1, 8)).astype(float)  # many ties
        if trial % 5 == 0:
            scores[0, rng.integers(8)] = -np.inf
        allowed = rng.random((1, 8)) < rng.random()
        seed = int(rng.integers(1 << 30))
        one = pick_best(scores, allowed, np.random.default_rng(seed))
        batched = pick_best(np.repeat(scores, 2, 0), np.repeat(allowed, 2, 0), np.random.default_rng(seed))
        assert one.tolist() == batched[:1].tolist()
        assert one[0] == STAY if not allowed.any() else allowed[0, one[0]]


def test_closed_moves_are_offered_by_no_move_table():
    """A grid's closed moves (a pier thinner than a cell) leave its tables, at their speed only;
    one naming a cell or action that does not exist is refused."""
    from sim.grid import Grid, MapError

    open_grid = grid_from_text(STRIP)
    w = open_grid.shape[1]
    closed = Grid(mask=open_grid.mask, name="strip", closed_moves=[[0, 1, 2], [0, 2, 1]])
    assert open_grid.move_table(1)[0, 2] == 1 and closed.move_table(1)[0, 2] == -1
    assert open_grid.move_table(2)[0, 1] == 2 * w + 2 and closed.move_table(2)[0, 1] == -1
    assert closed.move_table(2)[0, 2] == 2  # the same cell's other moves stay
    assert closed.move_table(1)[0, 1] == open_grid.move_table(1)[0, 1]
    for bad in ([99, 1, 0], [0, 0, 0], [0, 1, 8]):
        with pytest.raises(MapError, match="closed move"):
            Grid(mask=open_grid.mask, closed_moves=[bad])


def test_move_directions_follow_spec_angles():
    grid = grid_from_text(".....\n.....\n.....\n.....\n.....")
    table = grid.move_table(1)
    centre = 2 * 5 + 2
    expected = {0: (3, 2), 2: (2, 3), 4: (1, 2), 6: (2, 1), 1: (3, 3), 3: (1, 3), 5: (1, 1), 7: (3, 1)}
    for action, (r, c) in expected.items():
        assert table[centre, action] == r * 5 + c


def test_vision_discs_are_inclusive_euclidean():
    grid = grid_from_text("." * 11 + "\n" + ("." * 11 + "\n") * 10)
    assert len(grid.disc_offsets(1)) == 5
    assert len(grid.disc_offsets(4)) == 49
    assert len(grid.disc_offsets(6)) == 113


def test_item_on_land_goes_just_inside_nearest_water_on_its_side():
    grid = grid_from_text("...##\n...##\n...##")
    pushed = keep_on_water(np.array([[1.0, 3.2], [0.1, 4.0]]), grid)
    assert pushed[0] == pytest.approx([1.0, 2.0 + SHORE_INSET])
    cells = np.rint(pushed).astype(int)
    assert grid.mask[cells[:, 0], cells[:, 1]].all()
    clipped = keep_on_water(np.array([[-3.0, 1.0]]), grid)
    assert clipped[0] == pytest.approx([0.0, 1.0])


def test_push_back_lookup_agrees_with_exact_nearest_search():
    """The sub-square table gives the same nearest water centre as searching every candidate,
    also for points on sub-square edges and corners, where the table must defer."""
    mask = gaussian_filter(np.random.default_rng(4).random((30, 24)), 2.0) > 0.5
    grid = grid_from_text("\n".join("".join("." if m else "#" for m in row) for row in mask))
    rng = np.random.default_rng(5)
    points = rng.uniform([0, 0], [29, 23], (40_000, 2))
    points[:10_000] = np.round(points[:10_000] * SHORE_LOOKUP_SIDE) / SHORE_LOOKUP_SIDE
    rc = np.rint(points).astype(int)
    cells = rc[:, 0] * 24 + rc[:, 1]
    land = ~grid.mask_flat[cells]
    points, cells = points[land], cells[land]
    nearest = _nearest_water(points, cells, grid)
    centre = grid.cell_coords[nearest]
    v = points - centre
    expected = centre + v * (SHORE_INSET / np.abs(v).max(axis=1, keepdims=True))
    np.testing.assert_array_equal(_push_back(points, cells, grid), expected)
    _, table = grid.shore_lookup
    assert len(table) > 1 and (table[1:] >= 0).mean() > 0.8, "most shore sub-squares need no search"


def random_rollout(grid, n_envs=12, steps=60, seed=0, invalid_share=0.3):
    """Yield (env, previous positions) after each step of random, partly invalid, actions."""
    env = CleanupEnv(grid, WorldConfig(episode_length=steps), n_envs=n_envs)
    env.reset(np.arange(n_envs) + 1000 * seed)
    rng = np.random.default_rng(seed)
    yield env, None
    for _ in range(steps):
        valid = env.state.decide(lambda _a, allowed, _t: pick_random(allowed, rng))
        raw = rng.integers(0, 8, valid.shape)
        actions = np.where(rng.random(valid.shape) < invalid_share, raw, valid)
        before = env.positions.copy()
        env.step(actions)
        yield env, before


def test_invariants_hold_on_random_rollouts(scenario_b):
    grid = scenario_b
    fleet = None
    for env, before in random_rollout(grid):
        fleet = env.fleet
        pos = env.positions
        assert grid.mask_flat[pos].all(), "a vehicle is on land or off the map"
        assert all(len(set(row)) == len(row) for row in pos.tolist()), "two vehicles share a node"
        truth = env.trash.counts()
        assert (env.collected.sum(1) + env.trash.remaining == env.trash.total).all()
        assert (truth.sum(1) == env.trash.remaining).all()
        assert (truth[:, ~grid.mask_flat] == 0).all(), "trash on land"
        disc = env.belief.discs(pos)
        for e in range(env.n_envs):
            cells = np.unique(disc[e][disc[e] < grid.n_cells])
            assert (env.belief.model[e, cells] == truth[e, cells]).all()
        if before is None:
            continue
        for i in range(pos.shape[1]):
            for j in range(pos.shape[1]):
                if i != j:
                    assert not ((pos[:, i] == before[:, j]) & (pos[:, j] == before[:, i])).any()
        moved = pos != before
        dr, dc = np.divmod(pos, grid.shape[1])
        br, bc = np.divmod(before, grid.shape[1])
        step = np.maximum(abs(dr - br), abs(dc - bc))
        expected = np.where(fleet.team == CLEANER, 1, 2)[None, :].repeat(len(pos), 0)
        assert (step[moved] == expected[moved]).all()


def test_scouts_move_exactly_two_nodes_when_they_can(scenario_a):
    env = CleanupEnv(scenario_a, n_envs=8)
    env.reset(np.arange(8))
    rng = np.random.default_rng(1)
    for _ in range(20):
        before = env.positions.copy()
        actions = env.state.decide(lambda _a, allowed, _t: pick_random(allowed, rng))
        env.step(actions)
        scouts = env.fleet.is_scout
        r0, c0 = np.divmod(before[:, scouts], 46)
        r1, c1 = np.divmod(env.positions[:, scouts], 46)
        took = actions[:, scouts] >= 0
        assert (np.maximum(abs(r1 - r0), abs(c1 - c0))[took] == 2).all()


def test_world_refuses_conflicting_moves_and_keeps_agents_in_place():
    grid = grid_from_text("....\n....")
    fleet_cfg = WorldConfig(n_scouts=0, n_cleaners=2, episode_length=5)
    env = CleanupEnv(grid, fleet_cfg, n_envs=1)
    env.reset([0])
    env.positions[:] = [[0, 1]]  # cleaners at (0,0) and (0,1)
    env.step(np.array([[2, 6]]))  # a swap: cleaner 0 -> (0,1), cleaner 1 -> (0,0)
    assert set(env.positions[0]) == {0, 1}
    assert not (env.positions[0] == [1, 0]).all()
    env.step(np.array([[0, 1]]))  # both to row 1: (1,0) and (1,2), allowed
    assert env.positions[0].tolist() == [4, 6]
    env.step(np.array([[2, 7]]))  # both onto (1,1): only the first in decision order gets it
    assert sorted(env.positions[0].tolist()) in ([5, 6], [4, 5])
    assert len(set(env.positions[0])) == 2


def test_same_seed_same_episode_whatever_the_batch(scenario_a):
    seeds = [7, 8, 9]
    a = CleanupEnv(scenario_a, n_envs=3)
    a.reset(seeds)
    b = CleanupEnv(scenario_a, n_envs=4)
    b.reset([99, 9, 7, 8])
    order = [2, 3, 1]  # rows of b holding seeds 7, 8, 9
    assert (a.trash.total == b.trash.total[order]).all()
    assert (a.positions == b.positions[order]).all()
    k = a.trash.capacity
    np.testing.assert_array_equal(a.trash.pos[:, :k][a.trash.alive], b.trash.pos[order][:, :k][a.trash.alive])
    for _ in range(30):
        actions = np.random.default_rng(0).integers(0, 8, (3, 4))
        a.step(actions)
        full = np.zeros((4, 4), np.int64)
        full[order] = actions
        b.step(full)
    assert (a.positions == b.positions[order]).all()
    assert (a.collected == b.collected[order]).all()
    np.testing.assert_array_equal(a.truth_counts(), b.truth_counts()[order])


def test_policy_randomness_never_changes_the_world(scenario_a):
    """Different policies and policy seeds: every item both worlds still hold is in the same place."""
    envs = []
    for policy_seed in (1, 2):
        env = CleanupEnv(scenario_a, n_envs=2)
        env.reset([5, 6])
        rng = np.random.default_rng(policy_seed)
        rng.random(1000)  # a policy drawing lots of numbers

        def choose(_agent, allowed, _targets, rng=rng):
            return pick_random(allowed, rng)

        for _ in range(40):
            env.step(env.state.decide(choose))
        envs.append(env)
    a, b = envs
    assert (a.positions != b.positions).any(), "the two policies should have sailed differently"
    both = a.trash.alive & b.trash.alive
    assert both.sum() > 50
    np.testing.assert_array_equal(a.trash.pos[both], b.trash.pos[both])


def test_trash_generation_statistics(scenario_a):
    env = CleanupEnv(scenario_a, n_envs=400)
    env.reset(np.arange(400))
    k = env.trash.total
    assert 58 < k.mean() < 62 and 8 < k.std() < 12
    assert (env.trash.wind[:, 0] >= 0.01).all() and (env.trash.wind[:, 0] <= 0.10).all()
    assert (np.abs(env.trash.wind[:, 1]) <= 0.10).all()
    assert (env.trash.counts().sum(1) == k).all()


def test_observation_channels_have_their_meanings(scenario_a):
    env = CleanupEnv(scenario_a, n_envs=3)
    env.reset([1, 2, 3])
    rng = np.random.default_rng(0)
    for _ in range(12):
        env.step(env.state.decide(lambda _a, allowed, _t: pick_random(allowed, rng)))
    obs = env.observe()
    dense = obs.dense()
    h, w = scenario_a.shape
    assert dense.shape == (3, 4, 6, h, w) and dense.dtype == np.float32
    assert dense.min() >= 0 and dense.max() <= 1
    ch0 = obs.shared[:, 0].reshape(3, -1)
    land = ~scenario_a.mask_flat
    assert (ch0[:, land] == 0).all()
    covered = env.belief.coverage[:, :-1]
    water = ~land[None, :]
    assert (ch0[water & covered] == 0.5).all() and (ch0[water & ~covered] == 1).all()
    assert covered.any() and (water & ~covered).any()
    model = env.belief.model[:, :-1]
    expect = model / (model.max(1, keepdims=True) + 1e-5)
    np.testing.assert_allclose(obs.shared[:, 1].reshape(3, -1), expect, rtol=1e-6)
    for agent in range(4):
        own = obs.own[:, agent].reshape(3, 2, -1)
        trail = env.belief.trail[:, agent]
        for e in range(3):
            cur = env.positions[e, agent]
            assert own[e, 0, cur] == 1.0
            n = (trail[e] >= 0).sum()
            assert n == 10
            assert np.count_nonzero(own[e, 0]) <= 10
            assert own[e, 1, cur] == 0.0
            for other in range(4):
                if other != agent:
                    mark = 1.0 if env.fleet.team[other] == CLEANER else 0.5
                    assert own[e, 1, env.positions[e, other]] == mark
            assert np.count_nonzero(own[e, 1]) == 3


def test_trail_grows_from_one_cell_with_linspace_values():
    grid = grid_from_text("......\n......\n......")
    env = CleanupEnv(grid, WorldConfig(n_scouts=0, n_cleaners=1), n_envs=1)
    env.reset([0])
    env.positions[:] = [[0]]
    env.belief.trail[:] = -1
    env.belief.update(env.positions, env.trash.cells())
    for _ in range(3):
        env.step(np.array([[2]]))  # +col, one cell at a time
    own = env.observe().own[0, 0, 0].reshape(-1)
    # trail holds 4 cells now: values 0.25, 0.5, 0.75, 1.0 oldest first
    np.testing.assert_allclose(own[[0, 1, 2, 3]], [0.25, 0.5, 0.75, 1.0])


def test_cleaner_collects_its_cell_before_drift():
    grid = grid_from_text("....\n....\n....")
    cfg = WorldConfig(n_scouts=0, n_cleaners=1, episode_length=10, trash_mean=5, trash_std=0)
    env = CleanupEnv(grid, cfg, n_envs=1)
    env.reset([0])
    env.positions[:] = [[0]]
    env.trash.pos[0, :5] = [[1.2, 1.1]] * 3 + [[2.0, 3.0]] * 2  # three items in (1, 1)
    env.trash.cell[0, :5] = [5, 5, 5, 11, 11]
    env.trash.wind[:] = 0
    env.trash.fluct[:] = 0
    result = env.step(np.array([[1]]))  # diagonal to (1, 1)
    assert result.collected[0, 0] == 3
    assert result.rewards[0, 0] == pytest.approx(50 * 3)  # r_alpha is 0 when it collected
    assert env.trash.remaining[0] == 2 and ptc(env.collected.sum(1), env.trash.total)[0] == 60


def test_scout_discovery_reward_is_shared_by_overlap():
    grid = grid_from_text("\n".join(["." * 9] * 9))
    cfg = WorldConfig(n_scouts=2, n_cleaners=0, scout_radius=1, trash_mean=1, trash_std=0)
    env = CleanupEnv(grid, cfg, n_envs=1)
    env.reset([0])
    env.trash.alive[:] = False
    env.trash.cell[:] = -1
    env.trash.remaining[:] = 0
    env.belief.reset(np.array([0]))
    env.positions[:] = [[2 * 9 + 2, 2 * 9 + 6]]
    # both move to row 4: discs at (4,4) and (4,8): overlap none; 5 new cells each (minus edge)
    result = env.step(np.array([[1, 1]]))
    disc = env.belief.discs(env.positions)[0]
    new_cells = [np.count_nonzero(disc[a] < grid.n_cells) for a in range(2)]
    np.testing.assert_allclose(result.rewards[0], 2.0 * np.array(new_cells))


def test_mse_definitions_on_hand_computed_arrays():
    truth = np.zeros((6, 5))
    truth[2, 3] = 4
    model = np.zeros((6, 5))
    model[1, 1] = 1
    g = gaussian_filter(truth, 1, mode="reflect") - gaussian_filter(model, 1, mode="reflect")
    by_column = [np.sqrt(np.mean(g[:, j] ** 2)) for j in range(5)]
    assert mse_paper(truth, model) == pytest.approx(np.mean(by_column))
    assert mse_plain(truth, model) == pytest.approx(np.mean(g**2))
    assert mse_paper(truth, truth) == 0 and mse_plain(model, model) == 0
    batched = mse_paper(np.stack([truth, truth]), np.stack([model, truth]))
    assert batched[0] == pytest.approx(np.mean(by_column)) and batched[1] == 0


def test_confidence_interval_formula():
    mean, ci = mean_ci(np.array([1.0, 2.0, 3.0, 4.0]))
    assert mean == 2.5 and ci == pytest.approx(1.96 * np.std([1, 2, 3, 4]) / 2)


def test_agent_with_no_move_stays():
    grid = grid_from_text(".#\n##")
    env = CleanupEnv(grid, WorldConfig(n_scouts=0, n_cleaners=1), n_envs=1)
    env.reset([0])
    actions = env.state.decide(lambda _a, allowed, _t: pick_random(allowed, np.random.default_rng()))
    assert actions[0, 0] == STAY
    env.step(actions)
    assert env.positions[0, 0] == 0


def test_team_after_team_equals_one_joint_pass(scenario_b):
    """Cleaners decide, then scouts with the cleaners fixed at their targets: same moves."""
    from policies import make_policy

    env = CleanupEnv(scenario_b, n_envs=16)
    env.reset(np.arange(16))
    for _ in range(10):
        env.step(make_policy("random", seed=1).act(env.state))
    scores = np.random.default_rng(0).random((16, 4, 8))

    def chooser(agent, allowed, _targets):
        return np.where(allowed.any(1), np.where(allowed, scores[:, agent], -1).argmax(1), STAY)

    joint = env.state.decide(chooser)
    cleaners = env.fleet.is_cleaner
    first = env.state.for_agents(cleaners).decide(chooser)
    targets = env.positions.copy()
    for a in np.flatnonzero(cleaners):
        moved = first[:, a] >= 0
        targets[moved, a] = env.moves.targets(a, env.positions[moved, a])[np.arange(moved.sum()), first[moved, a]]
    second = env.state.for_agents(~cleaners, positions=targets).decide(chooser)
    combined = np.where(cleaners[None, :], first, second)
    np.testing.assert_array_equal(combined, joint)


def test_absent_vehicle_frees_its_node():
    grid = grid_from_text("...\n...")
    env = CleanupEnv(grid, WorldConfig(n_scouts=0, n_cleaners=2), n_envs=1)
    env.reset([0])
    env.positions[:] = [[0, 1]]  # cleaners at (0,0) and (0,1)
    state = env.state
    state.present = np.array([[True, False]])
    actions = state.decide(lambda _a, allowed, _t: np.where(allowed[:, 2], 2, STAY))  # +col
    assert actions[0].tolist() == [2, STAY]  # (0,1) is free: its boat is lost


def test_one_episode_masking_decides_as_the_batched_one():
    """resolve_moves' one-episode path (plain Python) against its batched path, on crowded
    random states with lost boats, a deciding subset and a chooser that often asks for a
    blocked move (which must become STAY)."""
    grid = grid_from_text("....#\n.....\n.#...\n.....")
    fleet = WorldConfig(n_scouts=2, n_cleaners=4).fleet()
    tables = MoveTables(grid, fleet)
    rng = np.random.default_rng(3)
    n_envs = 200
    positions = np.stack([rng.choice(grid.water_flat, fleet.n, replace=False) for _ in range(n_envs)])
    present = rng.random((n_envs, fleet.n)) > 0.2
    scores = rng.random((n_envs, fleet.n, 8))
    for deciding in (None, np.array([True, False, True, True, False, True])):

        def choose(agent, allowed, _targets, rows=slice(None)):
            wanted = scores[rows, agent].argmax(axis=1)  # blind to what is allowed
            return np.where(allowed.any(axis=1), wanted, STAY)

        batched = resolve_moves(tables, positions, choose, present, deciding)
        for e in range(n_envs):
            row = slice(e, e + 1)
            one = resolve_moves(tables, positions[row], partial(choose, rows=row), present[row], deciding)
            np.testing.assert_array_equal(one, batched[e:e + 1])
        assert (batched == STAY).any() and (batched >= 0).any()


def test_env_without_history_is_the_same_world(scenario_a):
    """The heuristics' fast path keeps no t-1/t-2 model, and nothing else changes."""
    full = CleanupEnv(scenario_a, n_envs=4)
    lean = CleanupEnv(scenario_a, n_envs=4, with_rewards=False, history=False)
    for env in (full, lean):
        env.reset([1, 2, 3, 4])
    rng = np.random.default_rng(0)
    for _ in range(30):
        actions = rng.integers(0, 8, (4, 4))
        full.step(actions)
        lean.step(actions)
    np.testing.assert_array_equal(full.positions, lean.positions)
    np.testing.assert_array_equal(full.belief.model, lean.belief.model)
    np.testing.assert_array_equal(full.belief.coverage, lean.belief.coverage)
    assert (full.belief.covered_count == lean.belief.covered_count).all()
    with pytest.raises(ValueError, match="no model history"):
        lean.belief.model_at(1)


# -- the reset rule: docs/world.md covers the launch discs, the authors' code does not -------------
LAUNCH = """
#########
#.......#
#.......#
#.......#
#...##..#
#.......#
#########
"""


def launch_envs():
    """The same three episodes under docs/world.md's reset rule and under preset authors_code."""
    grid = grid_from_text(LAUNCH, deploy=[(1, 1), (3, 1), (5, 1), (5, 3)])
    envs = {}
    for preset in ("paper", "authors_code"):
        config = WorldConfig.preset(preset, scout_radius=2, trash_mean=12, trash_std=0)
        env = CleanupEnv(grid, config, n_envs=3)
        env.reset([4, 5, 6])
        envs[preset] = env
    return grid, envs


def launch_discs(grid, env):
    """(E, H*W) water cells inside any vehicle's vision disc at its start cell."""
    inside = np.zeros((env.n_envs, grid.n_cells), bool)
    for e in range(env.n_envs):
        for a, cell in enumerate(env.positions[e]):
            r0, c0 = divmod(int(cell), grid.shape[1])
            rows, cols = np.divmod(np.arange(grid.n_cells), grid.shape[1])
            inside[e] |= (rows - r0) ** 2 + (cols - c0) ** 2 <= env.fleet.radius[a] ** 2
    return inside & grid.mask_flat


def test_spec_reset_covers_the_launch_discs_and_authors_code_does_not():
    grid, envs = launch_envs()
    spec, authors = envs["paper"], envs["authors_code"]
    assert spec.config.cover_at_reset and not authors.config.cover_at_reset
    discs = launch_discs(grid, spec)
    assert discs.sum(1).min() > 4
    np.testing.assert_array_equal(spec.belief.coverage[:, :-1], discs)
    np.testing.assert_array_equal(spec.belief.covered_count, discs.sum(1))
    assert not authors.belief.coverage.any() and (authors.belief.covered_count == 0).all()
    # the rest of the reset is the same: starts, trash, and the launch discs fused into the model
    np.testing.assert_array_equal(authors.positions, spec.positions)
    np.testing.assert_array_equal(authors.truth_counts(), spec.truth_counts())
    np.testing.assert_array_equal(authors.belief.model, spec.belief.model)
    assert authors.belief.model.any(), "some trash lies in a launch disc (the model was fused)"
    np.testing.assert_array_equal(authors.belief.trail, spec.belief.trail)
    # the observation's channel 0 shows the difference: covered 0.5, uncovered water 1
    ch0 = {k: env.observe().shared[:, 0].reshape(3, -1) for k, env in envs.items()}
    assert (ch0["paper"][discs] == 0.5).all() and (ch0["authors_code"][discs] == 1.0).all()


def test_authors_code_covers_from_the_first_step_and_rewards_the_launch_water():
    grid, envs = launch_envs()
    discs = launch_discs(grid, envs["paper"])
    rewards = {}
    for name, env in envs.items():
        actions = np.full((3, 4), STAY)  # nobody moves: the discs are the launch discs again
        rewards[name] = env.step(actions).rewards
    spec, authors = envs["paper"], envs["authors_code"]
    np.testing.assert_array_equal(authors.belief.coverage, spec.belief.coverage)
    np.testing.assert_array_equal(authors.belief.coverage[:, :-1], discs)
    scouts = spec.fleet.is_scout
    # scouts earn c_beta for the launch water only under the authors' rule; cleaners alike
    assert (rewards["authors_code"][:, scouts] > rewards["paper"][:, scouts]).all()
    np.testing.assert_array_equal(rewards["authors_code"][:, ~scouts], rewards["paper"][:, ~scouts])


def test_reset_rule_presets_and_their_one_setting():
    authors = WorldConfig.preset("authors-code")
    assert authors == WorldConfig.preset("authors_code") and not authors.cover_at_reset
    assert WorldConfig.preset("paper").cover_at_reset and WorldConfig().cover_at_reset
    assert WorldConfig.preset("authors_code", cover_at_reset=True,
                              hop_over_land=False) == WorldConfig.preset("paper")
    assert authors.scout_radius == 4.0  # otherwise the paper world
    with pytest.raises(ValueError, match="unknown preset 'authors'"):
        WorldConfig.preset("authors")


def test_authors_reset_rule_on_the_paper_maps(scenario_a, scenario_b):
    """At reset on both paper maps: docs/world.md covers the 4 launch discs, the authors' code none."""
    for grid in (scenario_a, scenario_b):
        for preset, covered in (("paper", True), ("authors_code", False)):
            env = CleanupEnv(grid, WorldConfig.preset(preset), n_envs=2, with_rewards=False)
            env.reset([0, 1])
            discs = launch_discs(grid, env)
            assert discs.sum(1).min() > 30  # the discs near the quay overlap, partly on land
            if covered:
                np.testing.assert_array_equal(env.belief.coverage[:, :-1], discs)
                np.testing.assert_array_equal(env.belief.covered_count, discs.sum(1))
            else:
                assert not env.belief.coverage.any() and not env.belief.covered_count.any()


def test_team_is_one_type_with_a_code_and_a_label() -> None:
    from sim.team import TEAM_LABELS, Team

    assert [int(t) for t in Team] == [0, 1] and TEAM_LABELS == ("scout", "cleaner")
    assert all(Team.from_label(t.label) is t for t in Team)
    fleet = Fleet.from_counts(2, 1, WorldConfig())
    assert (fleet.team == Team.CLEANER).tolist() == [False, False, True]
    with pytest.raises(ValueError, match=r"expected one of \['scout', 'cleaner'\]"):
        Team.from_label("boat")


def test_a_scout_hops_a_strip_of_land_only_in_the_authors_world() -> None:
    """Water | land | water: a 2-cell move over the middle column is refused by docs/world.md
    and allowed by the authors' code (``hop_over_land``); 1-cell moves are the same in both."""
    from sim.grid import Grid
    from sim.moves import MoveTables

    mask = np.ones((3, 3), bool)
    mask[:, 1] = False
    grid = Grid(mask)
    east = 2  # action 2 = +col
    for preset, target in (("paper", -1), ("authors_code", int(grid.flat_of(np.array([1, 2]))))):
        config = WorldConfig.preset(preset, n_scouts=1, n_cleaners=1)
        tables = MoveTables(grid, config.fleet())
        assert tables.per_agent[0][int(grid.flat_of(np.array([1, 0]))), east] == target, preset
        assert tables.per_agent[1][int(grid.flat_of(np.array([1, 0]))), east] == -1, preset  # the cleaner: land


# -- given initial conditions (the authors' episodes) ------------------------------------------
def test_reset_from_given_initial_conditions_starts_there_and_keeps_the_items_on_water():
    from sim.env import episode_rng
    from sim.initial_conditions import InitialConditions

    grid = grid_from_text(LAUNCH, deploy=[(1, 1), (3, 1), (5, 1), (5, 3)])
    config = WorldConfig.preset("paper", scout_radius=2)
    starts = grid.flat_of(np.array([(5, 3), (1, 1), (3, 1), (5, 1)]))
    items = np.array([[2.2, 4.1], [4.0, 4.4], [-3.0, 2.0]])  # one on the pier, one off the map
    given = InitialConditions(starts, np.array([2, 4]), items, np.array([0.05, -0.02]))
    env = CleanupEnv(grid, config, n_envs=2)
    env.reset([7, 8], initial=[given, given])
    np.testing.assert_array_equal(env.positions, [starts, starts])
    assert (env.trash.total == 3).all() and (env.trash.source == [2, 4]).all()
    np.testing.assert_array_equal(env.trash.wind, [[0.05, -0.02]] * 2)
    np.testing.assert_array_equal(env.trash.pos[0, :3], keep_on_water(items, grid))
    assert grid.mask_flat[env.trash.cells()[0, :3]].all()
    # the fluctuations are the world seed's: other seeds, other noise, the same start
    noise = episode_rng(7).uniform(-config.fluctuation, config.fluctuation, (config.episode_length, 3, 2))
    np.testing.assert_array_equal(env.trash.fluct[0, :, :3], noise.astype(np.float32))
    assert not np.array_equal(env.trash.fluct[0], env.trash.fluct[1])
    assert env.belief.model.any()  # the launch discs were fused as at any reset


def test_reset_refuses_initial_conditions_that_no_draw_could_give():
    from sim.initial_conditions import InitialConditions

    grid = grid_from_text(LAUNCH, deploy=[(1, 1), (3, 1), (5, 1), (5, 3)])
    env = CleanupEnv(grid, WorldConfig.preset("paper"), n_envs=1)
    trash = dict(source=np.array([2, 4]), items=np.zeros((1, 2)) + 2, wind=np.zeros(2))
    land = int(np.flatnonzero(~grid.mask_flat)[0])
    for starts, why in (([1, 2, 3], "4 distinct cells"), ([9, 9, 10, 11], "4 distinct cells"),
                        ([land, 10, 11, 12], "expected water cells")):
        with pytest.raises(ValueError, match=why):
            env.reset([1], initial=[InitialConditions(np.array(starts), **trash)])
    with pytest.raises(ValueError, match="2 initial conditions for 1 episodes"):
        env.reset([1], initial=[InitialConditions(np.array([9, 10, 11, 12]), **trash)] * 2)
