"""DDDQL on Ray in the Ape-X layout: a local 2-CPU Ray instance on 127.0.0.1, two actors, one
learner. Skips with the reason where Ray (the ``distributed`` extra) is not installed."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from policies.dddql.replay import TransitionChunk

from .test_dddql import ROOM_WORLD, room_grid, validation_ptc

LOOPBACK_HEX = {"0100007F", "0000000000000000FFFF00000100007F", "00000000000000000000000001000000"}
"""127.0.0.1, ::ffff:127.0.0.1 and ::1 as /proc/net/tcp{,6} write them."""


def _listening_beyond_loopback() -> set[str]:
    """Every listening TCP socket of this machine not bound to loopback, as 'ADDRESS:PORT'
    in /proc/net/tcp{,6}'s hex."""
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            local, _remote, state = line.split()[1:4]
            if state == "0A" and local.rsplit(":", 1)[0] not in LOOPBACK_HEX:  # 0A: LISTEN
                found.add(local)
    return found


def test_a_chunk_hands_over_transitions_with_just_the_states_they_point_at() -> None:
    chunk = TransitionChunk()
    views = np.arange(4 * 18 * 15 * 15, dtype=np.uint8).reshape(4, 18, 15, 15)
    ids = chunk.add_states(views, np.ones((4, 4), np.float16), np.ones((4, 8), bool))
    chunk.add(ids[[0, 1]], np.array([2, 3]), np.array([1.0, 2.0], np.float32),
              np.array([False, True]), ids[[2, 3]])
    first = chunk.drain(keep_from=int(ids[3]))  # only state 3 can still be pointed at
    assert len(first["views"]) == 4 and first["state"].tolist() == [0, 1]
    np.testing.assert_array_equal(first["views"][first["next_state"]], views[[2, 3]])
    more = chunk.add_states(views[:1], np.ones((1, 4), np.float16), np.ones((1, 8), bool))
    chunk.add(ids[[3]], np.array([5]), np.array([0.5], np.float32), np.array([False]), more)
    second = chunk.drain(keep_from=int(more[0]))
    assert len(second["views"]) == 2  # state 3 (kept from before) and the new one
    np.testing.assert_array_equal(second["views"][second["state"]], views[[3]])
    np.testing.assert_array_equal(second["views"][second["next_state"]], views[[0]])


def test_an_ape_x_run_on_ray_learns_and_listens_on_loopback_only(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # before ray is imported
    ray = pytest.importorskip("ray", reason="Ray is the optional 'distributed' extra")
    from policies import make_policy
    from policies.dddql.apex import ApexTrainer
    from policies.dddql.policy import DDDQLPolicy
    from policies.dddql.train_config import TrainConfig
    from sim import WorldConfig

    # under a loaded CI machine 35 s with one update per batched step once learnt less than
    # random: two updates per step and 45 s give the learner room (measured 48 vs 52 before)
    cfg = TrainConfig(map="room", variant="plain", out=str(tmp_path / "run"), budget_seconds=45,
                      n_envs=8, buffer=20_000, learning_starts=1_000, target_every=200,
                      updates_per_step=2,
                      eval_every_seconds=1e9, eval_episodes=16, checkpoint_every_seconds=1e9,
                      save_replay=False, world=ROOM_WORLD, ray="auto", ray_actors=2,
                      rollout_steps=5, weights_every=50)
    before = _listening_beyond_loopback()  # whatever else this machine runs
    try:
        result = ApexTrainer(room_grid(), cfg, log=lambda _line: None).run()
        during = _listening_beyond_loopback()  # Ray's servers are still up here
    finally:
        ray.shutdown()
    assert during - before == set(), "Ray listens beyond 127.0.0.1"
    assert result["updates"] > 200 and result["env_steps"] > 1_000
    world = WorldConfig(**ROOM_WORLD)
    trained = validation_ptc(DDDQLPolicy(seed=0, checkpoint=str(tmp_path / "run" / "best.pt")),
                             room_grid(), world)
    random = validation_ptc(make_policy("random", seed=0), room_grid(), world)
    assert trained > random + 15, (trained, random)
    meta = json.loads((tmp_path / "run" / "best.json").read_text())
    assert meta["train_config"]["ray"] == "auto" and meta["env_steps"] == result["env_steps"]
