"""DDDQL training on Ray in the Ape-X layout: actors act, one learner learns.

Each actor (:class:`RolloutWorker`, a Ray actor with one CPU) is a :class:`Trainer` that only
acts: it steps its own slots (a batch of episodes on maps of the run's pool) with a recent copy
of the networks, records the transitions instead of storing them, and sends them in chunks
with initial priorities, |TD| measured with its own copy of the online network for both the
action choice and the bootstrap (as Ape-X's actors do). The learner (:class:`ApexTrainer`, in
the driving process) holds the prioritized replays, adds each chunk as it arrives, runs the
updates the arriving experience pays for (``updates_per_step`` per batched env step, as the
single-process trainer does) and broadcasts its weights every ``weights_every`` updates. The
run folder, log, checkpoints, validation and ``--resume`` are the single-process trainer's.

``TrainConfig.ray``: ``auto`` starts a local Ray instance on this machine (on 127.0.0.1, no
dashboard), an address (``ray://host:10001`` or ``host:6379``) joins an existing cluster.
Ray is the optional ``distributed`` extra; the field install does not need it.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import tempfile
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from sim import Grid
from sim.team import TeamName

from .inference import one_blas_thread
from .replay import TransitionChunk
from .train import Trainer, double_dqn_target
from .train_config import TrainConfig

LOOPBACK = "127.0.0.1"
LOCAL_ONLY_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"  # "0": Ray's single-machine (loopback) mode
WORKER_SEED_STRIDE = 1000  # actor i trains on run seed + 1000 * (i + 1): its own episode seeds


def clean_grid(grid: Grid) -> Grid:
    """The grid without its cached tables (they can be hundreds of MB): what actors receive."""
    return Grid(mask=grid.mask, name=grid.name, deploy_cells=grid.deploy_cells,
                closed_moves=grid.closed_moves)


class RolloutWorker:
    """An acting-only trainer; ``ray.remote(RolloutWorker)`` makes it an Ape-X actor."""

    def __init__(self, maps: Sequence[Grid], cfg: TrainConfig, index: int):
        out = tempfile.mkdtemp(prefix=f"trashfleet-actor{index}-")
        seed = cfg.seed + WORKER_SEED_STRIDE * (index + 1)
        # acting only: no replay of its own (its teams record chunks), one thread
        self.cfg = dataclasses.replace(cfg, seed=seed, out=out, init="", threads=1, buffer=16)
        self.trainer = Trainer(list(maps), self.cfg, log=lambda _line: None)
        # an actor writes no files (ray.kill ends it with no clean-up): the folder the Trainer
        # made goes now, and a write that should not happen fails instead of leaking in /tmp
        shutil.rmtree(out)
        for team in self.trainer.teams.values():
            team.replay = TransitionChunk()  # type: ignore[assignment]  # same add API
        self.trainer.start_acting()

    def set_weights(self, weights: dict[TeamName, dict[str, torch.Tensor]]) -> None:
        """Load the learner's online networks."""
        for name, state in weights.items():
            self.trainer.teams[name].net.load_state_dict(state)

    def rollout(self, steps: int, epsilon: float, prefill: bool) -> dict[str, Any]:
        """``steps`` batched steps of every slot; the transitions with their priorities, and
        how many env steps and which finished episodes' PTC they hold."""
        p = self.trainer.progress
        before_steps, before_episodes = p.env_steps, p.episodes
        p.recent_ptc = []
        with one_blas_thread():  # see Trainer.run
            for _ in range(steps):
                self.trainer.step_slots(epsilon, prefill)
        keep = self._oldest_referenced()
        chunks = {}
        for name, team in self.trainer.teams.items():
            chunk = team.replay.drain(keep[name])  # type: ignore[attr-defined]
            chunk["td_error"] = self._td_errors(name, chunk)
            chunks[name] = chunk
        return {"chunks": chunks, "env_steps": p.env_steps - before_steps,
                "episodes": p.episodes - before_episodes, "ptc": list(p.recent_ptc)}

    def _oldest_referenced(self) -> dict[TeamName, int]:
        """Per team, the oldest state id a later transition can still point at (the slots'
        last states and the steps not yet folded into n-step transitions)."""
        oldest = {}
        for name in self.trainer.teams:
            ids = [slot.last_state[name].min() for slot in self.trainer.slots]
            ids += [states[name].min() for slot in self.trainer.slots
                    for states, *_ in slot.pending]
            oldest[name] = int(min(ids))
        return oldest

    @torch.no_grad()
    def _td_errors(self, name: TeamName, chunk: dict[str, np.ndarray]) -> np.ndarray:
        """|TD| of each transition under this actor's online network (Ape-X's priorities)."""
        if len(chunk["state"]) == 0:
            return np.zeros(0, np.float32)
        net, cfg = self.trainer.teams[name].net, self.cfg
        views, scalars = torch.from_numpy(chunk["views"]), torch.from_numpy(chunk["scalars"])
        q_all = net(views, scalars.float())
        s, s2 = torch.from_numpy(chunk["state"]), torch.from_numpy(chunk["next_state"])
        q = q_all[s].gather(1, torch.from_numpy(chunk["action"])[:, None])[:, 0]
        next_q = q_all[s2]
        target = double_dqn_target(
            torch.from_numpy(chunk["reward"]) * cfg.reward_scale, torch.from_numpy(chunk["done"]),
            next_q, next_q, torch.from_numpy(chunk["valid"])[s2], cfg.gamma**cfg.n_step)
        return (target - q).numpy()


class ApexTrainer(Trainer):
    """The learner of an Ape-X run: replays, updates, weight broadcasts, bookkeeping."""

    def __init__(self, maps: Grid | Sequence[Grid], cfg: TrainConfig, log: Any = print):
        super().__init__(maps, cfg, log)
        self._actors: list[Any] = []
        self._in_flight: dict[Any, Any] = {}
        self._updates_at_broadcast = 0
        self._owed_updates = 0.0

    def start_acting(self) -> None:
        import ray

        _connect(self.cfg.ray)
        worker = ray.remote(num_cpus=1)(RolloutWorker)
        maps = [clean_grid(g) for g in self.pool]
        self._actors = [worker.remote(maps, self.cfg, i) for i in range(self.cfg.ray_actors)]
        self._broadcast()
        for actor in self._actors:
            self._launch(actor)
        self.log(f"Ray: {len(self._actors)} actor(s), {self.cfg.n_envs} episodes each")

    def advance(self) -> None:
        """Take the next chunk that arrives, relaunch its actor, learn what it paid for."""
        import ray

        ready, _ = ray.wait(list(self._in_flight), num_returns=1)
        actor = self._in_flight.pop(ready[0])
        result = ray.get(ready[0])
        self._launch(actor)
        self._ingest(result)
        batched_steps = result["env_steps"] / max(1, self.cfg.n_envs)
        self._owed_updates += batched_steps
        while self._owed_updates >= 1.0:
            self._owed_updates -= 1.0
            self.learn()
        if self.progress.updates - self._updates_at_broadcast >= self.cfg.weights_every:
            self._broadcast()

    def _launch(self, actor: Any) -> None:
        prefill = self.prefilling()
        epsilon = 1.0 if prefill else self.epsilon()
        self._in_flight[actor.rollout.remote(self.cfg.rollout_steps, epsilon, prefill)] = actor

    def _broadcast(self) -> None:
        import ray

        weights = ray.put({n: {k: v.clone() for k, v in t.net.state_dict().items()}
                           for n, t in self.teams.items()})
        for actor in self._actors:
            actor.set_weights.remote(weights)  # runs before the actor's next rollout
        self._updates_at_broadcast = self.progress.updates

    def _ingest(self, result: dict[str, Any]) -> None:
        p = self.progress
        for name, chunk in result["chunks"].items():
            replay = self.teams[name].replay
            ids = replay.add_states(chunk["views"], chunk["scalars"], chunk["valid"])
            replay.add(ids[chunk["state"]], chunk["action"], chunk["reward"], chunk["done"],
                       ids[chunk["next_state"]], td_error=chunk["td_error"])
        p.env_steps += result["env_steps"]
        p.episodes += result["episodes"]
        p.recent_ptc = (p.recent_ptc + result["ptc"])[-200:]

    def run(self, resume: bool = False) -> dict:
        import ray

        try:
            return super().run(resume)
        finally:
            for actor in self._actors:
                ray.kill(actor)
            self._actors, self._in_flight = [], {}


def _connect(address: str) -> None:
    """Join a Ray cluster, or start a local one bound to 127.0.0.1 for ``auto``."""
    if address == "auto":
        # Ray binds its servers to every interface unless it runs in its single-machine mode
        # (read once, when ray is imported): nothing may listen beyond 127.0.0.1 here.
        os.environ[LOCAL_ONLY_ENV] = "0"
    import ray

    if ray.is_initialized():
        return
    if address != "auto":
        ray.init(address=address, log_to_driver=False)
        return
    ray.init(_node_ip_address=LOOPBACK, include_dashboard=False, log_to_driver=False,
             configure_logging=False)
    if ray.util.get_node_ip_address() != LOOPBACK:
        ray.shutdown()
        raise RuntimeError("Ray was imported before --ray auto could keep it on 127.0.0.1; "
                           f"set {LOCAL_ONLY_ENV}=0 in the environment")


def trainer_for(maps: Grid | Sequence[Grid], cfg: TrainConfig, log: Any = print) -> Trainer:
    """The single-process trainer, or the Ape-X learner when ``cfg.ray`` is set."""
    return ApexTrainer(maps, cfg, log) if cfg.ray else Trainer(maps, cfg, log)
