"""DDDQL parts: sum tree, double-DQN target, masking, features, checkpoints, a tiny training run."""

from __future__ import annotations

import dataclasses
import heapq
import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.stats import chisquare

from policies.dddql.checkpoint import (
    CheckpointError,
    FleetCheckpoint,
    load_checkpoint,
    resolve_checkpoint,
    save_checkpoint,
    shipped_checkpoints,
)
from policies.dddql.features import SCALAR_SETS, WINDOW, build_features
from policies.dddql.network import DuelingQNet, masked_argmax
from policies.dddql.policy import DDDQLPolicy
from policies.dddql.replay import PrioritizedReplay, SumTree
from policies.dddql.train import Trainer, double_dqn_target
from policies.dddql.train_config import TrainConfig
from sim import CleanupEnv, WorldConfig, load_grid
from sim.moves import pick_random

from .conftest import grid_from_text

ROOM = """
##############
#............#
#............#
#....##......#
#....##......#
#............#
#............#
##############
"""
ROOM_DEPLOY = [(1, 1), (2, 1), (5, 1), (6, 1)]
ROOM_WORLD = {"episode_length": 40, "trash_mean": 10, "trash_std": 2, "source_variance": 4}


def test_sum_tree_samples_in_proportion_to_priority():
    tree = SumTree(10)
    priority = np.array([1, 2, 3, 4, 0, 10, 0.5, 0.5, 7, 2], float)
    tree.update(np.arange(10), priority)
    assert tree.total == pytest.approx(priority.sum())
    rng = np.random.default_rng(0)
    leaves = tree.find(rng.uniform(0, tree.total, 200_000))
    counts = np.bincount(leaves, minlength=10)
    assert counts[4] == 0
    expected = priority / priority.sum() * len(leaves)
    keep = expected > 0
    assert chisquare(counts[keep], expected[keep]).pvalue > 1e-3


def test_sum_tree_updates_keep_every_partial_sum():
    tree = SumTree(5)
    tree.update(np.arange(5), np.ones(5))
    tree.update(np.array([2, 2, 4]), np.array([9.0, 3.0, 0.0]))  # last write wins
    assert tree.total == pytest.approx(1 + 1 + 3 + 1 + 0)
    assert tree.find(np.array([0.5, 1.5, 2.1, 4.9, 5.5])).tolist() == [0, 1, 2, 2, 3]


def test_replay_gives_new_items_max_priority_and_importance_weights():
    replay = PrioritizedReplay(capacity=8, alpha=1.0)
    views = np.zeros((4, 18, WINDOW, WINDOW), np.uint8)
    ids = replay.add_states(views, np.zeros((4, 4)), np.ones((4, 8), bool))
    replay.add(ids[:2], np.array([0, 1]), np.array([1.0, 2.0]), np.array([False, True]), ids[2:])
    replay.update_priorities(np.array([0]), np.array([5.0]))
    replay.add(ids[:1], np.array([3]), np.array([0.0]), np.array([False]), ids[1:2])
    assert replay.tree.leaves(np.array([2]))[0] == pytest.approx(replay.max_priority)
    batch = replay.sample(64, beta=1.0)
    assert set(batch["index"]) <= {0, 1, 2}
    assert batch["weight"].max() == pytest.approx(1.0)
    low = batch["weight"][batch["index"] == 1]
    assert low.size and (low == 1.0).all()  # the rarest item gets the largest weight


def test_double_dqn_target_on_a_hand_made_batch():
    reward = torch.tensor([1.0, 2.0, 3.0])
    done = torch.tensor([False, True, False])
    online = torch.tensor([[0.0, 5.0, 1.0], [1.0, 0.0, 0.0], [9.0, 1.0, 2.0]])
    target = torch.tensor([[10.0, 20.0, 30.0], [7.0, 7.0, 7.0], [40.0, 50.0, 60.0]])
    valid = torch.tensor([[True, True, True], [True, True, True], [False, True, True]])
    y = double_dqn_target(reward, done, online, target, valid, gamma=0.5)
    # row 0: online argmax 1 -> target 20; row 1: done; row 2: action 0 masked -> argmax 2 -> 60
    assert y.tolist() == [1 + 0.5 * 20, 2.0, 3 + 0.5 * 60]


def test_n_step_returns_stop_at_the_episode_end():
    from policies.dddql.train import n_step_returns

    rewards = np.array([[[1.0], [1.0]], [[2.0], [2.0]], [[4.0], [4.0]]])  # (n=3, E=2, A=1)
    done = np.array([[False, False], [False, True], [False, False]])  # env 1 ends at step 1
    returns, ended = n_step_returns(rewards, done, gamma=0.5)
    assert returns[:, 0].tolist() == [1 + 0.5 * 2 + 0.25 * 4, 1 + 0.5 * 2]
    assert ended.tolist() == [False, True]
    one_step, one_ended = n_step_returns(rewards[:1], done[:1], gamma=0.5)
    assert one_step[:, 0].tolist() == [1.0, 1.0] and not one_ended.any()


def test_masked_argmax_never_picks_an_invalid_move():
    q = torch.tensor([[9.0, 1.0, 2.0], [0.0, 0.0, 3.0]])
    valid = torch.tensor([[False, True, True], [True, True, False]])
    assert masked_argmax(q, valid).tolist() == [2, 0]


def room_grid():
    return grid_from_text(ROOM, deploy=ROOM_DEPLOY, name="room")


def test_features_see_the_observation_around_the_agent(scenario_b):
    env = CleanupEnv(scenario_b, n_envs=2)
    env.reset([3, 4])
    rng = np.random.default_rng(0)
    for _ in range(15):
        env.step(env.state.decide(lambda _a, allowed, _t: pick_random(allowed, rng)))
    features = build_features(env.state, 150)
    dense = env.observe().dense()
    h, w = scenario_b.shape
    for e, agent in ((0, 0), (1, 3)):
        r, c = divmod(int(env.positions[e, agent]), w)
        crop = np.zeros((6, WINDOW, WINDOW))
        half = WINDOW // 2
        for i in range(WINDOW):
            for j in range(WINDOW):
                rr, cc = r + i - half, c + j - half
                if 0 <= rr < h and 0 <= cc < w:
                    crop[:, i, j] = dense[e, agent, :, rr, cc]
        decoded = (features.views[e, agent, :6].astype(float) / 255) ** 2
        np.testing.assert_allclose(decoded, crop, atol=0.004)
    assert features.valid.shape == (2, 4, 8)


def test_features_work_on_any_grid_size():
    grid = room_grid()
    env = CleanupEnv(grid, WorldConfig(**ROOM_WORLD), n_envs=3)
    env.reset([0, 1, 2])
    features = build_features(env.state, 40)
    assert features.views.shape == (3, 4, 18, WINDOW, WINDOW)
    q = DuelingQNet()(torch.from_numpy(features.views[:, 0]), torch.from_numpy(features.scalars[:, 0]))
    assert q.shape == (3, 8)


def random_checkpoint(world: WorldConfig, seed: int = 0, scalar_set: str = "base") -> FleetCheckpoint:
    torch.manual_seed(seed)
    nets = {"scout": DuelingQNet(scalar_set=scalar_set), "cleaner": DuelingQNet(scalar_set=scalar_set)}
    return FleetCheckpoint(nets, world, {"note": "untrained"})


def test_move_hints_give_the_distance_to_known_trash_now_and_its_change_per_move(scenario_b):
    """The move-hints scalars, checked against a direct computation of d(p) = land-blind
    distance to the nearest cell whose model count is > 0."""
    env = CleanupEnv(scenario_b, n_envs=3)
    env.reset([21, 22, 23])
    rng = np.random.default_rng(2)
    _, w = scenario_b.shape
    checked = 0
    for _step in range(30):
        env.step(env.state.decide(lambda _a, allowed, _t: pick_random(allowed, rng)))
        features = build_features(env.state, 150, scalar_set="move-hints")
        assert features.scalars.shape == (3, 4, SCALAR_SETS["move-hints"])
        base = build_features(env.state, 150).scalars
        np.testing.assert_array_equal(features.scalars[..., :4], base)
        for e in range(3):
            known = np.flatnonzero(env.state.belief.model[e, :-1] > 0)

            def d(cell: int, known: np.ndarray = known) -> float:
                if known.size == 0:
                    return 0.0
                kr, kc = np.divmod(known, w)
                r, c = divmod(int(cell), w)
                return float(np.sqrt(((kr - r) ** 2 + (kc - c) ** 2).min()))

            for agent in range(4):
                here = env.positions[e, agent]
                hints = features.scalars[e, agent, 4:]
                assert hints[0] == pytest.approx(min(d(here) / 50.0, 1.0), abs=1e-6)
                for move, target in enumerate(env.state.moves.targets(agent, env.positions[e:e + 1, agent])[0]):
                    expected = 0.0 if target < 0 else (d(target) - d(here)) / 2.0
                    assert hints[1 + move] == pytest.approx(expected, abs=1e-5)
                    checked += known.size > 0 and target >= 0
    assert checked > 500  # many of the checks ran with trash known and the move valid
    with pytest.raises(ValueError, match="scalar_set must be one of"):
        build_features(env.state, 150, scalar_set="hints")


def sailing_distances(grid, sources: np.ndarray) -> np.ndarray:
    """Multi-source Dijkstra over water with 8 neighbours (1 straight, sqrt(2) diagonal),
    written out plainly: (H*W,) distance to the nearest source, inf where unreachable."""
    h, w = grid.shape
    dist = np.full(h * w, np.inf)
    heap = [(0.0, int(s)) for s in sources]
    dist[sources] = 0.0
    while heap:
        d, cell = heapq.heappop(heap)
        if d > dist[cell]:
            continue
        r, c = divmod(cell, w)
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                nr, nc = r + dr, c + dc
                if (dr or dc) and 0 <= nr < h and 0 <= nc < w and grid.mask[nr, nc]:
                    nd = d + float(np.hypot(dr, dc))
                    if nd < dist[nr * w + nc]:
                        dist[nr * w + nc] = nd
                        heapq.heappush(heap, (nd, nr * w + nc))
    return dist


def test_path_and_explore_hints_give_sailing_distances_now_and_per_move(scenario_b):
    """The path-hints scalars against a plain Dijkstra from the known items, and the
    explore-hints ones (path hints, then the same to the nearest uncovered water) against one
    from every uncovered water cell; Scenario B's piers make them differ from move hints."""
    env = CleanupEnv(scenario_b, n_envs=2)
    env.reset([31, 32])
    rng = np.random.default_rng(3)
    checked = differs = 0
    for step in range(25):
        env.step(env.state.decide(lambda _a, allowed, _t: pick_random(allowed, rng)))
        if step % 4:
            continue
        features = build_features(env.state, 150, scalar_set="explore-hints")
        assert features.scalars.shape == (2, 4, SCALAR_SETS["explore-hints"])
        path = build_features(env.state, 150, scalar_set="path-hints").scalars
        np.testing.assert_array_equal(features.scalars[..., :13], path)
        land_blind = build_features(env.state, 150, scalar_set="move-hints").scalars
        for e in range(2):
            belief = env.state.belief
            known = np.flatnonzero(belief.model[e, :-1] > 0)
            uncovered = np.flatnonzero(scenario_b.mask_flat & ~belief.coverage[e, :-1])
            for sources, first in ((known, 4), (uncovered, 13)):
                d = sailing_distances(scenario_b, sources) if sources.size else np.zeros(scenario_b.n_cells)
                for agent in range(4):
                    here = env.positions[e, agent]
                    hints = features.scalars[e, agent, first:first + 9]
                    assert hints[0] == pytest.approx(min(d[here] / 50.0, 1.0), rel=2e-3, abs=1e-6)
                    targets = env.state.moves.targets(agent, env.positions[e:e + 1, agent])[0]
                    for move, target in enumerate(targets):
                        expected = 0.0 if target < 0 else (d[target] - d[here]) / 2.0
                        assert hints[1 + move] == pytest.approx(expected, abs=0.06)  # float16 table
                        checked += sources.size > 0 and target >= 0
                    if first == 4:
                        differs += not np.allclose(hints, land_blind[e, agent, 4:], atol=0.06)
    assert checked > 300 and differs > 0


def test_policy_only_takes_allowed_moves_even_when_q_prefers_invalid_ones(scenario_b):
    world = WorldConfig()
    policy = DDDQLPolicy(seed=0, checkpoint=random_checkpoint(world))
    with torch.no_grad():  # make "move 0" (+row) overwhelmingly attractive for every agent
        for net in policy.networks.values():
            net.advantage.bias[0] += 1e6
    env = CleanupEnv(scenario_b, world, n_envs=6)
    env.reset(np.arange(6))
    for _ in range(40):
        actions = policy.act(env.state)
        before = env.positions.copy()
        result = env.step(actions)
        assert (result.actions == actions).all(), "the world had to refuse a policy move"
        assert (env.positions[actions < 0] == before[actions < 0]).all()


@pytest.mark.parametrize("scalar_set", sorted(SCALAR_SETS))
def test_checkpoint_round_trip_gives_identical_actions(tmp_path, scalar_set):
    grid = room_grid()
    world = WorldConfig(**ROOM_WORLD)
    ckpt = random_checkpoint(world, seed=3, scalar_set=scalar_set)
    path = save_checkpoint(tmp_path / "fleet.pt", ckpt.networks, world, {"map": "room"})
    assert path.with_suffix(".json").is_file()
    loaded = load_checkpoint(path)
    assert loaded.world == world and loaded.metadata["map"] == "room"
    assert loaded.networks["cleaner"].config["scalar_set"] == scalar_set
    runs = []
    for source in (ckpt, loaded):
        env = CleanupEnv(grid, world, n_envs=4)
        env.reset([10, 11, 12, 13])
        policy = DDDQLPolicy(seed=5, checkpoint=source)
        taken = []
        for _ in range(20):
            actions = policy.act(env.state)
            env.step(actions)
            taken.append(actions)
        runs.append(np.array(taken))
    np.testing.assert_array_equal(*runs)


def test_broken_checkpoint_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="cannot read checkpoint"):
        load_checkpoint(bad)
    with pytest.raises(ValueError, match="neither a file nor a shipped checkpoint"):
        load_checkpoint(tmp_path / "missing.pt")


@pytest.mark.parametrize("damage", ["no networks", "one team", "networks a list", "no network",
                                    "foreign network key", "wrong weights", "bad world"])
def test_a_checkpoint_of_the_right_format_but_wrong_content_is_a_clear_error(tmp_path, damage):
    """A file that says it is a fleet but is not one (damaged, or written by something else)
    is refused naming the file, whoever loads it (--init, --checkpoint, --policy, a site)."""
    good = torch.load(resolve_checkpoint("generalist"), weights_only=True)
    payload = {
        "no networks": {**good, "networks": {}},
        "one team": {**good, "networks": {"scout": good["networks"]["scout"]}},
        "networks a list": {**good, "networks": [1, 2]},
        "no network": {k: v for k, v in good.items() if k != "network"},
        "foreign network key": {**good, "network": {**good["network"], "evil": 1}},
        "wrong weights": {**good, "networks": {"scout": {"x": torch.zeros(1)}, "cleaner": {}}},
        "bad world": {**good, "world": {"episode_length": -1}},
    }[damage]
    path = tmp_path / "fleet.pt"
    torch.save(payload, path)
    with pytest.raises(CheckpointError, match=re.escape(f"{path}: not a usable trashfleet-dddql/1 checkpoint")):
        load_checkpoint(path)


def validation_ptc(policy, grid, world, episodes=32):
    env = CleanupEnv(grid, world, n_envs=episodes, with_rewards=False)
    env.reset(7 * 10**15 + np.arange(episodes))
    for _ in range(world.episode_length):
        env.step(policy.act(env.state))
    return float(env.ptc.mean())


def test_tiny_training_run_beats_random(tmp_path):
    from policies import make_policy

    grid = room_grid()
    cfg = TrainConfig(
        map="room", variant="plain", out=str(tmp_path / "run"), budget_seconds=45, n_envs=16,
        buffer=20_000, learning_starts=1_000, target_every=200, eval_every_seconds=1e9,
        eval_episodes=16, checkpoint_every_seconds=1e9, save_replay=False, world=ROOM_WORLD,
    )
    result = Trainer(grid, cfg, log=lambda _line: None).run()
    assert result["updates"] > 200
    world = WorldConfig(**ROOM_WORLD)
    trained = validation_ptc(DDDQLPolicy(seed=0, checkpoint=str(tmp_path / "run" / "best.pt")), grid, world)
    random = validation_ptc(make_policy("random", seed=0), grid, world)
    assert trained > random + 15, (trained, random)
    assert (tmp_path / "run" / "log.csv").is_file() and (tmp_path / "run" / "learning_curve.png").is_file()


SHIPPED_FOR_THE_PAPER_MAPS = ("scenario_A_greedy-guided", "scenario_B_greedy-guided")
EVERY_SHIPPED = sorted(set(SHIPPED_FOR_THE_PAPER_MAPS) | set(shipped_checkpoints()))
SHIPPED_METADATA = ("map", "grid", "variant", "fleet", "parameters", "network",
                    "training_wall_seconds", "env_steps", "updates", "evaluation")


@pytest.mark.parametrize("name", EVERY_SHIPPED)
def test_shipped_checkpoint_has_its_metadata_and_plays_on_any_grid(name):
    """Each paper map has a shipped "DDDQL + Greedy" fleet, and every shipped fleet has the
    metadata a reader needs and, the network being grid-agnostic, plays valid moves on a map
    it never saw."""
    import json

    from policies.dddql.checkpoint import SHIPPED_DIR

    assert name in shipped_checkpoints()
    sidecar = json.loads((SHIPPED_DIR / f"{name}.json").read_text())  # what a reader opens
    missing = [key for key in (*SHIPPED_METADATA, "world") if key not in sidecar]
    assert not missing, f"{name}.json lacks {missing}"
    # a fleet of one map is evaluated on it; a generalist on each of its validation maps
    rows = (sidecar["evaluation"]["validation_per_map"].values() if sidecar.get("generalist")
            else [sidecar["evaluation"][sidecar["grid"]]])
    assert rows and all(0.0 <= row["ptc"] <= 100.0 and row["ptc_ci"] >= 0.0 for row in rows)
    grid = grid_from_text(ROOM, deploy=ROOM_DEPLOY)
    world = WorldConfig(**ROOM_WORLD)
    env = CleanupEnv(grid, world, n_envs=4)
    env.reset(np.arange(4))
    policy = DDDQLPolicy(seed=0, checkpoint=name)
    for _ in range(world.episode_length):
        actions = policy.act(env.state)
        assert (env.step(actions).actions == actions).all(), "every chosen move was allowed"
    assert env.ptc.mean() > 0.0


def test_numpy_inference_copy_computes_the_torch_network():
    """The decision path's numpy copy of a network (rearranged weights, im2col convolutions,
    folded dueling head) gives torch's Q-values and argmax, at the small batch it serves and
    at a large one, alone and stacked with another team's network."""
    from policies.dddql.inference import SMALL_BATCH, DecisionNet, NumpyQNets

    torch.manual_seed(0)
    nets = [DuelingQNet().eval(), DuelingQNet().eval()]
    with torch.no_grad():  # larger weights than the default init, so Q spreads out
        for p in (p for net in nets for p in net.parameters()):
            p.mul_(3.0)
    rng = np.random.default_rng(1)
    for batch in (1, 2, SMALL_BATCH, 3 * SMALL_BATCH):
        views = rng.integers(0, 256, (2, batch, 18, WINDOW, WINDOW), dtype=np.uint8)
        scalars = rng.random((2, batch, 4), dtype=np.float32)
        with torch.inference_mode():
            expected = np.stack([net(torch.from_numpy(v), torch.from_numpy(s)).numpy()
                                 for net, v, s in zip(nets, views, scalars, strict=True)])
        candidates = [NumpyQNets(nets)(views, scalars)]
        candidates += [np.stack([NumpyQNets([net])(v[None], s[None])[0] for net, v, s
                                 in zip(nets, views, scalars, strict=True)])]
        candidates += [np.stack([DecisionNet(net)(v, s) for net, v, s
                                 in zip(nets, views, scalars, strict=True)])]
        for got in candidates:
            assert got.shape == (2, batch, 8) and got.dtype == np.float32
            np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-4 * np.abs(expected).max())
            assert (got.argmax(axis=2) == expected.argmax(axis=2)).all()
    with pytest.raises(ValueError, match="same shape"):
        NumpyQNets([DuelingQNet(), DuelingQNet(hidden=128)])


def test_fleet_decision_gives_every_agent_its_team_networks_q_values(scenario_a):
    """The stacked decision pass (equal teams, few rows) and the team-by-team one agree with
    each team's torch network, for the usual fleet, an uneven one, an interleaved one (equal
    teams, not one after the other) and many episodes."""
    from policies.dddql.inference import FleetDecision, team_q_values, torch_q

    torch.manual_seed(2)
    networks = {"scout": DuelingQNet().eval(), "cleaner": DuelingQNet().eval()}
    decision = FleetDecision(networks)
    reference = {name: torch_q(net) for name, net in networks.items()}
    cases = (((2, 2), 1, False), ((2, 2), 8, False), ((2, 2), 20, False), ((1, 3), 2, False),
             ((0, 2), 1, False), ((2, 2), 1, True), ((2, 2), 8, True))
    for (scouts, cleaners), n_envs, interleaved in cases:
        world = WorldConfig(n_scouts=scouts, n_cleaners=cleaners)
        env = CleanupEnv(scenario_a, world, n_envs=n_envs)
        env.reset(np.arange(n_envs))
        features = build_features(env.state, 150, with_valid=False)
        team = env.fleet.team[[0, 2, 1, 3]] if interleaved else env.fleet.team
        got = decision(features, team)
        expected = team_q_values(reference, features, team)
        assert got.shape == (n_envs, scouts + cleaners, 8)
        np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-4 * np.abs(expected).max())


def test_learning_rate_decays_linearly_after_its_start_and_reaches_the_end_value(tmp_path):
    cfg = TrainConfig(map="room", out=str(tmp_path / "run"), budget_seconds=100.0, lr=1e-4,
                      lr_end=1e-5, lr_decay_start=0.5, world=ROOM_WORLD, n_envs=2, buffer=1000)
    trainer = Trainer(room_grid(), cfg, log=lambda _line: None)
    rates = {}
    for elapsed in (0.0, 50.0, 75.0, 100.0, 150.0):
        trainer.progress.elapsed = elapsed
        rates[elapsed] = trainer.learning_rate()
    assert rates[0.0] == rates[50.0] == pytest.approx(1e-4)
    assert rates[75.0] == pytest.approx(5.5e-5)
    assert rates[100.0] == rates[150.0] == pytest.approx(1e-5)
    with pytest.raises(ValueError, match="lr_decay_start"):
        TrainConfig(map="room", lr_decay_start=1.0)


class _RunsCode:
    """A pickle that runs code when loaded: what a hostile run folder could hold."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def test_resume_refuses_a_train_state_that_would_run_code_and_names_a_damaged_one(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    marker = tmp_path / "code-ran"
    torch.save({"config": {}, "progress": {}, "rng": {}, "teams": _RunsCode(marker)},
               out / "train_state.pt")
    cfg = TrainConfig(map="room", out=str(out), n_envs=2, budget_seconds=1, save_replay=False,
                      world=ROOM_WORLD)
    with pytest.raises(ValueError, match=r"cannot resume from .*train_state\.pt: not a training state"):
        Trainer(room_grid(), cfg, log=lambda _line: None).run(resume=True)
    assert not marker.exists()
    (out / "train_state.pt").write_bytes(b"\x80\x02 half a file")
    with pytest.raises(ValueError, match=r"cannot resume from .*train_state\.pt"):
        Trainer(room_grid(), cfg, log=lambda _line: None).run(resume=True)


def test_resume_with_another_validation_protocol_rescores_the_kept_best(tmp_path):
    """A run resumed with more validation episodes scores its best.pt again under the new
    protocol (no comparing 32-episode and 100-episode means), and its old log gains the new
    columns instead of getting misaligned rows and loses the rows an interrupted run wrote
    after the checkpoint it resumes from."""
    import csv

    from policies.dddql.run_log import LOG_COLUMNS

    out = tmp_path / "run"
    common = {"map": "room", "variant": "plain", "out": str(out), "n_envs": 8, "buffer": 5_000,
              "learning_starts": 500, "eval_every_seconds": 1e9, "checkpoint_every_seconds": 1e9,
              "save_replay": False, "world": ROOM_WORLD, "scalar_set": "move-hints"}
    Trainer(room_grid(), TrainConfig(budget_seconds=6, eval_episodes=4, **common),
            log=lambda _line: None).run()
    other_scalars = TrainConfig(budget_seconds=12, eval_episodes=4, **{**common, "scalar_set": "base"})
    with pytest.raises(ValueError, match="resume it with --scalar-set move-hints"):
        Trainer(room_grid(), other_scalars, log=lambda _line: None).run(resume=True)
    # a log from before the lr column (two rows within the checkpoint's time), and a row an
    # interrupted run wrote after its last checkpoint
    old_columns = LOG_COLUMNS[:-1]
    old_rows = [[str(t)] + ["1"] * (len(old_columns) - 1) for t in (1.0, 2.0)]
    late = [str(1e6)] + ["1"] * (len(old_columns) - 1)
    with open(out / "log.csv", "w", newline="") as fh:
        csv.writer(fh).writerows([old_columns, *old_rows, late])
    lines = []
    resumed = Trainer(room_grid(), TrainConfig(budget_seconds=12, eval_episodes=8, **common),
                      log=lines.append)
    result = resumed.run(resume=True)
    rescored = [line for line in lines if "re-validated on 8 episodes" in line]
    assert rescored, lines
    rescored_ptc = float(rescored[0].rsplit(" ", 1)[1])
    assert 0.0 <= rescored_ptc <= result["best_validation_ptc"] + 0.005  # kept, or beaten later
    with open(out / "log.csv", newline="") as fh:
        table = list(csv.reader(fh))
    assert table[0] == LOG_COLUMNS and all(len(r) == len(LOG_COLUMNS) for r in table)
    assert [r[: len(old_columns)] for r in table[1:3]] == old_rows  # kept, padded
    assert all(r[LOG_COLUMNS.index("lr")] == "" for r in table[1:3])
    assert all(float(r[0]) < 1e6 for r in table[1:])
    assert any("dropped 1 rows" in line for line in lines), lines


def test_a_fine_tune_scores_its_starting_fleet_first_and_keeps_it_unless_beaten(tmp_path):
    """--init scores the starting networks on validation before any update: the learning curve
    starts there and best.pt never falls below the fleet the fine-tune began from (a run that
    only unlearns, as with this absurd learning rate, hands back its start)."""
    import csv

    common = {"map": "room", "variant": "plain", "n_envs": 8, "buffer": 5_000,
              "learning_starts": 200, "eval_every_seconds": 1e9, "checkpoint_every_seconds": 1e9,
              "save_replay": False, "world": ROOM_WORLD, "eval_episodes": 8}
    Trainer(room_grid(), TrainConfig(out=str(tmp_path / "base"), budget_seconds=4, **common),
            log=lambda _line: None).run()
    start = tmp_path / "base" / "best.pt"
    lines: list[str] = []
    tune = TrainConfig(out=str(tmp_path / "tune"), budget_seconds=4, init=str(start), lr=50.0,
                       **common)
    result = Trainer(room_grid(), tune, log=lines.append).run()
    started = [line for line in lines if line.startswith("starting networks")]
    assert len(started) == 1, lines
    start_ptc = float(started[0].rsplit(" ", 1)[1])
    logged_to = 0.005  # the line shows the start's score to two decimals
    assert result["best_validation_ptc"] >= start_ptc - logged_to
    best = load_checkpoint(tmp_path / "tune" / "best.pt")
    assert best.metadata["validation_ptc"] == pytest.approx(result["best_validation_ptc"])
    with open(tmp_path / "tune" / "log.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    first, last = rows[0], rows[-1]  # the curve runs from the start's score to the final one
    assert int(first["env_steps"]) == 0 and float(first["validation_ptc"]) == round(start_ptc, 2)
    assert float(last["validation_ptc"]) == round(result["final_validation_ptc"], 2)
    assert int(last["env_steps"]) == result["env_steps"]


def test_a_fresh_start_never_overwrites_a_run_and_a_resume_without_state_starts_its_own_log(
        tmp_path):
    import csv

    cfg = TrainConfig(out=str(tmp_path / "run"), budget_seconds=2, map="room", variant="plain",
                      n_envs=4, buffer=2_000, learning_starts=100, eval_every_seconds=1e9,
                      save_replay=False, world=ROOM_WORLD, eval_episodes=2)
    Trainer(room_grid(), cfg, log=lambda _line: None).run()
    kept = (tmp_path / "run" / "best.pt").read_bytes()
    with pytest.raises(ValueError, match=r"already holds a training run .*--resume"):
        Trainer(room_grid(), cfg, log=lambda _line: None).run()
    assert (tmp_path / "run" / "best.pt").read_bytes() == kept
    # killed before its first checkpoint: no state, a log of a timeline nobody continues
    for name in ("train_state.pt", "best.pt", "last.pt"):
        (tmp_path / "run" / name).unlink()
    with open(tmp_path / "run" / "log.csv", "a", newline="") as fh:  # mark the stale timeline
        csv.writer(fh).writerow(["12345.0", "999999"] + [""] * 10)
    Trainer(room_grid(), cfg, log=lambda _line: None).run(resume=True)
    with open(tmp_path / "run" / "log.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert rows and all(row["env_steps"] != "999999" for row in rows)
    assert (tmp_path / "run" / "train_state.pt").is_file()


class LowestMoveFirst:
    """A stand-in loop escape whose scores put the lowest-numbered allowed move first, to see
    that acting takes its scores, and when it is reset."""

    def __init__(self) -> None:
        self.resets: list[list[int] | None] = []

    def reset(self, state, envs=None) -> None:
        self.resets.append(None if envs is None else np.asarray(envs).tolist())

    def scores(self, state, q: np.ndarray) -> np.ndarray:
        return np.broadcast_to(-np.arange(q.shape[-1], dtype=float), q.shape).copy()


def test_acting_with_the_escape_takes_its_scores_and_resets_it_with_each_episode(tmp_path):
    from sim.moves import STAY

    cfg = TrainConfig(out=str(tmp_path / "run"), map="room", variant="plain", n_envs=3,
                      buffer=2_000, world=ROOM_WORLD, act_escape=True, save_replay=False)
    trainer = Trainer(room_grid(), cfg, log=lambda _line: None)
    trainer.start_acting()
    slot = trainer.slots[0]
    assert slot.escape is not None and slot.escape.steps_left.shape == (3, 4)  # the real rule
    slot.escape = stand_in = LowestMoveFirst()  # type: ignore[assignment]
    for _ in range(5):
        state = slot.env.state
        expected = state.decide(lambda _a, allowed, _t: np.where(
            allowed.any(axis=1), allowed.argmax(axis=1), STAY))
        np.testing.assert_array_equal(trainer.choose(slot, slot.features, epsilon=0.0), expected)
        trainer.step_slots(epsilon=0.0, prefill=False)
    for _ in range(ROOM_WORLD["episode_length"]):
        trainer.step_slots(epsilon=0.0, prefill=False)
    # every episode ended (at its length or with no trash left) and its escape was reset
    assert set().union(*stand_in.resets) == {0, 1, 2}, stand_in.resets
    # without the switch, acting has no escape
    plain = Trainer(room_grid(), dataclasses.replace(cfg, act_escape=False, out=str(tmp_path / "p")),
                    log=lambda _line: None)
    plain.start_acting()
    assert plain.slots[0].escape is None


def test_a_best_checkpoint_scored_on_other_validation_maps_is_scored_again_on_resume(tmp_path):
    """Validation maps that changed between a run's start and its resume (a new validation
    set) get the kept best.pt re-scored, as more episodes do: no comparing means of two sets."""
    out = tmp_path / "run"
    cfg = {"map": "room", "variant": "plain", "out": str(out), "n_envs": 8, "buffer": 5_000,
           "learning_starts": 500, "eval_every_seconds": 1e9, "checkpoint_every_seconds": 1e9,
           "save_replay": False, "world": ROOM_WORLD, "eval_episodes": 4}
    Trainer(room_grid(), TrainConfig(budget_seconds=4, **cfg), log=lambda _line: None).run()
    lines: list[str] = []
    Trainer(room_grid(), TrainConfig(budget_seconds=6, **cfg), log=lines.append).run(resume=True)
    assert not any("re-validated" in line for line in lines), lines  # same maps: kept as is
    best = load_checkpoint(out / "best.pt")
    save_checkpoint(out / "best.pt", best.networks, best.world,
                    {**best.metadata, "validation_maps": ["harbour-900"]})  # the old set
    lines = []
    Trainer(room_grid(), TrainConfig(budget_seconds=8, **cfg), log=lines.append).run(resume=True)
    assert any("re-validated on 4 episodes" in line for line in lines), lines


def test_validation_harbours_follow_the_heldout_design_with_seeds_of_their_own() -> None:
    from policies.dddql.curriculum import VALIDATION_HARBOUR_SEEDS, validation_maps
    from sim.harbour import HELDOUT_SIZES, heldout_harbours

    generated = validation_maps([room_grid(), generated_harbour_for_test()])[1:]
    assert [g.shape for g in generated] == list(HELDOUT_SIZES)
    assert [g.name for g in generated] == [f"harbour-{s}" for s in VALIDATION_HARBOUR_SEEDS]
    heldout = heldout_harbours()
    assert all(not np.array_equal(v.mask, h.mask) for v, h in zip(generated, heldout, strict=True))


def generated_harbour_for_test():
    """One training harbour: a pool holding one makes validation add the generated set."""
    from policies.dddql.curriculum import generated_training_maps

    return generated_training_maps(1, run_seed=0)[0]


def test_a_pooled_run_draws_maps_and_fleet_sizes_and_validates_on_each_map(tmp_path):
    """Two maps, fleets of 1-2 scouts x 1-2 cleaners, two slots: every slot changes task each
    episode length, each task's fleet is within the ranges, and both maps are validated."""
    tiny = load_grid(Path(__file__).parent / "golden" / "tiny_port.csv")
    cfg = TrainConfig(map="room,tiny", variant="plain", out=str(tmp_path / "run"),
                      budget_seconds=1e9, max_env_steps=8 * 30, n_envs=8, slots=2,
                      fleet_sizes="1-2x1-2", buffer=5_000, learning_starts=100,
                      eval_every_seconds=1e9, eval_episodes=4, checkpoint_every_seconds=1e9,
                      save_replay=False, world={**ROOM_WORLD, "episode_length": 10})
    trainer = Trainer([room_grid(), tiny], cfg, log=lambda _line: None)
    seen: list[tuple[str, int, int]] = []
    start_slot = trainer._start_slot

    def recording(index: int, n_envs: int):
        slot = start_slot(index, n_envs)
        seen.append((slot.env.grid.name, int(slot.fleet.is_scout.sum()),
                     int(slot.fleet.is_cleaner.sum())))
        return slot

    trainer._start_slot = recording
    result = trainer.run()
    assert [g.name for g in trainer.validation] == ["room", "tiny_port"]
    assert len(seen) >= 2 * 3  # 2 slots x (the start + a new task every 10 steps of 30)
    assert {name for name, _, _ in seen} == {"room", "tiny_port"}
    assert all(1 <= s <= 2 and 1 <= c <= 2 for _, s, c in seen)
    assert len({(s, c) for _, s, c in seen}) > 1
    assert result["updates"] > 0 and min(len(t.replay) for t in trainer.teams.values()) > 100
    meta = json.loads((tmp_path / "run" / "last.json").read_text())
    assert meta["fleet"] == {"sizes": "1-2x1-2"} and meta["validation_maps"] == ["room", "tiny_port"]


def test_generated_pools_validate_on_their_own_harbours_and_fleet_sizes_parse() -> None:
    from policies.dddql.curriculum import (
        VALIDATION_HARBOUR_SEEDS,
        FleetSizes,
        generated_training_maps,
        validation_maps,
    )
    from sim.harbour import HELDOUT_SEEDS, TRAIN_SEEDS

    pool = [room_grid(), *generated_training_maps(2, run_seed=3)]
    seeds = [int(g.name.removeprefix("harbour-")) for g in pool[1:]]
    assert all(s in TRAIN_SEEDS for s in seeds) and len(set(seeds)) == 2
    names = [g.name for g in validation_maps(pool)]
    assert names == ["room", *(f"harbour-{s}" for s in VALIDATION_HARBOUR_SEEDS)]
    assert not set(VALIDATION_HARBOUR_SEEDS) & (set(HELDOUT_SEEDS) | set(seeds))
    assert [g.name for g in validation_maps([room_grid()])] == ["room"]  # nothing generated
    assert FleetSizes.parse("1-6x2") == FleetSizes((1, 6), (2, 2))
    rng = np.random.default_rng(0)
    assert all(sum(FleetSizes.parse("1-6x1-6").sample(rng, 4)) <= 4 for _ in range(50))
    for bad in ("6", "0-2x1", "3-1x2"):
        with pytest.raises(ValueError, match="fleet sizes"):
            FleetSizes.parse(bad)


def test_eval_all_takes_the_fleets_of_the_map_and_every_generalist(tmp_path, monkeypatch):
    import policies.dddql.checkpoint as checkpoint
    from policies.dddql.checkpoint import save_checkpoint
    from policies.dddql.policy import checkpoints_for_grid

    nets = {team: DuelingQNet(8, 16) for team in ("scout", "cleaner")}
    for name, meta in (("room_fleet", {"grid": "room"}), ("other_fleet", {"grid": "other"}),
                       ("everywhere", {"grid": "pool of 3 maps", "generalist": True})):
        save_checkpoint(tmp_path / f"{name}.pt", nets, WorldConfig(), meta)
    monkeypatch.setattr(checkpoint, "SHIPPED_DIR", tmp_path)
    assert checkpoints_for_grid("room") == ["everywhere", "room_fleet"]
    assert checkpoints_for_grid("a new harbour") == ["everywhere"]


def test_training_writes_tensorboard_scalars_matching_log_csv_and_a_resume_appends(tmp_path):
    """Every log.csv row is also in <run>/tensorboard/ as scalars at its env step; a resumed
    run adds its own event file, and the two read back as one run."""
    import csv

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from policies.dddql.run_log import TENSORBOARD_TAGS

    out = tmp_path / "run"
    common = {"map": "room", "variant": "plain", "out": str(out), "n_envs": 8, "buffer": 2_000,
              "learning_starts": 200, "eval_every_seconds": 1.0, "eval_episodes": 2,
              "checkpoint_every_seconds": 1e9, "save_replay": False, "world": ROOM_WORLD}
    Trainer(room_grid(), TrainConfig(budget_seconds=2, **common), log=lambda _line: None).run()
    Trainer(room_grid(), TrainConfig(budget_seconds=4, **common),
            log=lambda _line: None).run(resume=True)
    assert len(list((out / "tensorboard").glob("events.out.tfevents.*"))) == 2
    with open(out / "log.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert sum(1 for r in rows if r["validation_ptc"]) >= 2, rows  # one row or more per run
    events = EventAccumulator(str(out / "tensorboard"))
    events.Reload()
    assert set(TENSORBOARD_TAGS.values()) <= set(events.Tags()["scalars"])
    for column, tag in TENSORBOARD_TAGS.items():
        logged = {int(r["env_steps"]): float(r[column]) for r in rows
                  if r[column] and r[column] != "nan"}
        scalars = {e.step: e.value for e in events.Scalars(tag)}
        assert scalars == pytest.approx(logged, rel=1e-6), tag


def test_training_time_leaves_out_a_pause_of_the_process(monkeypatch):
    """A run stopped for 50 min (SIGSTOP while CI needs the machine) neither spends its
    budget nor moves its schedules on by the pause."""
    from policies.dddql import train as train_module

    now = [1000.0]
    monkeypatch.setattr(train_module.time, "monotonic", lambda: now[0])
    clock = train_module.TrainingClock(elapsed=60.0)
    for _ in range(10):
        now[0] += 0.5
        clock.tick()
    assert clock.elapsed == pytest.approx(65.0)
    now[0] += 50 * 60  # stopped
    assert clock.tick() == pytest.approx(65.0) and clock.paused_s == pytest.approx(3000.0)
    now[0] += 0.5
    assert clock.tick() == pytest.approx(65.5) and clock.paused_s == 0.0
    now[0] += 300.0  # a long validation round still counts
    assert clock.tick() == pytest.approx(365.5)
