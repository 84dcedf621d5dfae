"""The loop escape (policies/escape.py): a looping agent sails around a pier to what it was
trapped behind; an agent that is not looping keeps its policy's scores."""

from __future__ import annotations

import numpy as np
import pytest

from policies.escape import LoopEscape
from sim import FleetState, Grid, SharedBelief, WorldConfig
from sim.moves import MoveTables, apply_moves, pick_best

# a 9 x 9 basin with a pier down column 4 from the north shore to row 6: the only way from
# the west half to the east half is round its end, through rows 7-8
PIER = np.ones((9, 9), bool)
PIER[0:7, 4] = False
TRASH = (1, 5)  # just across the pier from the cleaner


def cleaner_state(cell: tuple[int, int] = (1, 3), n_envs: int = 1) -> FleetState:
    """One scout (parked in the far corner) and one cleaner; the model knows one item at TRASH
    and all the water is covered."""
    grid = Grid(mask=PIER, name="pier")
    fleet = WorldConfig(n_scouts=1, n_cleaners=1).fleet()
    positions = np.tile(grid.flat_of(np.array([(8, 0), cell])), (n_envs, 1))
    belief = SharedBelief(grid, fleet, n_envs)
    belief.reset(np.arange(n_envs))
    belief.model[:, grid.flat_of(np.array(TRASH))] = 1
    belief.coverage[:, grid.water_flat] = True
    belief.covered_count[:] = grid.water_flat.size
    return FleetState(grid, fleet, MoveTables(grid, fleet), positions, belief, np.zeros(n_envs, np.int64))


def land_blind_scores(state: FleetState) -> np.ndarray:
    """Minus the straight-line distance from each move's target to the known trash: the
    scores that trap a vehicle behind a pier (Greedy's d(p), docs/world.md)."""
    n_envs, n_agents = state.positions.shape
    targets = state.moves.targets_or_here(state.positions)
    distance = state.belief.known_trash_distance(targets.reshape(n_envs, -1))
    return -distance.reshape(n_envs, n_agents, -1)


def sail(state: FleetState, escape: LoopEscape | None, steps: int) -> list[int]:
    """The cleaner's cells over ``steps`` decisions on the trapping scores (the trail follows
    the moves; the model keeps its item, nobody collects)."""
    rng = np.random.default_rng(0)
    path = []
    for _ in range(steps):
        scores = land_blind_scores(state)
        if escape is not None:
            scores = escape.scores(state, scores)
        actions = state.decide(lambda agent, allowed, _t, s=scores: pick_best(s[:, agent], allowed, rng))
        state.positions = apply_moves(state.moves, state.positions, actions)
        state.belief.trail[:, :, :-1] = state.belief.trail[:, :, 1:]
        state.belief.trail[:, :, -1] = state.positions
        state.step = state.step + 1
        path.append(int(state.positions[0, 1]))
    return path


def test_a_cleaner_trapped_behind_a_pier_loops_and_the_escape_sails_it_round_to_the_trash() -> None:
    trash = int(Grid(mask=PIER).flat_of(np.array(TRASH)))
    trapped = sail(cleaner_state(), None, 40)
    assert trash not in trapped
    assert len(set(trapped[-10:])) <= 3  # shuttling on the west side of the pier

    escaped = sail(cleaner_state(), LoopEscape(), 40)
    assert trash in escaped
    first_loop = 9  # the trail fills with the loop's cells before the escape can see one
    assert escaped.index(trash) < first_loop + 16  # round the pier's end: about 13 moves


def test_an_agent_that_is_not_looping_keeps_its_policys_scores() -> None:
    state = cleaner_state()
    state.belief.trail[0, 1] = np.arange(10) + 20  # ten different cells
    scores = land_blind_scores(state)
    np.testing.assert_array_equal(LoopEscape().scores(state, scores), scores)


def looping_state(cell: tuple[int, int], n_envs: int = 1) -> FleetState:
    state = cleaner_state(cell, n_envs)
    here = state.positions[0, 1]
    state.belief.trail[:, 1] = np.where(np.arange(10) % 2, here, here + 1)  # two cells in turn
    state.belief.trail[:, 0] = np.arange(10)  # the scout roams
    return state


def test_an_escape_ends_where_its_goal_is_and_only_the_looping_agent_is_steered() -> None:
    state = looping_state((2, 5))  # one move south of the trash
    escape = LoopEscape()
    scores = land_blind_scores(state) * 0.0  # the policy is indifferent
    steered = escape.scores(state, scores)
    np.testing.assert_array_equal(steered[0, 0], scores[0, 0])  # the scout is not looping
    assert np.argmax(steered[0, 1]) == 4  # north (-row), onto the trash
    assert escape.steps_left[0, 1] == escape.max_steps - 1
    state.positions[0, 1] = state.grid.flat_of(np.array(TRASH))
    np.testing.assert_array_equal(escape.scores(state, scores), scores)  # arrived: own scores
    assert escape.steps_left[0, 1] == 0


def test_an_escape_does_not_outlive_its_episode() -> None:
    state = looping_state((2, 1), n_envs=2)
    escape = LoopEscape()
    escape.scores(state, land_blind_scores(state))
    assert (escape.steps_left[:, 1] > 0).all()
    state.step = np.array([5, 0])  # row 1 holds a new episode now
    state.belief.trail[1, 1] = np.arange(10) + 20
    escape.scores(state, land_blind_scores(state))
    assert escape.steps_left[0, 1] > 0 and escape.steps_left[1, 1] == 0


def test_escape_settings_are_checked() -> None:
    with pytest.raises(ValueError, match="max_distinct and max_steps must be >= 1"):
        LoopEscape(max_distinct=0)
