"""Env steps per second of the batched simulator with random valid actions.

Prints, for E = 1, 64, 256, 1024 and a 2+2 fleet on a paper map:
  (a) step + all agents' observations built (+ rewards, the training path),
  (b) step without observations, rewards or model history (the heuristics' path),
each also with the random valid actions' conflict masking included, and the ratio against
the targets (a) 25,000 and (b) 100,000 env steps/s. An "env step" is one episode advanced
one step, so a batched step of E episodes counts E.

    python benchmarks/env_throughput.py [--map ../shared/anchor_maps/acoruna_port.csv]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from sim import CleanupEnv, load_grid
from sim.moves import pick_random

DEFAULT_MAP = Path(__file__).resolve().parents[2] / "shared" / "anchor_maps" / "acoruna_port.csv"
TARGETS = {"a": 25_000, "b": 100_000}


def measure(grid, n_envs: int, with_obs: bool, seconds: float) -> tuple[float, float]:
    """(env steps/s of env.step [+observe] alone, env steps/s including action choice)."""
    # the heuristics' path keeps no Y_hat history (they never read it) and computes no rewards
    env = CleanupEnv(grid, n_envs=n_envs, with_rewards=with_obs, history=with_obs)
    env.reset(np.arange(n_envs))
    rng = np.random.default_rng(0)
    def choose(_a, allowed, _t):
        return pick_random(allowed, rng)

    env_time = total_time = 0.0
    steps = 0
    env.observe() if with_obs else None  # first touch of the buffers
    while total_time < seconds:
        t0 = time.perf_counter()
        actions = env.state.decide(choose)
        t1 = time.perf_counter()
        env.step(actions)
        if with_obs:
            env.observe()
        t2 = time.perf_counter()
        env_time += t2 - t1
        total_time += t2 - t0
        steps += 1
        if (env.t >= env.config.episode_length).all():
            env.reset(np.arange(n_envs) + steps)
    return steps * n_envs / env_time, steps * n_envs / total_time


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--map", default=str(DEFAULT_MAP))
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--sizes", default="1,64,256,1024")
    args = parser.parse_args()
    grid = load_grid(args.map)
    print(f"map {grid.name} {grid.shape}, fleet 2 scouts + 2 cleaners, {args.seconds:.0f} s per row")
    print(f"{'path':<28}{'E':>6}{'env only /s':>14}{'with masking /s':>18}{'vs target':>11}")
    best = {"a": 0.0, "b": 0.0}
    for label, key, with_obs in (("(a) step+obs+rewards", "a", True), ("(b) step, no obs", "b", False)):
        for n_envs in (int(s) for s in args.sizes.split(",")):
            env_rate, full_rate = measure(grid, n_envs, with_obs, args.seconds)
            best[key] = max(best[key], env_rate)
            ratio = env_rate / TARGETS[key]
            print(f"{label:<28}{n_envs:>6}{env_rate:>14,.0f}{full_rate:>18,.0f}{ratio:>10.2f}x")
    for key, value in best.items():
        print(f"best ({key}): {value:,.0f} env steps/s = {value / TARGETS[key]:.2f} x target {TARGETS[key]:,}")


if __name__ == "__main__":
    main()
