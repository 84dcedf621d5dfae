"""Training throughput: the single-process trainer against the Ape-X learner on Ray with 1 and
2 actors, measured in the same run on the same maps and settings.

Prints, for each layout, env steps/s and updates/s over a fixed wall time after start-up (Ray's
start and the actors' first map tables are not counted), and each against the single-process
figure. On a 2-core machine the Ray layouts share the cores with the learner: the figures say
what the layout costs here, a cluster adds cores.

    python benchmarks/train_throughput.py [--seconds 60] [--map MAP.csv] [--envs 16]

The default map is one generated 60 x 60 harbour (seed 1000) with the paper's fleet, so that
no layout pays for a new map's tables inside the measured time.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # Ray on loopback only

from planner.cli.train import training_maps  # after the Ray setting above
from policies.dddql.apex import trainer_for
from policies.dddql.train_config import TrainConfig
from sim.harbour import HarbourSpec, generate_harbour


def measure(maps: list, cfg: TrainConfig, seconds: float) -> tuple[float, float]:
    """(env steps/s, updates/s) of ``seconds`` of the loop, after one warm-up round."""
    trainer = trainer_for(maps, cfg, log=lambda _line: None)
    trainer.start_acting()
    trainer.advance()  # first tables built, first chunks in
    p = trainer.progress
    steps0, updates0, t0 = p.env_steps, p.updates, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        trainer.advance()
    dt = time.perf_counter() - t0
    rates = ((p.env_steps - steps0) / dt, (p.updates - updates0) / dt)
    if cfg.ray:
        import ray

        for actor in trainer._actors:
            ray.kill(actor)
    return rates


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--map", default="", help="a CSV map (default: a generated harbour)")
    parser.add_argument("--envs", type=int, default=16)
    parser.add_argument("--scalar-set", default="explore-hints")
    args = parser.parse_args()
    maps = (training_maps(args.map, run_seed=0)[0] if args.map else
            [generate_harbour(1000, HarbourSpec(height=60, width=60))])
    base = dict(map=args.map or maps[0].name, variant="plain", n_envs=args.envs, buffer=50_000,
                learning_starts=500, slots=2, scalar_set=args.scalar_set,
                eval_every_seconds=1e9, checkpoint_every_seconds=1e9, save_replay=False,
                budget_seconds=1e9)
    layouts = [("single process", {}), ("Ray, 1 actor", {"ray": "auto", "ray_actors": 1}),
               ("Ray, 2 actors", {"ray": "auto", "ray_actors": 2})]
    print(f"map {', '.join(f'{g.name} {g.shape}' for g in maps)}, {args.envs} episodes per "
          f"actor, scalar set {args.scalar_set}, {args.seconds:.0f} s each")
    single = None
    for label, extra in layouts:
        with tempfile.TemporaryDirectory() as out:
            steps, updates = measure(maps, TrainConfig(out=out, **base, **extra), args.seconds)
        single = single or (steps, updates)
        print(f"{label:15s} env steps/s {steps:8.1f} ({steps / single[0]:.2f}x)   "
              f"updates/s {updates:6.2f} ({updates / max(single[1], 1e-9):.2f}x)", flush=True)


if __name__ == "__main__":
    main()
