"""``trashfleet train``: the DDDQL teams on one map or a pool of maps (checkpoints, log,
learning curve). Maps come from ``--map`` (CSV maps, site YAMLs, ``generated:N``) or
``--site`` (a site's grid, deployment cells and fleet)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from .arguments import (
    SITE_SUFFIXES,
    add_world_arguments,
    config_arguments,
    config_from_arguments,
    load_map,
    load_site,
    site_fleet_world,
    world_config,
)
from .dispatch import CliError, register


def _train_arguments(parser: argparse.ArgumentParser) -> None:
    """Generated from TrainConfig's fields (their flags and help texts), plus --site, --resume
    and the world options."""
    from policies.dddql.train_config import NETWORK_FIELDS, TrainConfig

    config_arguments(parser, TrainConfig, required=("out",), skip=("world",))
    # unset until _network_shape: a fine-tune takes its --init checkpoint's
    parser.set_defaults(**dict.fromkeys(NETWORK_FIELDS))
    parser.add_argument("--site", metavar="YAML", help="train on this site: its grid, launch "
                        "cells and fleet (instead of --map; the same as --map YAML)")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out")
    add_world_arguments(parser)


def _run_train(args: argparse.Namespace) -> int:
    from policies.dddql.apex import trainer_for
    from policies.dddql.train import refuse_to_overwrite_a_run

    spec = _map_spec(args)
    maps, site_world = training_maps(spec, args.seed)
    world = world_config(args)
    paper = type(world)()
    changed = {k: v for k, v in world.model_dump().items() if getattr(paper, k) != v}
    cfg = train_config(args, world={**site_world, **changed}, map=spec)
    if args.resume and not (Path(args.out) / "train_state.pt").is_file():
        raise CliError(f"--resume: no train_state.pt in {args.out}")
    if not args.resume:
        try:  # before any table is built or Ray started
            refuse_to_overwrite_a_run(Path(args.out))
        except ValueError as exc:
            raise CliError(str(exc)) from None
    _check_memory(maps, cfg)
    try:
        trainer = trainer_for(maps, cfg, log=lambda line: print(line, flush=True))
        trainer.run(resume=args.resume)
    except ValueError as exc:  # e.g. --init with another network shape
        raise CliError(str(exc)) from None
    except ModuleNotFoundError as exc:
        if exc.name != "ray":
            raise
        raise CliError("--ray needs Ray: pip install -e '.[distributed]'") from None
    return 0


def train_config(args: argparse.Namespace, **fixed: Any) -> Any:
    """The TrainConfig of parsed ``train`` options (``fixed`` fields come from elsewhere),
    the network shape filled in as :func:`_network_shape` says."""
    from policies.dddql.train_config import TrainConfig

    _network_shape(args)
    return config_from_arguments(TrainConfig, args, **fixed)


def _network_shape(args: argparse.Namespace) -> None:
    """Fill the network options not given: from the --init checkpoint (a fine-tune keeps its
    starting fleet's shape), else TrainConfig's defaults. A given one that differs from the
    checkpoint's is refused when the networks are loaded."""
    import dataclasses

    from policies.dddql.checkpoint import load_checkpoint
    from policies.dddql.train_config import NETWORK_FIELDS, TrainConfig
    from policies.registry import SHIPPED_PREFIX

    shape = {f.name: f.default for f in dataclasses.fields(TrainConfig) if f.name in NETWORK_FIELDS}
    if args.init:
        try:
            checkpoint = load_checkpoint(args.init.removeprefix(SHIPPED_PREFIX))
        except (ValueError, OSError) as exc:
            raise CliError(f"--init {args.init}: {exc}") from None
        shape = dict(next(iter(checkpoint.networks.values())).config)
    for name in NETWORK_FIELDS:
        if getattr(args, name) is None:
            setattr(args, name, shape[name])


def _check_memory(maps: list[Any], cfg: Any) -> None:
    """Refuse a map too big for --envs episodes (with the largest fleet sampled) before any
    table is built."""
    from planner.site_memory import map_memory_problem
    from policies.dddql.curriculum import FleetSizes
    from sim import WorldConfig

    world = WorldConfig(**cfg.world)
    if cfg.fleet_sizes:
        sizes = FleetSizes.parse(cfg.fleet_sizes)
        world = world.model_copy(update={"n_scouts": sizes.scouts[1], "n_cleaners": sizes.cleaners[1]})
    for grid in maps:
        too_big = map_memory_problem(grid, world, n_envs=cfg.n_envs)
        if too_big is not None:
            raise CliError(f"{too_big} (--envs)")


def _map_spec(args: argparse.Namespace) -> str:
    if args.site and args.map:
        raise CliError("give --map or --site, not both (--map accepts site YAMLs too)")
    spec = args.site or args.map
    if not spec:
        raise CliError("give --map (CSV maps, site YAMLs, generated:N) or --site YAML")
    return str(spec)


def training_maps(spec: str, run_seed: int) -> tuple[list[Any], dict[str, Any]]:
    """The grids a ``--map`` spec names, and the world settings of its fleet when the spec is
    one site (its team sizes, speeds and camera radii), else none."""
    from policies.dddql.curriculum import (
        check_map_spec,
        generated_count,
        generated_training_maps,
        map_files,
    )

    try:
        check_map_spec(spec)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    grids, site_world = [], {}
    files = map_files(spec)
    for part in files:
        if part.endswith(SITE_SUFFIXES):
            site = load_site(part)
            grids.append(site.grid)
            if len(files) == 1 and not generated_count(spec):
                site_world = site_fleet_world(site)
        else:
            grids.append(load_map(part))
    return grids + generated_training_maps(generated_count(spec), run_seed), site_world


register("train", "train the DDDQL teams on maps (checkpoints, log, learning curve)",
         _train_arguments, _run_train)
