"""``trashfleet train``: the DDDQL teams on a map (checkpoints, log, learning curve)."""

from __future__ import annotations

import argparse
from pathlib import Path

from .arguments import (
    add_world_arguments,
    config_arguments,
    config_from_arguments,
    load_map,
    world_config,
)
from .dispatch import CliError, register


def _train_arguments(parser: argparse.ArgumentParser) -> None:
    """Generated from TrainConfig's fields (their flags and help texts), plus --resume and
    the world options."""
    from policies.dddql.train_config import TrainConfig

    config_arguments(parser, TrainConfig, required=("map", "out"), skip=("world",))
    parser.add_argument("--resume", action="store_true", help="continue the run in --out")
    add_world_arguments(parser)



def _run_train(args: argparse.Namespace) -> int:
    from policies.dddql.train import TrainConfig, Trainer

    grid = load_map(args.map)
    world = world_config(args)
    overrides = world.model_dump(exclude_unset=False)
    paper = type(world)()
    changed = {k: v for k, v in overrides.items() if getattr(paper, k) != v}
    cfg = config_from_arguments(TrainConfig, args, world=changed)
    if args.resume and not (Path(args.out) / "train_state.pt").is_file():
        raise CliError(f"--resume: no train_state.pt in {args.out}")
    Trainer(grid, cfg, log=lambda line: print(line, flush=True)).run(resume=args.resume)
    return 0


register("train", "train the DDDQL teams on a map (checkpoints, log, learning curve)",
         _train_arguments, _run_train)
