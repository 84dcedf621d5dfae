"""Every knob of a DDDQL training run, declared once: the field, its default, its command-line
flag and help (``trashfleet train`` is generated from :class:`TrainConfig`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from .curriculum import FleetSizes
from .features import SCALAR_SETS, n_scalars

TRAIN_SEED_LIMIT = 10**16
VARIANTS = ("plain", "greedy-guided")


def knob(default: Any, help: str, *, flag: str | None = None, kind: str | None = None,
         choices: Sequence[str] | None = None) -> Any:
    """A TrainConfig field with its command-line flag and help text: ``trashfleet train`` is
    generated from these (one declaration per knob). ``flag`` defaults to the field name with
    dashes; ``kind`` "duration" takes 2h / 45m / 90s for seconds, "negate" makes a True
    default a --no-... switch and "switch" a False default a flag that sets it."""
    return field(default=default,
                 metadata={"help": help, "flag": flag, "kind": kind, "choices": choices})


@dataclass
class TrainConfig:
    """Every knob of a training run (saved with its checkpoints)."""

    map: str = knob("", "training maps, comma-separated: 0/1 CSV maps (1 = water, YAML sidecar), "
                    "site YAMLs and generated:N (N generated harbours from the training seeds)")
    fleet_sizes: str = knob("", "fleets to sample per map, SCOUTSxCLEANERS ranges such as 1-6x1-6 "
                            "(default: the world's fleet, 2x2)")
    slots: int = knob(1, "maps stepped at once; --envs episodes are shared among them")
    init: str = knob("", "start from this fleet checkpoint's networks (a path or dddql:NAME); "
                     "--channels, --hidden and --scalar-set then default to the checkpoint's")
    variant: str = knob("greedy-guided", "exploration: plain (epsilon-greedy, random moves) or "
                        "greedy-guided (half Greedy, half random; replay prefilled by Greedy)",
                        choices=VARIANTS)
    out: str = knob("runs/dddql", "run folder (log, checkpoints, curves)")
    budget_seconds: float = knob(2 * 3600.0, "wall-clock budget, e.g. 2h or 45m",
                                 flag="--budget", kind="duration")
    max_env_steps: int = knob(0, "step budget (0: none)")
    seed: int = knob(0, "training seed (episodes, networks, exploration)")
    n_envs: int = knob(32, "episodes stepped at once", flag="--envs")
    buffer: int = knob(300_000, "replay size per team (transitions)")
    batch: int = knob(128, "transitions per update")
    lr: float = knob(1e-4, "learning rate")
    lr_end: float | None = knob(None, "learning rate at the end of the budget (default: --lr, "
                                "constant)")
    lr_decay_start: float = knob(0.0, "fraction of the budget where the linear lr decay starts")
    gamma: float = knob(0.99, "discount")
    n_step: int = knob(1, "steps summed in each stored return (targets bootstrap with "
                       "gamma**n_step)")
    alpha: float = knob(0.2, "prioritized replay: priority exponent")
    beta0: float = knob(0.4, "prioritized replay: initial importance-sampling exponent")
    eps_start: float = knob(1.0, "exploration probability at the start")
    eps_end: float = knob(0.05, "exploration probability at the end of its decay")
    eps_fraction: float = knob(0.5, "fraction of the budget over which epsilon decays")
    updates_per_step: int = knob(1, "updates per team per batched env step")
    target_every: int = knob(1000, "updates between target-network copies")
    reward_scale: float = knob(0.02, "rewards are multiplied by this (keeps Q near 1)")
    prefill_share: float = knob(0.2, "greedy-guided: share of each replay filled by Greedy "
                                "first")
    learning_starts: int = knob(5_000, "plain: transitions per team before learning")
    eval_every_seconds: float = knob(300.0, "validation interval", flag="--eval-every",
                                     kind="duration")
    eval_episodes: int = knob(32, "validation episodes per evaluation")
    checkpoint_every_seconds: float = knob(600.0, "checkpoint interval",
                                           flag="--checkpoint-every", kind="duration")
    save_replay: bool = knob(True, "do not write the replay with checkpoints (resume refills "
                             "it)", flag="--no-replay-save", kind="negate")
    threads: int = knob(1, "torch CPU threads")
    ray: str = knob("", "train on Ray in the Ape-X layout: 'auto' starts a local instance on "
                    "127.0.0.1, an address (host:6379 or ray://host:10001) joins a cluster; "
                    "needs the distributed extra")
    ray_actors: int = knob(2, "Ray: acting processes, one CPU each, --envs episodes each")
    rollout_steps: int = knob(10, "Ray: batched env steps an actor sends per chunk")
    weights_every: int = knob(100, "Ray: learner updates between weight broadcasts")
    act_escape: bool = knob(False, "act with the loop escape, as the flown fleet does (the "
                            "replay then holds the states that fleet visits; validation always "
                            "flies with it)", kind="switch")
    channels: int = knob(32, "network: convolution channels")
    hidden: int = knob(256, "network: hidden units")
    scalar_set: str = knob("base", "network scalars: base (4), move-hints (+ d(p) now and per "
                           "move), path-hints (the same on sailing distance) or explore-hints "
                           "(path hints + sailing distance to uncovered water)",
                           choices=tuple(sorted(SCALAR_SETS)))
    world: dict = field(default_factory=dict)  # WorldConfig overrides (--preset, --set)

    def __post_init__(self) -> None:
        if self.lr_end is None:
            self.lr_end = self.lr
        if self.variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got '{self.variant}'")
        if not 0.0 <= self.lr_decay_start < 1.0:
            raise ValueError(f"lr_decay_start must be in [0, 1), got {self.lr_decay_start}")
        if self.n_step < 1:
            raise ValueError(f"n_step must be at least 1, got {self.n_step}")
        n_scalars(self.scalar_set)  # raises on an unknown set
        if self.fleet_sizes:
            FleetSizes.parse(self.fleet_sizes)  # raises naming what is expected
        if self.ray and (self.ray_actors < 1 or self.rollout_steps < 1 or self.weights_every < 1):
            raise ValueError("ray_actors, rollout_steps and weights_every must be at least 1")
        if self.slots < 1:
            raise ValueError(f"slots must be at least 1, got {self.slots}")
        if self.eval_episodes < 1:
            raise ValueError(f"eval_episodes must be at least 1, got {self.eval_episodes}")


# the network's shape: a fine-tune takes its --init checkpoint's
NETWORK_FIELDS = ("channels", "hidden", "scalar_set")
