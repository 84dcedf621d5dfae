"""DDDQL training for both teams in one readable file (in the spirit of CleanRL).

One dueling double DQN per team, shared by the team's agents, each with its own proportional
prioritized replay. Many episodes are stepped at once in the batched env; every agent-step is
one transition of its team. Exploration, per agent and step with probability epsilon:

* ``plain``: a random allowed move (the paper's "DDDQL");
* ``greedy-guided``: half Greedy's move, half a random one, and before learning 20% of each
  replay is filled with Greedy's experience (the paper's "DDDQL + Greedy").

Every argmax is masked: the acting one by the shared conflict masking (cleaners first,
claimed nodes blocked), the target one by the moves stored with the next state. Training
episodes use seeds below 10**16 (validation 5 * 10**16 + i, evaluation from 10**17: never
seen here). Checkpoints are written regularly and training resumes from ``--resume``.

A run trains on one map with one fleet, or on a pool of maps with sampled fleet sizes
(:mod:`policies.dddql.curriculum`): then ``slots`` maps are stepped at once, each for one
episode length before its slot draws a new map and fleet (episodes still running are cut
there; the transitions already stored stay valid, none of them is terminal). Networks are
shared by every agent of a team on every map, so any fleet size runs on them.
"""

from __future__ import annotations

import copy
import json
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from sim import CleanupEnv, Grid, WorldConfig
from sim.config import Fleet
from sim.moves import pick_best, pick_random
from sim.team import Team

from ..escape import LoopEscape
from ..greedy import GreedyPolicy
from ..registry import SHIPPED_PREFIX
from .checkpoint import (
    TEAMS,
    TORCH_READ_ERRORS,
    FleetCheckpoint,
    load_checkpoint,
    save_checkpoint,
    torch_read_problem,
)
from .curriculum import FleetSizes, launch_capacity, task_world, validation_maps
from .features import Features, build_features, n_scalars
from .inference import one_blas_thread, team_q_values, torch_q
from .network import DuelingQNet, masked_argmax
from .policy import DDDQLPolicy
from .replay import PrioritizedReplay, features_rows
from .run_log import RunLog, drop_log_rows_after, plot_learning_curve, upgrade_log_header
from .train_config import TRAIN_SEED_LIMIT, TrainConfig

VALIDATION_SEED0 = 5 * 10**16


@dataclass
class Progress:
    """Counters that survive a resume."""

    env_steps: int = 0
    episodes: int = 0
    updates: int = 0
    elapsed: float = 0.0
    next_seed: int = 0
    best_eval_ptc: float = -1.0
    recent_ptc: list = field(default_factory=list)


@dataclass
class Slot:
    """One map the run steps now: its env (one task: a grid and a fleet), its Greedy, and the
    transitions in flight."""

    env: CleanupEnv
    greedy: GreedyPolicy
    team_agents: dict[str, np.ndarray]
    escape: LoopEscape | None = None  # TrainConfig.act_escape: acting overrides loops as flown
    features: Features | None = None
    last_state: dict[str, np.ndarray] = field(default_factory=dict)
    # the last n_step steps (states, actions, rewards, done) not yet stored as transitions
    pending: list[tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray]] = field(
        default_factory=list)
    steps: int = 0  # since this slot's task began

    @property
    def fleet(self) -> Fleet:
        return self.env.fleet


class TeamLearner:
    """One team's online and target networks, optimiser and replay."""

    def __init__(self, name: str, cfg: TrainConfig):
        self.name = name
        self.net = DuelingQNet(cfg.channels, cfg.hidden, cfg.scalar_set)
        self.target = copy.deepcopy(self.net)
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=cfg.lr)
        self.replay = PrioritizedReplay(cfg.buffer, cfg.alpha, seed=cfg.seed + Team.from_label(name),
                                        n_scalars=n_scalars(cfg.scalar_set))
        self.last_loss = float("nan")

    def update(self, cfg: TrainConfig, beta: float) -> None:
        """One double-DQN step on a prioritized batch."""
        b = self.replay.sample(cfg.batch, beta)
        views, scalars = torch.from_numpy(b["views"]), torch.from_numpy(b["scalars"])
        q = self.net(views, scalars).gather(1, torch.from_numpy(b["action"])[:, None])[:, 0]
        with torch.no_grad():
            next_views = torch.from_numpy(b["next_views"])
            next_scalars = torch.from_numpy(b["next_scalars"])
            target = double_dqn_target(
                torch.from_numpy(b["reward"]) * cfg.reward_scale, torch.from_numpy(b["done"]),
                self.net(next_views, next_scalars), self.target(next_views, next_scalars),
                torch.from_numpy(b["next_valid"]), cfg.gamma**cfg.n_step,
            )
        td = target - q
        loss = (torch.from_numpy(b["weight"]) * F.smooth_l1_loss(q, target, reduction="none")).mean()
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.net.parameters(), 10.0)
        self.optimizer.step()
        self.replay.update_priorities(b["index"], td.detach().numpy())
        self.last_loss = float(loss.detach())

    def sync_target(self) -> None:
        self.target.load_state_dict(self.net.state_dict())


def n_step_returns(
    rewards: np.ndarray, done: np.ndarray, gamma: float
) -> tuple[np.ndarray, np.ndarray]:
    """Fold n consecutive steps into one return per agent.

    Args:
        rewards: (n, E, A) rewards of steps t .. t+n-1; done: (n, E) episode ends at those steps.
    Returns:
        (E, A) sum of gamma**k * r_{t+k} up to and including the first episode end, and (E,)
        whether the episode ended within the n steps (then nothing is bootstrapped).
    """
    total = np.zeros(rewards.shape[1:], np.float64)
    running = np.ones(done.shape[1], bool)  # no episode end before step k
    for k in range(len(rewards)):
        total += np.where(running, gamma**k, 0.0)[:, None] * rewards[k]
        running &= ~done[k]
    return total.astype(np.float32), ~running


def double_dqn_target(
    reward: torch.Tensor, done: torch.Tensor, next_q_online: torch.Tensor,
    next_q_target: torch.Tensor, next_valid: torch.Tensor, gamma: float,
) -> torch.Tensor:
    """r + gamma * (1 - done) * Q_target(s', argmax_valid Q_online(s', .))."""
    best = masked_argmax(next_q_online, next_valid)
    return reward + gamma * (1.0 - done.float()) * next_q_target.gather(1, best[:, None])[:, 0]


class TrainingClock:
    """Training time: wall time, less any gap between two rounds of the loop longer than
    :data:`PAUSE_S` (the process was stopped, e.g. SIGSTOP while a machine is needed, or the
    laptop slept). Without it the budget, and the exploration and learning-rate schedules that
    follow it, jump ahead by the whole pause."""

    PAUSE_S = 600.0  # a round (a batched step, its updates, maybe a validation) takes far less

    def __init__(self, elapsed: float = 0.0) -> None:
        self.elapsed = elapsed
        self.paused_s = 0.0  # the gap the last tick left out (0: none)
        self._last = time.monotonic()

    def tick(self) -> float:
        """The training seconds so far."""
        now = time.monotonic()
        gap, self._last = now - self._last, now
        self.paused_s = gap if gap > self.PAUSE_S else 0.0
        if not self.paused_s:
            self.elapsed += gap
        return self.elapsed


RUN_FILES = ("train_state.pt", "best.pt", "last.pt", "log.csv")  # what a started run leaves


def refuse_to_overwrite_a_run(out: Path) -> None:
    """ValueError when ``out`` already holds a training run (a fresh start there would replace
    its checkpoints and mix its log with the new run's) or is not a folder."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a run folder; nothing was changed")
    found = [name for name in RUN_FILES if (out / name).is_file()]
    if not found:
        return
    if "train_state.pt" in found:
        hint = "continue it with --resume, or give another --out"
    else:  # stopped before its first checkpoint: nothing to resume from
        hint = "it saved no state to resume: remove those files, or give another --out"
    raise ValueError(f"--out {out} already holds a training run ({', '.join(found)}): {hint}; "
                     "nothing was changed")


def _read_train_state(path: Path) -> dict:
    """A run's ``train_state.pt``, tensors and plain values only: a run folder from elsewhere
    cannot run code here (``weights_only``), and a damaged file is a ValueError naming it."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except TORCH_READ_ERRORS as exc:
        raise ValueError(f"cannot resume from {path}: not a training state saved by "
                         f"'trashfleet train' ({torch_read_problem(exc)})") from None
    if not isinstance(state, dict) or not {"config", "progress", "rng", "teams"} <= set(state):
        raise ValueError(f"cannot resume from {path}: not a training state saved by "
                         "'trashfleet train' (expected config, progress, rng and teams)")
    return state


class Trainer:
    """Owns the envs, both teams and the bookkeeping of one run."""

    def __init__(self, maps: Grid | Sequence[Grid], cfg: TrainConfig,
                 log: Callable[[str], None] = print):
        torch.set_num_threads(cfg.threads)
        self.pool = [maps] if isinstance(maps, Grid) else list(maps)
        if not self.pool:
            raise ValueError("Trainer needs at least one map")
        self.grid, self.cfg, self.log = self.pool[0], cfg, log
        self.world = WorldConfig.preset("paper", **cfg.world)
        self.fleet_sizes = FleetSizes.parse(cfg.fleet_sizes) if cfg.fleet_sizes else None
        # one map and one fleet: a single slot that never changes task (the paper's setting)
        self.varied = len(self.pool) > 1 or self.fleet_sizes is not None
        self.validation = validation_maps(self.pool) if self.varied else [self.grid]
        torch.manual_seed(cfg.seed)  # the networks' initial weights: --seed reproduces a run
        self.teams = {name: TeamLearner(name, cfg) for name in TEAMS}
        self.rng = np.random.default_rng(cfg.seed)
        self.task_rng = np.random.default_rng([cfg.seed, 7])  # which map and fleet a slot gets
        self.progress = Progress()
        self.out = Path(cfg.out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.slots: list[Slot] = []  # started by run(), after a resume has set the counters

    # -- seeds ---------------------------------------------------------------------------
    def _train_seeds(self, count: int) -> np.ndarray:
        start = self.cfg.seed * 10**12 + self.progress.next_seed
        self.progress.next_seed += count
        seeds = start + np.arange(count)
        assert (seeds < TRAIN_SEED_LIMIT).all()
        return seeds

    # -- schedules -------------------------------------------------------------------------
    def fraction_done(self) -> float:
        p, cfg = self.progress, self.cfg
        by_time = p.elapsed / cfg.budget_seconds if cfg.budget_seconds > 0 else 0.0
        by_steps = p.env_steps / cfg.max_env_steps if cfg.max_env_steps > 0 else 0.0
        return min(1.0, max(by_time, by_steps))

    def epsilon(self) -> float:
        cfg = self.cfg
        share = min(1.0, self.fraction_done() / cfg.eps_fraction)
        return cfg.eps_start + share * (cfg.eps_end - cfg.eps_start)

    def learning_rate(self) -> float:
        """lr until lr_decay_start, then linear to lr_end at the end of the budget."""
        cfg = self.cfg
        span = max(1e-9, 1.0 - cfg.lr_decay_start)
        share = min(1.0, max(0.0, (self.fraction_done() - cfg.lr_decay_start) / span))
        assert cfg.lr_end is not None  # TrainConfig.__post_init__ sets the default (lr)
        return cfg.lr + share * (cfg.lr_end - cfg.lr)

    def beta(self) -> float:
        return self.cfg.beta0 + self.fraction_done() * (1.0 - self.cfg.beta0)

    def prefilling(self) -> bool:
        cfg = self.cfg
        if cfg.variant == "greedy-guided":
            need = cfg.prefill_share * cfg.buffer
        else:
            need = cfg.learning_starts
        return min(len(t.replay) for t in self.teams.values()) < need

    # -- acting ----------------------------------------------------------------------------
    # -- tasks ---------------------------------------------------------------------------
    def _slot_sizes(self) -> list[int]:
        """Episodes per slot: ``n_envs`` split over ``slots`` (the first ones take the rest)."""
        n_slots = max(1, min(self.cfg.slots, self.cfg.n_envs))
        base, extra = divmod(self.cfg.n_envs, n_slots)
        return [base + (i < extra) for i in range(n_slots)]

    def _task(self) -> tuple[Grid, WorldConfig]:
        """A map from the pool and a fleet for it (the world's fleet unless sizes are sampled)."""
        if not self.varied:
            return self.grid, self.world
        grid = self.pool[int(self.task_rng.integers(len(self.pool)))]
        if self.fleet_sizes is None:
            return grid, self.world
        scouts, cleaners = self.fleet_sizes.sample(self.task_rng, launch_capacity(grid))
        return grid, task_world(self.world, scouts, cleaners)

    def _start_slot(self, index: int, n_envs: int) -> Slot:
        """A slot on a new task, its episodes reset and their first states stored."""
        grid, world = self._task()
        env = CleanupEnv(grid, world, n_envs=n_envs, with_rewards=True)
        slot = Slot(env=env, greedy=GreedyPolicy(seed=self.cfg.seed + 17 + 1000 * index),
                    team_agents={n: np.flatnonzero(env.fleet.team == Team.from_label(n))
                                 for n in TEAMS})
        env.reset(self._train_seeds(n_envs))
        slot.greedy.reset(env.state)
        if self.cfg.act_escape:
            slot.escape = LoopEscape()
            slot.escape.reset(env.state)
        slot.features = self._observe(env)
        slot.last_state = self._store_states(slot, slot.features)
        return slot

    # -- acting ----------------------------------------------------------------------------
    def choose(self, slot: Slot, features: Features, epsilon: float,
               prefill: bool = False) -> np.ndarray:
        """Masked actions: greedy in Q (with ``act_escape``, in the loop escape's scores), or
        exploratory per agent with probability epsilon (while a greedy-guided replay is
        prefilled: Greedy's)."""
        state = slot.env.state
        n_envs, n_agents = state.positions.shape
        if prefill and self.cfg.variant == "greedy-guided":
            return slot.greedy.act(state)
        q = team_q_values({n: torch_q(t.net) for n, t in self.teams.items()}, features, state.fleet.team)
        if slot.escape is not None:
            q = slot.escape.scores(state, q)
        explore = self.rng.random((n_envs, n_agents)) < epsilon
        guided = self.cfg.variant == "greedy-guided"
        use_greedy = explore & (self.rng.random((n_envs, n_agents)) < 0.5) if guided else None
        # use_greedy is None exactly when not guided
        greedy_scores = (slot.greedy.scores(state)
                         if use_greedy is not None and use_greedy.any() else None)

        def chooser(agent: int, allowed: np.ndarray, _targets: np.ndarray) -> np.ndarray:
            action = pick_best(q[:, agent], allowed, self.rng)
            random = pick_random(allowed, self.rng)
            action = np.where(explore[:, agent], random, action)
            if greedy_scores is not None:
                assert use_greedy is not None  # greedy_scores is set only when use_greedy is
                by_greedy = pick_best(greedy_scores[:, agent], allowed, slot.greedy.rng)
                action = np.where(use_greedy[:, agent], by_greedy, action)
            return action

        return state.decide(chooser)

    def _store_states(self, slot: Slot, features: Features) -> dict[str, np.ndarray]:
        ids: dict[str, np.ndarray] = {}
        for name, team in self.teams.items():
            rows = features_rows(features, slot.team_agents[name])
            ids[name] = team.replay.add_states(*rows).reshape(slot.env.n_envs, -1)
        return ids

    def _store_transitions(self, slot: Slot, actions, rewards, done, next_ids) -> None:
        """Queue this step; once n steps are queued, store the oldest one's n-step transitions
        (their next state is this step's: the first step's state n steps on)."""
        slot.pending.append((slot.last_state, actions.copy(), rewards.copy(), done.copy()))
        if len(slot.pending) < self.cfg.n_step:
            return
        _, _, step_rewards, step_done = zip(*slot.pending, strict=True)
        returns, ended = n_step_returns(np.stack(step_rewards), np.stack(step_done), self.cfg.gamma)
        states, actions, _, _ = slot.pending.pop(0)
        for name, team in self.teams.items():
            agents = slot.team_agents[name]
            a = actions[:, agents]
            moved = a >= 0  # an agent with no allowed move stayed: not a choice to learn from
            team.replay.add(
                states[name][moved], a[moved], returns[:, agents][moved],
                np.repeat(ended[:, None], len(agents), 1)[moved], next_ids[name][moved],
            )

    def _observe(self, env: CleanupEnv) -> Features:
        """Every agent's features now, with the moves allowed (for the target argmax)."""
        return build_features(env.state, self.world.episode_length, scalar_set=self.cfg.scalar_set)

    def env_step(self) -> None:
        """One batched step of every slot at the run's exploration schedule."""
        prefill = self.prefilling()
        self.step_slots(1.0 if prefill else self.epsilon(), prefill)

    def step_slots(self, epsilon: float, prefill: bool) -> None:
        """One batched step of every slot; a slot whose task has run one episode length
        draws a new one (pooled runs only)."""
        for index, slot in enumerate(self.slots):
            self._step_slot(slot, epsilon, prefill)
            if self.varied and slot.steps >= self.world.episode_length:
                self.slots[index] = self._start_slot(index, slot.env.n_envs)

    def _step_slot(self, slot: Slot, epsilon: float, prefill: bool) -> None:
        """Act, step, auto-reset finished episodes, store transitions."""
        env, p = slot.env, self.progress
        assert slot.features is not None  # set when the slot started
        actions = self.choose(slot, slot.features, epsilon, prefill)
        result = env.step(actions)
        done = result.done.copy()
        finished = np.flatnonzero(done)
        if len(finished):
            p.recent_ptc = (p.recent_ptc + env.ptc[finished].tolist())[-200:]
            p.episodes += len(finished)
            env.reset(self._train_seeds(len(finished)), finished)
            slot.greedy.reset(env.state, finished)
            if slot.escape is not None:
                slot.escape.reset(env.state, finished)
        slot.features = self._observe(env)
        next_ids = self._store_states(slot, slot.features)
        self._store_transitions(slot, actions, result.rewards, done, next_ids)
        slot.last_state = next_ids
        slot.steps += 1
        p.env_steps += env.n_envs

    def learn(self) -> None:
        if self.prefilling():
            return
        lr = self.learning_rate()
        for team in self.teams.values():
            for group in team.optimizer.param_groups:
                group["lr"] = lr
        for _ in range(self.cfg.updates_per_step):
            for team in self.teams.values():
                team.update(self.cfg, self.beta())
            self.progress.updates += 1
            if self.progress.updates % self.cfg.target_every == 0:
                for team in self.teams.values():
                    team.sync_target()

    # -- evaluation, logging, checkpoints --------------------------------------------------
    def evaluate(self, networks: dict[str, DuelingQNet] | None = None) -> float:
        """Mean PTC at the end of held-out validation episodes (never evaluation seeds) of the
        given networks (default: the teams' online networks now)."""
        cfg = self.cfg
        nets = networks or {n: copy.deepcopy(t.net).eval() for n, t in self.teams.items()}
        policy = DDDQLPolicy(seed=0, checkpoint=FleetCheckpoint(nets, self.world, {}))
        per_map = max(1, cfg.eval_episodes // len(self.validation))
        scores = []
        for grid in self.validation:  # every map weighs the same
            env = CleanupEnv(grid, self.world, n_envs=per_map, with_rewards=False)
            env.reset(VALIDATION_SEED0 + np.arange(per_map))
            for _ in range(self.world.episode_length):
                env.step(policy.act(env.state))
            scores.append(float(env.ptc.mean()))
        return float(np.mean(scores))

    def metadata(self, eval_ptc: float | None = None) -> dict:
        p = self.progress
        return {
            "map": self.cfg.map, "grid": self.grid.name if not self.varied else
            f"pool of {len(self.pool)} maps", "variant": self.cfg.variant,
            "fleet": ({"sizes": self.cfg.fleet_sizes} if self.fleet_sizes is not None else
                      {"scouts": self.world.n_scouts, "cleaners": self.world.n_cleaners}),
            "validation_maps": [g.name for g in self.validation],
            "generalist": self.varied,  # trained across maps: evaluated on any map
            "train_config": asdict(self.cfg), "training_wall_seconds": round(p.elapsed, 1),
            "env_steps": p.env_steps, "episodes": p.episodes, "updates": p.updates,
            "validation_ptc": eval_ptc,
            "parameters": sum(x.numel() for x in self.teams["scout"].net.parameters()),
        }

    def save(self) -> None:
        """Full training state (networks, optimisers, replays, counters) for --resume."""
        state = {
            "config": asdict(self.cfg), "progress": asdict(self.progress),
            "rng": self.rng.bit_generator.state, "task_rng": self.task_rng.bit_generator.state,
            "teams": {n: {"net": t.net.state_dict(), "target": t.target.state_dict(),
                          "optimizer": t.optimizer.state_dict()} for n, t in self.teams.items()},
        }
        tmp = self.out / "train_state.pt.tmp"
        torch.save(state, tmp)
        tmp.replace(self.out / "train_state.pt")
        if self.cfg.save_replay:
            for name, team in self.teams.items():
                path = self.out / f"replay_{name}.npz"
                with open(self.out / f"replay_{name}.npz.tmp", "wb") as fh:
                    np.savez(fh, **team.replay.state_dict())
                (self.out / f"replay_{name}.npz.tmp").replace(path)

    def resume(self) -> bool:
        path = self.out / "train_state.pt"
        if not path.is_file():
            return False
        state = _read_train_state(path)
        saved_set = state["config"].get("scalar_set", "base")
        if saved_set != self.cfg.scalar_set:
            raise ValueError(f"{path} was trained with scalar set '{saved_set}', not "
                             f"'{self.cfg.scalar_set}': resume it with --scalar-set {saved_set}")
        self.progress = Progress(**state["progress"])
        self.rng.bit_generator.state = state["rng"]
        if "task_rng" in state:  # runs saved before pooled training have none
            self.task_rng.bit_generator.state = state["task_rng"]
        for name, team in self.teams.items():
            saved = state["teams"][name]
            team.net.load_state_dict(saved["net"])
            team.target.load_state_dict(saved["target"])
            team.optimizer.load_state_dict(saved["optimizer"])
            replay = self.out / f"replay_{name}.npz"
            if replay.is_file():
                with np.load(replay) as data:
                    team.replay.load_state_dict(dict(data))
        self.log(f"resumed at {self.progress.env_steps} env steps, {self.progress.updates} updates")
        dropped = drop_log_rows_after(self.out / "log.csv", self.progress.elapsed)
        if dropped:
            self.log(f"log.csv: dropped {dropped} rows written after that checkpoint by an "
                     f"interrupted run (their timeline is not the one resumed)")
        if (state["config"].get("eval_episodes") != self.cfg.eval_episodes
                or self._best_validated_elsewhere()):
            self._revalidate_best()
        return True

    def _start_from(self, reference: str) -> None:
        """Both teams' online and target networks from a fleet checkpoint (a fine-tune)."""
        checkpoint = load_checkpoint(reference.removeprefix(SHIPPED_PREFIX))
        for name, team in self.teams.items():
            if name not in checkpoint.networks:
                raise ValueError(f"--init {reference}: the checkpoint has no {name} network")
            net = checkpoint.networks[name]
            if dict(net.config) != dict(team.net.config):
                raise ValueError(f"--init {reference}: its network is {dict(net.config)}, this "
                                 f"run's is {dict(team.net.config)}: give the same --channels, "
                                 "--hidden and --scalar-set")
            team.net.load_state_dict(net.state_dict())
            team.sync_target()
        self.log(f"networks initialised from {reference}")

    def _validate_start(self, run_log: RunLog) -> None:
        """A fine-tune's starting fleet is scored first and kept as best.pt: the learning curve
        starts where training did, and training that only makes the fleet worse on validation
        never replaces it (the choice still rests on validation seeds alone)."""
        start = self.evaluate()
        self.log(f"starting networks ({self.cfg.init}): validation PTC {start:.2f}")
        self._keep_if_best(start)
        run_log.write(self._log_row(self._recent_ptc(), start))

    def _best_validated_elsewhere(self) -> bool:
        """Whether the kept best.pt was scored on other validation maps than this code's
        (the validation set changed between the run's start and this resume)."""
        best = self.out / "best.pt"
        if not best.is_file():
            return False
        kept = load_checkpoint(best).metadata.get("validation_maps")
        return kept is not None and kept != [g.name for g in self.validation]

    def _revalidate_best(self) -> None:
        """The validation protocol changed: score the kept best.pt again under the new one, so
        that later checkpoints are compared with it like for like."""
        best = self.out / "best.pt"
        if not best.is_file():
            self.progress.best_eval_ptc = -1.0
            return
        self.progress.best_eval_ptc = self.evaluate(load_checkpoint(best).networks)
        self.log(f"best.pt re-validated on {self.cfg.eval_episodes} episodes: "
                 f"PTC {self.progress.best_eval_ptc:.2f}")

    # -- the loop ------------------------------------------------------------------------------
    def run(self, resume: bool = False) -> dict:
        """Train until the budget is spent. ``resume``: continue the run saved in ``out``
        (a folder with no saved state starts afresh, its unsaved log dropped); without it,
        ``out`` must not hold a run already (ValueError: a fresh start would overwrite it)."""
        cfg, p = self.cfg, self.progress
        if not resume:
            refuse_to_overwrite_a_run(self.out)
        fresh = not (resume and self.resume())
        if fresh:
            # a run killed before its first checkpoint left only a log of a timeline that is
            # not continued: the new one starts its own
            (self.out / "log.csv").unlink(missing_ok=True)
            shutil.rmtree(self.out / "tensorboard", ignore_errors=True)
            self.save_config()
            if cfg.init:
                self._start_from(cfg.init)
        p = self.progress
        upgrade_log_header(self.out / "log.csv")
        # numpy's BLAS on one thread: with both cores busy, OpenBLAS's threads made one
        # 150 x 150 feature build 1040 ms against 19 ms on one thread (measured)
        with one_blas_thread(), RunLog(self.out) as run_log:
            if fresh and cfg.init:
                self._validate_start(run_log)
            self.start_acting()
            final = self._loop(run_log)
        plot_learning_curve(self.out / "log.csv", self.out / "learning_curve.png")
        self.log(f"done: {p.env_steps} env steps, {p.updates} updates, {p.elapsed:.0f} s, "
                 f"final validation PTC {final:.2f}, best {p.best_eval_ptc:.2f}")
        return {"final_validation_ptc": final, "best_validation_ptc": p.best_eval_ptc,
                **asdict(p)}

    def start_acting(self) -> None:
        """Start this process's slots (a distributed learner leaves acting to its actors)."""
        self.slots = [self._start_slot(i, n) for i, n in enumerate(self._slot_sizes())]

    def advance(self) -> None:
        """One round of the loop: a batched step of every slot, then the updates it earns."""
        self.env_step()
        self.learn()

    def _loop(self, run_log: RunLog) -> float:
        """Train until the budget is spent; returns the final validation PTC."""
        cfg, p = self.cfg, self.progress
        clock = TrainingClock(p.elapsed)
        last_eval = last_ckpt = last_print = time.monotonic()
        rate_mark = (time.monotonic(), p.env_steps, p.updates)
        while self.fraction_done() < 1.0:
            self.advance()
            p.elapsed = clock.tick()
            if clock.paused_s:
                self.log(f"paused for {clock.paused_s / 60:.1f} min (not counted as training time)")
                last_eval = last_ckpt = last_print = time.monotonic()
                rate_mark = (time.monotonic(), p.env_steps, p.updates)
            now = time.monotonic()
            validation = None
            if now - last_eval >= cfg.eval_every_seconds and not self.prefilling():
                validation = self.evaluate()
                last_eval = time.monotonic()
                self._keep_if_best(validation)
            if validation is not None or now - last_print >= 30:
                dt = now - rate_mark[0]
                steps_rate = (p.env_steps - rate_mark[1]) / dt
                upd_rate = (p.updates - rate_mark[2]) / dt
                rate_mark = (now, p.env_steps, p.updates)
                last_print = now
                recent = self._recent_ptc()
                run_log.write(self._log_row(recent, validation, steps_rate, upd_rate))
                self.log(self._status_line(recent, validation, steps_rate, upd_rate))
            if now - last_ckpt >= cfg.checkpoint_every_seconds:
                self.save()
                plot_learning_curve(self.out / "log.csv", self.out / "learning_curve.png")
                last_ckpt = time.monotonic()
        final = self.evaluate()
        self._keep_if_best(final)
        # the curve ends at the validation that chose best.pt or last.pt, not 10 minutes before
        run_log.write(self._log_row(self._recent_ptc(), final))
        self._write_checkpoint("last.pt", final)
        self.save()
        return final

    def _recent_ptc(self) -> float:
        """Mean final PTC of the last training episodes (NaN before the first ends)."""
        recent = self.progress.recent_ptc
        return float(np.mean(recent)) if recent else float("nan")

    def _log_row(self, recent: float, validation: float | None,
                 steps_rate: float | None = None, upd_rate: float | None = None) -> list:
        """One row of log.csv and the TensorBoard scalars (columns: run_log.LOG_COLUMNS);
        a value not measured for this row (no validation, no rate window) is left blank."""
        p = self.progress

        def cell(value: float | None, digits: int) -> float | str:
            return "" if value is None else round(value, digits)

        return [round(p.elapsed, 1), p.env_steps, p.episodes, p.updates,
                round(self.epsilon(), 4), self.teams["scout"].last_loss,
                self.teams["cleaner"].last_loss, round(recent, 2), cell(validation, 2),
                cell(steps_rate, 1), cell(upd_rate, 2), f"{self.learning_rate():.3g}"]

    def _keep_if_best(self, validation_ptc: float) -> None:
        """best.pt follows the best validation PTC seen (the paper keeps the best policy)."""
        if validation_ptc > self.progress.best_eval_ptc:
            self.progress.best_eval_ptc = validation_ptc
            self._write_checkpoint("best.pt", validation_ptc)

    def _write_checkpoint(self, name: str, validation_ptc: float) -> None:
        save_checkpoint(self.out / name, {n: t.net for n, t in self.teams.items()}, self.world,
                        self.metadata(validation_ptc))

    def save_config(self) -> None:
        (self.out / "config.json").write_text(json.dumps(asdict(self.cfg), indent=2) + "\n")

    def _status_line(self, recent, validation, steps_rate, upd_rate) -> str:
        p = self.progress
        phase = "prefill" if self.prefilling() else f"eps {self.epsilon():.3f}"
        val = f" | validation PTC {validation:.2f}" if validation is not None else ""
        return (f"[{p.elapsed / 60:6.1f} min] episodes {p.episodes} | env steps {p.env_steps} "
                f"({steps_rate:.0f}/s) | updates {p.updates} ({upd_rate:.1f}/s) | {phase} | "
                f"loss S {self.teams['scout'].last_loss:.4f} C {self.teams['cleaner'].last_loss:.4f}"
                f" | recent PTC {recent:.1f}{val}")
