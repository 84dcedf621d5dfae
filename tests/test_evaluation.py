"""The evaluation protocol: shared initial conditions, curves, CI, JSON, held values."""

from __future__ import annotations

import json

import numpy as np
import pytest

from policies.base import Policy
from policies.evaluation import (
    EVAL_SEED_BASE,
    EvalResult,
    evaluate,
    evaluation_seeds,
    is_evaluation_seed,
    paper_rows,
)
from policies.registry import make_policy
from sim import STAY, CleanupEnv, FleetState, Grid, WorldConfig
from sim.initial_conditions import authors_initial_conditions


def harbour() -> Grid:
    """A small hand-made port: a basin with a pier, deployment cells on the left."""
    mask = np.ones((10, 12), bool)
    mask[0, :] = mask[-1, :] = mask[:, 0] = mask[:, -1] = False
    mask[3:7, 6] = False  # a pier
    return Grid(mask, name="tiny_port", deploy_cells=[(2, 1), (4, 1), (6, 1), (8, 1)])


SHORT = WorldConfig.preset("paper", episode_length=12)


class FirstAllowed(Policy):
    """Deterministic: the lowest-numbered allowed move (draws no random numbers)."""

    name = "first_allowed"

    def act(self, state: FleetState) -> np.ndarray:
        return state.decide(lambda _a, ok, _t: np.where(ok.any(axis=1), ok.argmax(axis=1), STAY))


def test_two_policies_get_identical_initial_conditions() -> None:
    grid = harbour()
    a = evaluate(grid, "random", episodes=6, seed=5, config=SHORT)
    b = evaluate(grid, FirstAllowed, episodes=6, seed=5, config=SHORT, batch=4)
    assert np.array_equal(a.seeds, b.seeds)
    assert np.array_equal(a.totals, b.totals)
    assert np.array_equal(a.starts, b.starts)
    assert np.array_equal(a.paths[0], b.paths[0])
    assert a.policy == "random" and b.policy == "first_allowed"
    # the items themselves: two worlds reset from the evaluation seeds hold the same trash
    envs = [CleanupEnv(grid, SHORT, n_envs=6, with_rewards=False) for _ in range(2)]
    for env in envs:
        env.reset(evaluation_seeds(5, 6))
    assert np.array_equal(envs[0].trash.total, a.totals)
    assert np.array_equal(envs[0].trash.alive, envs[1].trash.alive)
    assert np.array_equal(envs[0].trash.pos, envs[1].trash.pos)
    assert np.array_equal(envs[0].positions, a.starts)


def test_evaluation_seeds_are_fixed_and_outside_the_training_range() -> None:
    seeds = evaluation_seeds(3, 100)
    assert seeds[0] == EVAL_SEED_BASE + 3_000_000 and seeds[-1] == seeds[0] + 99
    assert np.array_equal(seeds, evaluation_seeds(3, 100))
    assert is_evaluation_seed(seeds).all()
    assert not is_evaluation_seed(np.arange(1000)).any()
    assert not set(evaluation_seeds(4, 100)) & set(seeds)
    with pytest.raises(ValueError):
        evaluation_seeds(-1, 10)


def test_result_shapes_and_json_round_trip(tmp_path) -> None:
    result = evaluate(harbour(), "random", episodes=5, seed=1, config=SHORT, unbatched_episodes=1)
    steps = SHORT.episode_length
    for curve in (result.ptc, result.mse_paper, result.mse_plain):
        assert curve.shape == (5, steps + 1)
    assert result.ptc[:, 0].max() == 0.0
    assert result.paths.shape == (steps + 1, 4)
    assert result.final_truth.shape == (10, 12)
    assert result.ms_per_decision > 0 and result.ms_per_decision_unbatched > 0
    data = json.loads(result.to_json(tmp_path / "r.json"))
    assert json.loads((tmp_path / "r.json").read_text()) == data
    assert np.asarray(data["ptc"]).shape == (5, steps + 1)
    assert np.asarray(data["mse_paper"]).shape == (5, steps + 1)
    assert np.asarray(data["mse_plain"]).shape == (5, steps + 1)
    assert data["totals"] == result.totals.tolist() and len(data["seeds"]) == 5
    assert data["row"]["ptc"] == pytest.approx(result.ptc[:, -1].mean())
    back = EvalResult.from_dict(data)
    assert np.array_equal(back.mse_plain, result.mse_plain)
    assert np.array_equal(back.paths, result.paths)


def test_row_uses_the_paper_ci_formula() -> None:
    finals = np.array([10.0, 20.0, 30.0, 40.0])
    curve = np.stack([np.zeros(4), finals], axis=1)
    result = EvalResult(
        policy="known", map_name="m", seed=0, seeds=np.arange(4), totals=np.full(4, 10),
        starts=np.zeros((4, 1), int), ptc=curve, mse_paper=curve / 1000, mse_plain=curve / 10,
        steps_to_done=np.full(4, -1), ms_per_decision=0.5, batch=4, wall_s=1.0,
        recorded_episode=0, paths=np.zeros((2, 1), int), final_truth=np.zeros((2, 2), int),
        teams=np.ones(1, int),
    )  # fmt: skip
    row = result.row()
    ci = 1.96 * np.sqrt(125.0) / 2.0  # population std of 10..40 is sqrt(125)
    assert row["ptc"] == pytest.approx(25.0) and row["ptc_ci"] == pytest.approx(ci)
    assert row["mse_paper_ci"] == pytest.approx(ci / 1000)
    assert row["mse_plain"] == pytest.approx(2.5)


def test_curves_hold_their_last_value_once_all_trash_is_collected() -> None:
    mask = np.zeros((3, 6), bool)
    mask[1, :] = True  # one strip of water: the lone cleaner must run over the item
    grid = Grid(mask, name="strip")
    calm = WorldConfig.preset(
        "paper", n_scouts=0, n_cleaners=1, trash_mean=1, trash_std=0, wind_row=(0, 0),
        wind_col=(0, 0), fluctuation=0, episode_length=80,
    )  # fmt: skip
    result = evaluate(grid, "random", episodes=4, seed=0, config=calm)
    assert (result.totals == 1).all()
    assert (result.steps_to_done > 0).all(), "a random walk on 6 cells finds the item"
    for e, done in enumerate(result.steps_to_done):
        for curve in (result.ptc, result.mse_paper, result.mse_plain):
            assert (curve[e, done:] == curve[e, done]).all()
        assert result.ptc[e, done] == 100.0 and result.ptc[e, done - 1] == 0.0
    done0 = result.steps_to_done[0]
    assert (result.paths[done0:] == result.paths[done0]).all()  # the env kept moving; we did not


def test_unknown_policy_and_paper_rows() -> None:
    with pytest.raises(ValueError, match="unknown policy"):
        evaluate(harbour(), "no_such_policy", episodes=1, config=SHORT)
    assert {r["algorithm"] for r in paper_rows("scenario_A")} >= {"Greedy", "PSO", "DDDQL"}
    assert paper_rows("tiny_port") == []


# -- results do not depend on --batch ---------------------------------------------------------
def _dddql_factory():
    from policies.dddql.policy import CheckpointPolicyFactory

    return CheckpointPolicyFactory("scenario_A_greedy-guided")  # plays on any grid


@pytest.mark.parametrize("name", ["greedy", "pso", "lawn_mower", "random_walker", "random", "dddql"])
def test_every_episode_is_the_same_at_any_batch(name: str) -> None:
    """Each episode's policy randomness is its own stream: batch 1, 7 and 100 (here: all 9
    episodes at once) give identical per-episode rows, the recorded episode's path included."""
    policy = _dddql_factory() if name == "dddql" else name
    results = [
        evaluate(harbour(), policy, episodes=9, seed=4, config=SHORT, batch=batch, record_episode=8)
        for batch in (1, 7, 100)
    ]
    assert [r.batch for r in results] == [1, 7, 9]
    first = results[0]
    for other in results[1:]:
        for curve in ("ptc", "mse_paper", "mse_plain"):
            np.testing.assert_array_equal(getattr(other, curve), getattr(first, curve))
        np.testing.assert_array_equal(other.steps_to_done, first.steps_to_done)
        np.testing.assert_array_equal(other.starts, first.starts)
        np.testing.assert_array_equal(other.paths, first.paths)
        np.testing.assert_array_equal(other.final_truth, first.final_truth)
    if name != "dddql":  # the random parts do act: episodes do not all sail alike
        assert len({tuple(p) for p in first.ptc.round(6)}) > 1 or first.ptc[:, -1].max() > 0


def test_a_policy_seed_still_changes_the_streams() -> None:
    a = evaluate(harbour(), "random", episodes=4, seed=4, config=SHORT)
    b = evaluate(harbour(), lambda _seed: make_policy("random", seed=99), episodes=4, seed=4, config=SHORT)
    assert np.array_equal(a.starts, b.starts)  # the same worlds
    assert not np.array_equal(a.paths, b.paths)  # sailed with other draws


# -- the authors' episodes (episodes_from="authors") ------------------------------------------
def test_the_authors_episodes_are_the_same_at_any_batch_and_for_every_policy() -> None:
    """The paper's own worlds are drawn once per evaluation, so batching and the policy do not
    change them; the fluctuations still come from each episode's world seed."""
    runs = [evaluate(harbour(), "greedy", episodes=9, seed=4, config=SHORT, batch=batch,
                     episodes_from="authors") for batch in (1, 7, 100)]
    for other in runs[1:]:
        np.testing.assert_array_equal(other.ptc, runs[0].ptc)
        np.testing.assert_array_equal(other.mse_paper, runs[0].mse_paper)
    drawn = authors_initial_conditions(harbour(), SHORT, 4, seed=4, episodes=9)
    np.testing.assert_array_equal(runs[0].starts, [ic.starts for ic in drawn])
    np.testing.assert_array_equal(runs[0].totals, [len(ic.items) for ic in drawn])
    other_policy = evaluate(harbour(), FirstAllowed, episodes=9, seed=4, config=SHORT,
                            episodes_from="authors")
    np.testing.assert_array_equal(other_policy.starts, runs[0].starts)
    ours = evaluate(harbour(), "greedy", episodes=9, seed=4, config=SHORT)
    assert not np.array_equal(ours.totals, runs[0].totals)  # other worlds than our own draw
    assert runs[0].episodes_from == "authors" and ours.episodes_from == "ours"
    assert EvalResult.from_dict(json.loads(runs[0].to_json())).episodes_from == "authors"
    with pytest.raises(ValueError, match="episodes_from must be one of"):
        evaluate(harbour(), "greedy", episodes=2, config=SHORT, episodes_from="paper")


def test_the_authors_episodes_draw_each_quantity_from_its_own_stream() -> None:
    """The authors' layout: one ``default_rng(seed)`` per quantity, carried on from episode to
    episode; so a longer evaluation starts with the same worlds. Their environment draws one
    world when it is built and never runs it, so episode 0's wind is the second pair of draws
    of its own generator and its start cells the second choice, whatever K is."""
    grid = harbour()
    ten = authors_initial_conditions(grid, SHORT, 4, seed=3, episodes=10)
    five = authors_initial_conditions(grid, SHORT, 4, seed=3, episodes=5)
    for a, b in zip(five, ten[:5], strict=True):
        np.testing.assert_array_equal(a.items, b.items)
        np.testing.assert_array_equal(a.starts, b.starts)
    wind = np.random.default_rng(seed=3)
    built = [wind.uniform(0.01, 0.10), wind.uniform(-0.10, 0.10)]
    np.testing.assert_array_equal(ten[0].wind, [wind.uniform(0.01, 0.10), wind.uniform(-0.10, 0.10)])
    assert not np.array_equal(ten[0].wind, built)
    deploy = grid.flat_of(np.array(sorted(map(tuple, grid.deploy_cells))))
    starts = np.random.default_rng(seed=3)
    starts.choice(4, 4, replace=False)
    np.testing.assert_array_equal(ten[0].starts, deploy[starts.choice(4, 4, replace=False)])
    assert len({len(ic.items) for ic in ten}) > 1 and len({tuple(ic.source) for ic in ten}) > 1
    for ic in ten:
        assert grid.mask[tuple(ic.source)] and len(set(ic.starts.tolist())) == 4


# -- the authors' reset rule (preset authors_code) --------------------------------------------
def test_authors_code_preset_from_the_eval_command_line() -> None:
    from planner import cli

    parser = cli.build_parser()
    for spelling in ("authors-code", "authors_code"):
        args = parser.parse_args(["eval", "--map", "m.csv", "--preset", spelling])
        assert cli.world_config(args) == WorldConfig.preset("authors_code")
    default = cli.world_config(parser.parse_args(["eval", "--map", "m.csv"]))
    assert default.cover_at_reset and default == WorldConfig.preset("paper")
    args = parser.parse_args(["eval", "--map", "m.csv", "--set", "cover_at_reset=false",
                              "--set", "hop_over_land=true"])
    assert cli.world_config(args) == WorldConfig.preset("authors_code")


@pytest.mark.parametrize("episodes_from", ["ours", "authors"])
@pytest.mark.parametrize(
    ("map_name", "paper_ptc"), [("acoruna_port.csv", 93.56), ("comb_port.csv", 72.11)]
)
def test_greedy_matches_the_paper_with_the_authors_reset_rule(
    map_name: str, paper_ptc: float, episodes_from: str
) -> None:
    """The paper's protocol (100 episodes, seed 3) under the authors' code's reset rule, on our
    episodes and on the authors' own: our Greedy's PTC is the paper's within our 95% CI (the
    fluctuation and tie-breaking streams alone move a 100-episode mean by 1-2 points, so a
    tighter bound would test the draws); on the open Scenario A the rule itself is worth
    several points on the same episodes (~2 s an evaluation)."""
    from .conftest import anchor_grid

    grid = anchor_grid(map_name)
    authors = evaluate(grid, "greedy", episodes=100, seed=3, config=WorldConfig.preset("authors_code"),
                       episodes_from=episodes_from)
    row = authors.row()
    assert abs(row["ptc"] - paper_ptc) < row["ptc_ci"], row
    if map_name == "acoruna_port.csv" and episodes_from == "ours":
        spec = evaluate(grid, "greedy", episodes=100, seed=3, config=WorldConfig.preset("paper"))
        np.testing.assert_array_equal(spec.totals, authors.totals)
        assert row["ptc"] > spec.row()["ptc"] + 2.0


@pytest.mark.parametrize(
    ("map_name", "paper_ptc"), [("acoruna_port.csv", 93.56), ("comb_port.csv", 72.11)]
)
def test_the_authors_code_reproduces_the_paper_s_greedy_row_within_a_point(
    map_name: str, paper_ptc: float
) -> None:
    """The authors' code as far as it can be copied without its shared random stream: their
    reset rule and scout hops (preset authors_code), their Greedy's distance term
    (greedy_authors_code) and their 100 worlds of seed 3. One draw of our fluctuations and
    ties lands within a point of the table; so does the mean of 32 draws
    (benchmarks/paper_worlds.py: A 94.28, B 72.33)."""
    from .conftest import anchor_grid

    row = evaluate(anchor_grid(map_name), "greedy_authors_code", episodes=100, seed=3,
                   config=WorldConfig.preset("authors_code"), episodes_from="authors").row()
    assert abs(row["ptc"] - paper_ptc) < 1.0, row


def test_the_suite_pairs_each_map_s_episodes_with_the_baseline_s() -> None:
    from policies.suite import SuiteMap, format_suite, group_summary, run_suite
    from sim.harbour import HarbourSpec, generate_harbour

    small = generate_harbour(5, HarbourSpec(height=30, width=30), name="small")
    maps = [SuiteMap("heldout", harbour()), SuiteMap("heldout", small),
            SuiteMap("paper", harbour())]
    config = WorldConfig(episode_length=25)
    rows = run_suite(maps, "random_walker", episodes=6, config=config)
    for row in rows:
        np.testing.assert_array_equal(row.policy.seeds, row.baseline.seeds)  # same episodes
        np.testing.assert_array_equal(row.policy.totals, row.baseline.totals)
        assert row.baseline.policy == "greedy"
        np.testing.assert_allclose(row.differences,
                                   row.policy.final("ptc") - row.baseline.final("ptc"))
    held = group_summary(rows, "heldout")
    assert held is not None and held["maps"] == 2
    per_map = [float(r.differences.mean()) for r in rows[:2]]
    assert held["difference"] == pytest.approx(np.mean(per_map))
    assert held["worst_map_difference"] == pytest.approx(min(per_map))
    assert group_summary(rows, "sites") is None
    text = format_suite(rows)
    assert "small" in text and "heldout: 2 maps" in text and "paper: 1 maps" in text


def test_the_suite_command_names_its_maps_and_refuses_what_it_cannot_compare(capsys) -> None:
    from pathlib import Path

    from planner import cli
    from planner.cli.evaluate import suite_maps
    from sim.harbour import HELDOUT_SEEDS

    maps = suite_maps(Path("/nonexistent"))
    assert [m.grid.name for m in maps if m.group == "heldout"] == [
        f"harbour-{s}" for s in HELDOUT_SEEDS]
    assert not [m for m in maps if m.group == "paper"]  # their folder is absent: skipped
    assert {m.grid.name for m in maps if m.group == "sites"} == {"antibes-port-vauban",
                                                                "plymouth-sound"}
    for argv, says in ((["--policy", "all"], "one policy"),
                       (["--map", "m.csv"], "not both"),
                       (["--checkpoint", "a", "--checkpoint", "b"], "one --checkpoint")):
        assert cli.main(["eval", "--suite", "heldout", *argv, "--no-progress"]) == 2
        assert says in capsys.readouterr().err
