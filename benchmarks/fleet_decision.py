"""Cost of one fleet decision of a DDDQL fleet by fleet size, on one thread.

A field step decides for one episode (E = 1): features, both teams' networks, masking. This
prints the median over interleaved rounds of ``policy.act`` for fleets of 1+1 up to 12+12
vehicles on generated harbours of 60 x 60 and 150 x 120 cells (32 launch cells), with Greedy's
decision on the same states as the baseline measured in the same run (the machine is shared).

The loop escape (policies/escape.py) costs nothing until an agent loops; then a decision also
looks up sailing distances for the fleet. The "+ escape" column is the median cost of that
look-up on the same states, so DDDQL + escape is the decision's cost while any agent escapes.

    python benchmarks/fleet_decision.py [--checkpoint scenario_B_greedy-guided] [--rounds 7]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from policies.dddql.policy import DDDQLPolicy
from policies.escape import LoopEscape
from policies.greedy import GreedyPolicy
from sim import CleanupEnv, WorldConfig
from sim.harbour import HarbourSpec, generate_harbour

FLEETS = ((1, 1), (2, 2), (4, 4), (8, 8), (12, 12))
MAPS = ((60, 60), (150, 120))


def time_act(policy, env: CleanupEnv, decisions: int) -> tuple[float, float]:
    """Median ms of ``decisions`` act() calls on the env's evolving state, and of the loop
    escape's sailing-distance look-up on the same states."""
    times, escape = [], []
    for _ in range(decisions):
        t0 = time.perf_counter()
        actions = policy.act(env.state)
        t1 = time.perf_counter()
        LoopEscape.goal_distance(env.state)
        times.append((t1 - t0) * 1e3)
        escape.append((time.perf_counter() - t1) * 1e3)
        env.step(actions)
    return statistics.median(times), statistics.median(escape)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default="scenario_B_greedy-guided")
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--decisions", type=int, default=20)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"DDDQL {args.checkpoint} vs Greedy, E = 1, one thread; median ms per fleet decision "
          f"(median of {args.rounds} rounds of {args.decisions} decisions)")
    for height, width in MAPS:
        grid = generate_harbour(1000, HarbourSpec(height=height, width=width, n_deploy=32))
        grid.water_paths  # noqa: B018  (the sailing table is built once per map, not per step)
        for scouts, cleaners in FLEETS:
            world = WorldConfig(n_scouts=scouts, n_cleaners=cleaners)
            rounds: dict[str, list[float]] = {"dddql": [], "greedy": [], "escape": []}
            for r in range(args.rounds):
                for name, policy in (("dddql", DDDQLPolicy(seed=0, checkpoint=args.checkpoint)),
                                     ("greedy", GreedyPolicy(seed=0))):
                    env = CleanupEnv(grid, world, n_envs=1, with_rewards=False)
                    env.reset(np.array([r]))
                    policy.reset(env.state)
                    act_ms, escape_ms = time_act(policy, env, args.decisions)
                    rounds[name].append(act_ms)
                    rounds["escape"].append(escape_ms)
            dddql, greedy, escape = (statistics.median(rounds[n]) for n in ("dddql", "greedy", "escape"))
            print(f"{grid.name} {height}x{width} fleet {scouts}+{cleaners:<2} "
                  f"({scouts + cleaners:2d} agents): DDDQL {dddql:7.2f} ms (+ escape {escape:5.2f})  "
                  f"Greedy {greedy:6.2f} ms  ({dddql / greedy:.1f}x)", flush=True)


if __name__ == "__main__":
    main()
