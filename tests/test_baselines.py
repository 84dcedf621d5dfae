"""The paper's four baselines on hand-made grids where the right move is known, plus rollouts."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from policies.greedy import GreedyPolicy
from policies.lawn_mower import FORWARD, LawnMowerPolicy
from policies.pso import PSOPolicy
from policies.random_walker import RandomWalkerPolicy
from policies.registry import POLICIES, make_policy
from sim import ACTION_DELTAS, STAY, CleanupEnv, FleetState, Grid, SharedBelief, WorldConfig
from sim.grid import load_grid
from sim.moves import MoveTables, apply_moves

ANCHOR_MAPS = Path(__file__).resolve().parents[2] / "shared" / "anchor_maps"
BASELINES = ["greedy", "pso", "lawn_mower", "random_walker"]


# -- helpers ---------------------------------------------------------------------------------
def make_state(
    mask: np.ndarray,
    cells: list[tuple[int, int]],
    n_scouts: int,
    n_cleaners: int,
    n_envs: int = 1,
    step: int = 0,
) -> FleetState:
    """A FleetState on a hand-made grid with an empty belief; ``cells`` in agent-id order."""
    grid = Grid(mask=np.asarray(mask, bool))
    fleet = WorldConfig(n_scouts=n_scouts, n_cleaners=n_cleaners).fleet()
    positions = np.tile(grid.flat_of(np.array(cells)), (n_envs, 1))
    belief = SharedBelief(grid, fleet, n_envs)
    return FleetState(grid, fleet, MoveTables(grid, fleet), positions, belief, np.full(n_envs, step))


def put_trash(state: FleetState, cell: tuple[int, int], count: int = 1) -> None:
    state.belief.model[:, state.grid.flat_of(np.array(cell))] = count


def cover(state: FleetState, region: np.ndarray) -> None:
    """Mark the water inside the (H, W) bool ``region`` as covered in every episode."""
    flat = np.flatnonzero(region.ravel() & state.grid.mask_flat)
    state.belief.coverage[:, flat] = True
    state.belief.covered_count[:] = flat.size


def advance(state: FleetState, actions: np.ndarray) -> None:
    state.positions = apply_moves(state.moves, state.positions, actions)
    state.step = state.step + 1


def synthetic_grid() -> Grid:
    """A 20x20 harbour with two piers, used where the anchor maps are not needed."""
    mask = np.ones((20, 20), bool)
    mask[5:15, 6] = False
    mask[5:15, 13] = False
    mask[0, :3] = False
    return Grid(mask=mask, name="piers", deploy_cells=[(18, 2), (18, 4), (18, 6), (18, 8)])


def rollout(grid: Grid, name: str, policy_seed: int, env_seeds, steps: int):
    env = CleanupEnv(grid, n_envs=len(env_seeds), with_rewards=False)
    env.reset(env_seeds)
    policy = make_policy(name, seed=policy_seed)
    policy.reset(env.state)
    actions = []
    for _ in range(steps):
        a = policy.act(env.state)
        result = env.step(a)
        # the world re-resolves the same conflicts: an invalid pick would become STAY there
        np.testing.assert_array_equal(result.actions, a)
        actions.append(a)
    return env, np.array(actions)


# -- registry --------------------------------------------------------------------------------
def test_registry_has_the_baselines() -> None:
    assert {"random", *BASELINES} <= set(POLICIES)
    for name in BASELINES:
        assert make_policy(name, seed=0).name == name


# -- greedy ----------------------------------------------------------------------------------
@pytest.mark.parametrize("trash, action", [((2, 3), 2), ((3, 3), 1), ((1, 2), 4), ((1, 1), 5)])
def test_greedy_cleaner_steps_onto_adjacent_trash(trash, action) -> None:
    state = make_state(np.ones((5, 5)), [(2, 2)], 0, 1, n_envs=20)
    put_trash(state, trash)
    np.testing.assert_array_equal(GreedyPolicy(seed=0).act(state)[:, 0], action)


def test_greedy_scout_moves_toward_uncovered_water() -> None:
    state = make_state(np.ones((5, 15)), [(2, 7)], 1, 0, n_envs=20)
    region = np.zeros((5, 15), bool)
    region[:, :10] = True
    cover(state, region)
    np.testing.assert_array_equal(GreedyPolicy(seed=0).act(state)[:, 0], 2)


def test_greedy_distance_ignores_land_and_traps_the_cleaner() -> None:
    # an inverted U: two arms joined by the top row; trash at the foot of the other arm
    mask = np.zeros((6, 5), bool)
    mask[0, :] = True
    mask[:, 0] = True
    mask[:, 4] = True
    state = make_state(mask, [(5, 0)], 0, 1, n_envs=5)
    put_trash(state, (5, 4))
    policy = GreedyPolicy(seed=0)
    rows = []
    for _ in range(30):
        advance(state, policy.act(state))
        rows.append(state.grid.cell_of(state.positions[:, 0])[:, 0])
    # it shuttles between the two cells nearest the trash as the crow flies, never leaving
    assert np.isin(np.array(rows), [4, 5]).all()


def test_greedy_two_cleaners_never_pick_the_same_cell() -> None:
    state = make_state(np.ones((3, 5)), [(1, 1), (1, 3)], 0, 2, n_envs=200)
    put_trash(state, (1, 2))
    actions = GreedyPolicy(seed=0).act(state)
    targets = apply_moves(state.moves, state.positions, actions)
    assert (targets[:, 0] != targets[:, 1]).all()
    # cleaners decide by id, so the first one takes the trash
    np.testing.assert_array_equal(targets[:, 0], state.grid.flat_of(np.array((1, 2))))


def test_greedy_scores_distance_from_each_move_and_the_authors_code_from_the_agent() -> None:
    """Known trash 5 cells to the scout's west and 4 + 4 to its south-east: the west one is
    the nearer to the scout (5 < 5.66), but the south-east move ends nearer trash (2.83 < 3).
    ``-d(p)`` takes that move; the authors' code heads for the trash nearest the scout."""
    state = make_state(np.ones((12, 14)), [(3, 6)], 1, 0, n_envs=10)
    cover(state, np.ones((12, 14), bool))  # nothing left to explore: only the distance counts
    put_trash(state, (3, 1))
    put_trash(state, (7, 10))
    np.testing.assert_array_equal(GreedyPolicy(seed=0).act(state)[:, 0], 1)  # +row, +col
    authors = make_policy("greedy_authors_code", seed=0)
    np.testing.assert_array_equal(authors.act(state)[:, 0], 6)  # -col
    with pytest.raises(ValueError, match="trash_target must be one of"):
        GreedyPolicy(trash_target="nearest")


# -- PSO -------------------------------------------------------------------------------------
def test_pso_moves_toward_known_trash_after_step_75() -> None:
    state = make_state(np.ones((11, 21)), [(5, 2), (8, 2)], 1, 1, n_envs=20, step=100)
    put_trash(state, (5, 15))
    actions = PSOPolicy(seed=0).act(state)
    np.testing.assert_array_equal(actions, 2)


def test_pso_scout_explores_before_step_75() -> None:
    state = make_state(np.ones((11, 21)), [(5, 10)], 1, 0, n_envs=20, step=10)
    region = np.ones((11, 21), bool)
    region[:, 17:] = False
    cover(state, region)
    put_trash(state, (5, 0))  # known trash the other way: ignored while exploring
    np.testing.assert_array_equal(PSOPolicy(seed=0).act(state)[:, 0], 2)


def test_pso_velocity_has_the_move_length() -> None:
    state = make_state(np.ones((11, 21)), [(5, 2), (8, 2)], 1, 1, n_envs=4, step=100)
    put_trash(state, (5, 15))
    policy = PSOPolicy(seed=0)
    policy.act(state)
    np.testing.assert_allclose(np.linalg.norm(policy.velocity, axis=2), [[2.0, 1.0]] * 4)


# -- lawn mower ------------------------------------------------------------------------------
def test_lawn_mower_sweeps_back_and_forth_and_turns_at_walls() -> None:
    state = make_state(np.ones((5, 6)), [(0, 0)], 0, 1, n_envs=3)
    policy = LawnMowerPolicy(seed=0)
    policy.reset(state)
    policy.heading[:] = 2  # along +col; the sweep then advances along +row
    expected = (
        [(0, c) for c in range(1, 6)]
        + [(1, 5), (2, 5)]
        + [(2, c) for c in range(4, -1, -1)]
        + [(3, 0), (4, 0)]
        + [(4, c) for c in range(1, 6)]
    )
    path = []
    for _ in expected:
        advance(state, policy.act(state))
        path.append(state.grid.cell_of(state.positions[:, 0]))
    for cell, expect in zip(path, expected, strict=True):
        np.testing.assert_array_equal(cell, np.tile(expect, (3, 1)))


def test_lawn_mower_headings_are_random_per_episode() -> None:
    state = make_state(np.ones((5, 5)), [(2, 2)], 0, 1, n_envs=200)
    policy = LawnMowerPolicy(seed=1)
    policy.reset(state)
    assert set(np.unique(policy.heading)) == set(range(8))


# -- random walker ---------------------------------------------------------------------------
def test_random_walker_keeps_heading_and_never_reverses_when_it_can_turn() -> None:
    state = make_state(np.ones((7, 9)), [(3, 4)], 0, 1, n_envs=30)
    policy = RandomWalkerPolicy(seed=3)
    previous = None
    turns = 0
    for _ in range(60):
        allowed = state.moves.targets(0, state.positions[:, 0]) >= 0
        action = policy.act(state)[:, 0]
        assert allowed[np.arange(30), action].all()
        if previous is not None:
            still_free = allowed[np.arange(30), previous]
            np.testing.assert_array_equal(action[still_free], previous[still_free])
            blocked = ~still_free
            assert (action[blocked] != (previous[blocked] + 4) % 8).all()
            turns += blocked.sum()
        previous = action
        advance(state, action[:, None])
    assert turns > 0


def test_random_walker_turns_back_in_a_dead_end() -> None:
    mask = np.zeros((2, 4), bool)
    mask[0] = True
    state = make_state(mask, [(0, 0)], 0, 1, n_envs=4)
    policy = RandomWalkerPolicy(seed=0)
    actions = []
    for _ in range(5):
        a = policy.act(state)
        actions.append(a[0, 0])
        advance(state, a)
    assert actions == [2, 2, 2, 6, 6]


# -- every baseline --------------------------------------------------------------------------
@pytest.mark.parametrize("name", BASELINES)
def test_only_allowed_moves_on_the_real_map(name: str) -> None:
    path = ANCHOR_MAPS / "comb_port.csv"
    if not ANCHOR_MAPS.is_dir():
        pytest.skip("needs ../shared/anchor_maps")
    grid = load_grid(path)
    env, actions = rollout(grid, name, policy_seed=7, env_seeds=range(6), steps=80)
    assert (actions != STAY).mean() > 0.95  # agents are rarely boxed in
    for e in range(env.n_envs):
        assert len(set(env.positions[e])) == env.fleet.n


@pytest.mark.parametrize("name", BASELINES)
def test_deterministic_given_seed(name: str) -> None:
    grid = synthetic_grid()
    _, first = rollout(grid, name, policy_seed=5, env_seeds=[3, 4, 5], steps=40)
    _, second = rollout(grid, name, policy_seed=5, env_seeds=[3, 4, 5], steps=40)
    np.testing.assert_array_equal(first, second)


@pytest.mark.parametrize("name", BASELINES)
def test_policy_randomness_never_changes_the_world(name: str) -> None:
    grid = synthetic_grid()
    worlds = []
    for policy_seed in (1, 2):
        env = CleanupEnv(grid, n_envs=3, with_rewards=False)
        env.reset([10, 11, 12])
        initial = env.truth_counts().copy()
        policy = make_policy(name, seed=policy_seed)
        for _ in range(5):
            env.step(policy.act(env.state))
        worlds.append((initial, env.trash.total.copy(), env.trash.wind.copy()))
    (a, ka, wa), (b, kb, wb) = worlds
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(ka, kb)
    np.testing.assert_array_equal(wa, wb)


@pytest.mark.parametrize("name", BASELINES)
def test_large_fleet(name: str) -> None:
    grid = Grid(mask=synthetic_grid().mask)  # no deployment zone: starts anywhere on water
    config = WorldConfig(n_scouts=10, n_cleaners=10)
    env = CleanupEnv(grid, config, n_envs=2, with_rewards=False)
    env.reset([0, 1])
    policy = make_policy(name, seed=0)
    for _ in range(10):
        actions = policy.act(env.state)
        np.testing.assert_array_equal(env.step(actions).actions, actions)
    assert all(len(set(env.positions[e])) == 20 for e in range(2))


@pytest.mark.parametrize("name", ["pso", "lawn_mower", "random_walker"])
def test_lazy_init_and_reset_of_a_subset(name: str) -> None:
    grid = synthetic_grid()
    env = CleanupEnv(grid, n_envs=3, with_rewards=False)
    env.reset([0, 1, 2])
    policy = make_policy(name, seed=0)
    for _ in range(10):  # first use without reset
        env.step(policy.act(env.state))
    memory = {"pso": "velocity", "lawn_mower": "mode", "random_walker": "heading"}[name]
    before = getattr(policy, memory).copy()
    env.reset([7], envs=[1])
    policy.reset(env.state, envs=np.array([1]))
    after = getattr(policy, memory)
    np.testing.assert_array_equal(after[[0, 2]], before[[0, 2]])
    fresh = {"pso": 0.0, "lawn_mower": FORWARD, "random_walker": -1}[name]
    assert (after[1] == fresh).all()
    env.step(policy.act(env.state))


def test_action_convention() -> None:
    # the tests above read action 2 as +col and 0 as +row
    np.testing.assert_array_equal(ACTION_DELTAS[[0, 2, 4, 6]], [(1, 0), (0, 1), (-1, 0), (0, -1)])


def test_team_policies_mix_two_policies_without_conflicts():
    """Scouts on PSO, cleaners on Greedy: every move allowed, no shared node, no swap."""
    from policies.teams import TeamPolicies
    from sim import CLEANER, SCOUT
    from tests.conftest import anchor_grid

    grid = anchor_grid("comb_port.csv")
    env = CleanupEnv(grid, n_envs=8)
    env.reset(np.arange(8))
    policy = TeamPolicies({SCOUT: make_policy("pso", seed=1), CLEANER: make_policy("greedy", seed=2)})
    policy.reset(env.state)
    assert policy.name == "cleaner=greedy,scout=pso"
    for _ in range(60):
        actions = policy.act(env.state)
        result = env.step(actions)
        np.testing.assert_array_equal(result.actions, actions)  # the world refused nothing
        assert all(len(set(row)) == len(row) for row in env.positions.tolist())


@pytest.mark.parametrize("name", [*BASELINES, "random"])
def test_an_episodes_draws_follow_it_not_its_row_or_batch(name: str) -> None:
    """Episode 5 sails the same when stepped with 3 and 4, or as the first of another batch."""
    grid = synthetic_grid()
    _, alone = rollout(grid, name, policy_seed=2, env_seeds=[5], steps=30)
    _, batched = rollout(grid, name, policy_seed=2, env_seeds=[3, 4, 5], steps=30)
    _, shuffled = rollout(grid, name, policy_seed=2, env_seeds=[5, 9, 3, 8], steps=30)
    np.testing.assert_array_equal(batched[:, 2], alone[:, 0])
    np.testing.assert_array_equal(shuffled[:, 0], alone[:, 0])
    np.testing.assert_array_equal(shuffled[:, 2], batched[:, 0])  # episode 3 too


@pytest.mark.parametrize("name", [*BASELINES, "random"])
def test_reset_restarts_an_episodes_stream(name: str) -> None:
    """The same policy object replays an episode reset from the same seed move for move."""
    grid = synthetic_grid()
    env = CleanupEnv(grid, n_envs=2, with_rewards=False)
    policy = make_policy(name, seed=1)
    runs = []
    for _ in range(2):
        env.reset([3, 4])
        policy.reset(env.state)
        runs.append(np.array([env.step(policy.act(env.state)).actions for _ in range(25)]))
    np.testing.assert_array_equal(runs[0], runs[1])
    env.reset([4], envs=[0])  # one row restarted with another episode: it sails as episode 4
    policy.reset(env.state, envs=np.array([0]))
    replay = np.array([env.step(policy.act(env.state)).actions for _ in range(25)])
    np.testing.assert_array_equal(replay[:, 0], runs[0][:, 1])


def test_without_episode_keys_a_policy_draws_from_its_one_generator() -> None:
    """The field planner's state carries no episode keys: the policy's ``rng`` is used."""
    from policies.base import EpisodeStreams

    mask = np.ones((6, 6), bool)
    state = make_state(mask, [(0, 0), (5, 5)], 1, 1, n_envs=2)
    policy = make_policy("random", seed=3)
    assert not isinstance(policy.random_source(state), EpisodeStreams)
    first = policy.act(state)
    again = make_policy("random", seed=3).act(state)
    np.testing.assert_array_equal(first, again)
    keyed = FleetState(**{**state.__dict__, "episode_keys": np.array([11, 12])})
    assert isinstance(policy.random_source(keyed), EpisodeStreams)
