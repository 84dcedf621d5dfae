"""The evaluation protocol behind the paper's table (docs/world.md, "Evaluation protocol").

Every policy is run on the same episodes: episode ``i`` of an evaluation with seed ``s`` resets
the world from :func:`evaluation_seeds` ``(s, n)[i]``, so K, the source, the items, the wind,
the start permutation and every step's fluctuation are identical for every algorithm (the world
owns its random streams; a policy's own generator never touches them).

A policy's randomness (tie breaking, PSO's draws, headings) is one stream per episode, seeded from
the policy's seed (the evaluation seed) and the episode's key (:mod:`policies.base`), so every
per-episode result is the same whatever ``batch`` is: batching changes timing only.

The paper's own episodes. With ``episodes_from="authors"`` the start cells and the trash (K,
source, items, wind) are those the authors' evaluation script drew for its seed
(:mod:`sim.initial_conditions`), and only the fluctuations come from the world seeds.

Seed rule. Evaluation seeds live in their own range: ``EVAL_SEED_BASE + s * MAX_EPISODES + i``
with ``EVAL_SEED_BASE = 10**17``. Training must draw its episode seeds below ``EVAL_SEED_BASE``
(check with :func:`is_evaluation_seed`), so an evaluated episode is never one seen in training.
The world hashes the integer through ``numpy.random.SeedSequence``, so consecutive seeds give
independent streams.

Timing. Only ``policy.act`` is timed (``time.perf_counter``); the figure reported is the act
wall time divided by the number of episodes stepped together, i.e. ms per fleet decision
amortised over a batch of E. The un-batched figure (E = 1), closer to what the field planner
pays per step, can be measured as well.

Curves. ``ptc``, ``mse_paper`` and ``mse_plain`` are (episodes, T + 1) arrays: column ``t`` is
the value after ``t`` steps (column 0 right after reset), so the last column is the table value.
Once an episode has no trash left it is done and its curves (and the recorded paths) hold their
last value.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sim import CleanupEnv, Grid, WorldConfig
from sim.initial_conditions import InitialConditions, authors_initial_conditions
from sim.metrics import mean_ci, mse_paper, mse_plain

from .base import Policy
from .registry import make_policy

EVAL_SEED_BASE = 10**17
MAX_EPISODES = 10**6  # episodes per evaluation seed before two evaluation seeds would overlap
RESULT_FORMAT = "trashfleet-eval/1"
_CURVES = ("ptc", "mse_paper", "mse_plain")

PolicyFactory = Callable[[int | None], Policy]

# The paper's table (README.md), final step, 100 episodes; its "MSE" is the paper-convention
# figure (compare with ``mse_paper``). Columns: algorithm, PTC, CI, MSE, CI, ms/decision.
_PAPER_COLUMNS = ("algorithm", "ptc", "ptc_ci", "mse", "mse_ci", "ms")
_PAPER_A = [
    ("DDDQL", 95.83, 0.94, 0.0018, 0.0004, "19.24 (GPU)"),
    ("DDDQL + Greedy", 96.49, 0.67, 0.0026, 0.0005, "19.36 (GPU)"),
    ("Random walker", 21.07, 3.67, 0.0272, 0.0031, "0.15"),
    ("Lawn mower", 14.41, 3.28, 0.0316, 0.0038, "0.15"),
    ("PSO", 85.82, 3.45, 0.0066, 0.0015, "0.36"),
    ("Greedy", 93.56, 3.66, 0.0032, 0.0019, "1.33"),
]
_PAPER_B = [
    ("DDDQL", 85.28, 4.00, 0.0040, 0.0009, "19.24 (GPU)"),
    ("DDDQL + Greedy", 91.13, 2.38, 0.0032, 0.0007, "19.36 (GPU)"),
    ("Random walker", 23.19, 4.42, 0.0308, 0.0039, "0.15"),
    ("Lawn mower", 17.03, 4.29, 0.0330, 0.0045, "0.15"),
    ("PSO", 67.19, 6.80, 0.0176, 0.0041, "0.36"),
    ("Greedy", 72.11, 7.10, 0.0126, 0.0037, "1.33"),
]
PAPER_TABLE: dict[str, list[dict[str, Any]]] = {
    name: [dict(zip(_PAPER_COLUMNS, row, strict=True)) for row in rows]
    for name, rows in (("scenario_A", _PAPER_A), ("scenario_B", _PAPER_B))
}


def evaluation_seeds(seed: int, episodes: int) -> np.ndarray:
    """The world seeds of an evaluation: ``EVAL_SEED_BASE + seed * MAX_EPISODES + i``."""
    if not 0 <= seed < (2**63 - 1 - EVAL_SEED_BASE) // MAX_EPISODES:
        raise ValueError(f"evaluation seed must be a non-negative integer below 9.2e12, got {seed}")
    if not 0 < episodes <= MAX_EPISODES:
        raise ValueError(f"episodes must be between 1 and {MAX_EPISODES}, got {episodes}")
    return EVAL_SEED_BASE + seed * MAX_EPISODES + np.arange(episodes, dtype=np.int64)


def is_evaluation_seed(world_seed: int | np.ndarray) -> bool | np.ndarray:
    """True for world seeds reserved to evaluation (training must never reset from one)."""
    return np.asarray(world_seed) >= EVAL_SEED_BASE


@dataclass
class EvalResult:
    """Everything one policy's evaluation produced (arrays are numpy; ``to_json`` lists them).

    Attributes:
        policy: the policy's name.
        map_name: the grid's name (the sidecar's ``name``, e.g. ``scenario_A``).
        seed: the evaluation seed; ``seeds`` the per-episode world seeds derived from it.
        totals: (n,) K per episode.
        starts: (n, N) flat start cell of each vehicle per episode.
        ptc, mse_paper, mse_plain: (n, T + 1) curves, column t after t steps.
        steps_to_done: (n,) step at which all trash was collected, or -1 if it never was.
        ms_per_decision: act wall time per fleet decision, amortised over a batch of ``batch``.
        ms_per_decision_unbatched: the same with one episode at a time (None if not measured).
        wall_s: wall time of the whole evaluation (all steps, metrics included).
        recorded_episode: index of the episode whose paths were kept.
        paths: (T + 1, N) flat cells of the recorded episode; holds once it is done.
        final_truth: (H, W) ground-truth counts of the recorded episode at the end.
        teams: (N,) team of each vehicle (0 scout, 1 cleaner).
        config: the WorldConfig as a dict.
        episodes_from: ``ours`` or ``authors`` (where the initial conditions came from).
        authors_seed: the authors' seed they were drawn with (None for ``ours``).
    """

    policy: str
    map_name: str
    seed: int
    seeds: np.ndarray
    totals: np.ndarray
    starts: np.ndarray
    ptc: np.ndarray
    mse_paper: np.ndarray
    mse_plain: np.ndarray
    steps_to_done: np.ndarray
    ms_per_decision: float
    batch: int
    wall_s: float
    recorded_episode: int
    paths: np.ndarray
    final_truth: np.ndarray
    teams: np.ndarray
    config: dict[str, Any] = field(default_factory=dict)
    ms_per_decision_unbatched: float | None = None
    episodes_from: str = "ours"
    authors_seed: int | None = None

    @property
    def episodes(self) -> int:
        return int(self.seeds.size)

    def final(self, metric: str) -> np.ndarray:
        """(n,) value of a curve (``ptc``, ``mse_paper``, ``mse_plain``) at the last step."""
        return getattr(self, metric)[:, -1]

    def row(self) -> dict[str, Any]:
        """The paper-style table row: final-step mean and 95% CI (1.96 std / sqrt(n))."""
        out: dict[str, Any] = {"algorithm": self.policy, "episodes": self.episodes}
        for metric in _CURVES:
            mean, ci = mean_ci(self.final(metric))
            out[metric], out[f"{metric}_ci"] = float(mean), float(ci)
        out["ms_per_decision"] = self.ms_per_decision
        out["batch"] = self.batch
        out["episodes_from"] = self.episodes_from
        out["authors_seed"] = self.authors_seed
        out["ms_per_decision_unbatched"] = self.ms_per_decision_unbatched
        return out

    def to_dict(self) -> dict[str, Any]:
        """Machine-readable form: the row plus every per-episode value and curve."""
        out: dict[str, Any] = {"format": RESULT_FORMAT, "row": self.row()}
        for name, value in self.__dict__.items():
            out[name] = value.tolist() if isinstance(value, np.ndarray) else value
        return out

    def to_json(self, path: str | Path | None = None) -> str:
        """JSON text of :meth:`to_dict`; also written to ``path`` when given."""
        text = json.dumps(self.to_dict())
        if path is not None:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            Path(path).write_text(text)
        return text

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> EvalResult:
        """Inverse of :meth:`to_dict` (the ``format`` and ``row`` keys are derived, dropped)."""
        kwargs = {k: v for k, v in data.items() if k not in ("format", "row")}
        for name in ("seeds", "totals", "starts", "steps_to_done", "paths", "final_truth", "teams"):
            kwargs[name] = np.asarray(kwargs[name], np.int64)
        for name in _CURVES:
            kwargs[name] = np.asarray(kwargs[name], float)
        return cls(**kwargs)


def _policy_factory(policy: str | PolicyFactory) -> tuple[str, PolicyFactory]:
    if isinstance(policy, str):
        make_policy(policy, seed=0)  # fail now, with the registry's message, on an unknown name
        return policy, lambda seed: make_policy(policy, seed=seed)
    name = getattr(policy, "name", None) or getattr(policy, "__name__", "policy")
    return str(name), policy


class _Progress:
    """Optional rich progress bar over all simulated steps of one evaluation."""

    def __init__(self, progress: Any, label: str, total: int):
        self._own = progress is True
        self._bar = None
        if progress is True:
            from rich.progress import Progress

            self._bar = Progress(transient=True)
            self._bar.start()
        elif progress:
            self._bar = progress  # a caller's rich.progress.Progress, already started
        self._task = self._bar.add_task(label, total=total) if self._bar else None

    def advance(self, steps: int = 1) -> None:
        if self._bar is not None:
            assert self._task is not None  # a bar always has its task
            self._bar.advance(self._task, steps)

    def close(self) -> None:
        if self._bar is not None and self._own:
            self._bar.stop()
        elif self._bar is not None:
            assert self._task is not None
            self._bar.remove_task(self._task)


@dataclass
class _Chunk:
    """What one batch of episodes produced, before the batches are stitched together."""

    totals: np.ndarray
    starts: np.ndarray
    curves: dict[str, np.ndarray]
    steps_to_done: np.ndarray
    act_s: float
    paths: np.ndarray | None = None
    final_truth: np.ndarray | None = None


def _run_chunk(
    grid: Grid,
    config: WorldConfig,
    policy: Policy,
    seeds: np.ndarray,
    record: int | None,
    bar: _Progress | None,
    initial: list[InitialConditions] | None = None,
) -> _Chunk:
    """Step a batch of episodes to the horizon; ``record`` is the index whose paths are kept."""
    n, steps = len(seeds), config.episode_length
    env = CleanupEnv(grid, config, n_envs=n, with_rewards=False)
    env.reset(seeds, initial=initial)
    policy.reset(env.state)
    curves = {k: np.zeros((n, steps + 1)) for k in _CURVES}
    _measure(env, curves, 0, np.ones(n, bool))
    paths = np.zeros((steps + 1, env.fleet.n), np.int64) if record is not None else None
    if paths is not None:
        paths[0] = env.positions[record]
    starts, totals = env.positions.copy(), env.trash.total.copy()
    steps_to_done = np.full(n, -1, np.int64)
    act_s = 0.0
    for t in range(1, steps + 1):
        live = env.trash.remaining > 0  # episodes still running before this step
        tic = time.perf_counter()
        actions = policy.act(env.state)
        act_s += time.perf_counter() - tic
        env.step(actions)
        _measure(env, curves, t, live)
        steps_to_done[live & (env.trash.remaining == 0)] = t
        if paths is not None:
            paths[t] = env.positions[record] if live[record] else paths[t - 1]
        if bar is not None:
            bar.advance(n)  # total counts episode-steps
    final_truth = env.truth_counts()[record] if record is not None else None
    return _Chunk(totals, starts, curves, steps_to_done, act_s, paths, final_truth)


def _measure(env: CleanupEnv, curves: dict[str, np.ndarray], t: int, live: np.ndarray) -> None:
    """Write column t of every curve; finished episodes keep column t - 1."""
    truth, model = env.truth_counts(), env.model_counts()
    values = {
        "ptc": env.ptc,
        "mse_paper": mse_paper(truth, model),
        "mse_plain": mse_plain(truth, model),
    }
    for name, value in values.items():
        curves[name][:, t] = np.where(live, value, curves[name][:, t - 1]) if t else value


def evaluate(
    grid: Grid,
    policy: str | PolicyFactory,
    episodes: int = 100,
    seed: int = 3,
    config: WorldConfig | None = None,
    batch: int | None = None,
    progress: Any = None,
    unbatched_episodes: int = 0,
    record_episode: int = 0,
    episodes_from: str = "ours",
    authors_seed: int | None = None,
) -> EvalResult:
    """Run the evaluation protocol for one policy.

    Args:
        grid: the map.
        policy: a registered policy name, or a factory ``seed -> Policy``.
        episodes: number of evaluation episodes (the paper: 100).
        seed: evaluation seed; episodes come from :func:`evaluation_seeds` ``(seed, episodes)``.
        config: world parameters (default ``WorldConfig.preset("paper")``).
        batch: episodes stepped together (default: all of them at once).
        progress: True for a rich progress bar, a started ``rich.progress.Progress`` to add a
            task to, or None/False for none.
        unbatched_episodes: if > 0, also time decisions with one episode at a time over the
            first this-many episodes (timing only: the metrics come from the batched run).
        record_episode: the episode whose vehicle paths and final trash are kept for plots.
        episodes_from: ``ours`` (each episode drawn from its world seed) or ``authors`` (the
            start cells and trash of the authors' evaluation with seed ``seed``, the paper's
            own worlds; the fluctuations still come from the world seeds).
        authors_seed: with ``episodes_from="authors"``, the authors' seed to draw them with
            (default ``seed``): another ``seed`` then redraws only our streams on the same worlds.

    Returns:
        The per-episode results, curves, timing and the recorded episode.
    """
    config = config or WorldConfig.preset("paper")
    name, factory = _policy_factory(policy)
    seeds = evaluation_seeds(seed, episodes)
    batch = min(batch or episodes, episodes)
    if not 0 <= record_episode < episodes:
        raise ValueError(f"record_episode must be in 0..{episodes - 1}, got {record_episode}")
    if episodes_from == "authors" and authors_seed is None:
        authors_seed = seed
    initial = _initial_conditions(episodes_from, grid, config, authors_seed, episodes)
    # The policy's streams are derived from the evaluation seed and each episode's key, so
    # reruns, and runs with another batch, give identical episodes.
    policy_obj = factory(seed)
    bar = _Progress(progress, f"{name} on {grid.name}", episodes * config.episode_length)
    start = time.perf_counter()
    chunks = []
    try:
        for lo in range(0, episodes, batch):
            part = seeds[lo : lo + batch]
            record = record_episode - lo if lo <= record_episode < lo + len(part) else None
            given = None if initial is None else initial[lo : lo + len(part)]
            chunks.append(_run_chunk(grid, config, policy_obj, part, record, bar, given))
    finally:
        bar.close()
    wall = time.perf_counter() - start
    unbatched = _time_unbatched(grid, config, factory, seed, seeds[:unbatched_episodes], initial)
    recorded = next(c for c in chunks if c.paths is not None)
    assert recorded.paths is not None and recorded.final_truth is not None  # kept together
    fleet = config.fleet()
    return EvalResult(
        policy=name,
        map_name=grid.name,
        seed=seed,
        seeds=seeds,
        totals=np.concatenate([c.totals for c in chunks]),
        starts=np.concatenate([c.starts for c in chunks]),
        **{k: np.concatenate([c.curves[k] for c in chunks]) for k in _CURVES},
        steps_to_done=np.concatenate([c.steps_to_done for c in chunks]),
        ms_per_decision=1000.0 * sum(c.act_s for c in chunks) / (episodes * config.episode_length),
        batch=batch,
        wall_s=wall,
        recorded_episode=record_episode,
        paths=recorded.paths,
        final_truth=recorded.final_truth,
        teams=fleet.team.copy(),
        config=config.model_dump(),
        ms_per_decision_unbatched=unbatched,
        episodes_from=episodes_from,
        authors_seed=authors_seed if episodes_from == "authors" else None,
    )


EPISODE_SOURCES = ("ours", "authors")


def _initial_conditions(
    episodes_from: str, grid: Grid, config: WorldConfig, authors_seed: int | None, episodes: int
) -> list[InitialConditions] | None:
    """The given initial conditions of an evaluation (None: each drawn from its world seed)."""
    if episodes_from not in EPISODE_SOURCES:
        raise ValueError(f"episodes_from must be one of {EPISODE_SOURCES}, got {episodes_from!r}")
    if episodes_from == "ours":
        return None
    if authors_seed is None or authors_seed < 0:
        raise ValueError(f"the authors' seed must be a non-negative integer, got {authors_seed}")
    return authors_initial_conditions(grid, config, config.fleet().n, authors_seed, episodes)


def _time_unbatched(
    grid: Grid, config: WorldConfig, factory: PolicyFactory, seed: int, seeds: np.ndarray,
    initial: list[InitialConditions] | None = None,
) -> float | None:
    """ms per fleet decision with E = 1 over the given episodes (None when none are given)."""
    if len(seeds) == 0:
        return None
    policy = factory(seed)
    act_s = sum(
        _run_chunk(grid, config, policy, seeds[i : i + 1], None, None,
                   None if initial is None else initial[i : i + 1]).act_s
        for i in range(len(seeds))
    )
    return 1000.0 * act_s / (len(seeds) * config.episode_length)


def paper_rows(map_name: str) -> list[dict[str, Any]]:
    """The paper's reference rows for ``scenario_A`` / ``scenario_B`` (empty for other maps)."""
    return PAPER_TABLE.get(map_name, [])
