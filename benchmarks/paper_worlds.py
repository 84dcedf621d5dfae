"""A baseline on the paper's own 100 worlds, over many draws of our fluctuations and ties.

The paper's table is one run of the authors' code: one draw of its drift noise and of Greedy's
tie-breaks (they share one stream there) on the 100 worlds its evaluation script drew with
seed 3. ``trashfleet eval --episodes-from authors`` starts from those same worlds, but its
fluctuations and policy streams are ours, so one run is one draw of them and moves by 1-2 PTC
points (A) or 2-3 (B) from draw to draw. This prints every draw and their mean beside the
paper's figure: the mean is what to compare with the table; a single draw is not.

    python benchmarks/paper_worlds.py [--policy greedy] [--preset authors_code]
        [--draws 32] [--first-seed 3] [--authors-seed 3] [--maps DIR]

Needs the paper's maps (``../shared/anchor_maps``, or ``--maps``); about 3 s a draw a map.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from policies.evaluation import evaluate, paper_rows
from sim import Grid, WorldConfig, load_grid

PAPER_MAPS = ("acoruna_port.csv", "comb_port.csv")
# registered policy -> its row in the paper's table
PAPER_NAMES = {"greedy": "Greedy", "greedy_authors_code": "Greedy", "pso": "PSO",
               "lawn_mower": "Lawn mower", "random_walker": "Random walker"}


def draw_ptcs(grid: Grid, policy: str, config: WorldConfig, seeds: range,
              authors_seed: int) -> list[float]:
    """Final PTC of each draw (evaluation seed ``s`` in ``seeds``) on the authors' worlds."""
    return [
        float(evaluate(grid, policy, episodes=100, seed=s, config=config, episodes_from="authors",
                       authors_seed=authors_seed).row()["ptc"])
        for s in seeds
    ]


def paper_ptc(map_name: str, policy: str) -> float | None:
    """The paper's PTC for ``policy`` on ``map_name`` (None where the table has no row)."""
    wanted = PAPER_NAMES.get(policy)
    return next((row["ptc"] for row in paper_rows(map_name) if row["algorithm"] == wanted), None)


def summary(ptcs: list[float], paper: float | None) -> str:
    """Mean, spread and standard error of the draws, and the mean's distance to the paper."""
    mean = statistics.mean(ptcs)
    sd = statistics.stdev(ptcs) if len(ptcs) > 1 else float("nan")
    versus = "" if paper is None else f"; paper {paper:.2f}, mean - paper {mean - paper:+.2f}"
    return (f"mean {mean:.2f} over {len(ptcs)} draws (sd of a draw {sd:.2f}, of the mean "
            f"{sd / len(ptcs) ** 0.5:.2f}; {min(ptcs):.2f} to {max(ptcs):.2f}){versus}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default="greedy")
    parser.add_argument("--preset", default="authors_code")
    parser.add_argument("--draws", type=int, default=32)
    parser.add_argument("--first-seed", type=int, default=3, help="draws use seeds N, N+1, ... (3)")
    parser.add_argument("--authors-seed", type=int, default=3, help="the authors' SEED (their table: 3)")
    parser.add_argument("--maps", type=Path, default=ROOT.parent / "shared" / "anchor_maps")
    args = parser.parse_args()
    if args.draws < 1:
        sys.exit(f"paper_worlds: --draws must be at least 1, got {args.draws}")
    missing = [name for name in PAPER_MAPS if not (args.maps / name).is_file()]
    if missing:
        sys.exit(f"paper_worlds: {', '.join(missing)} not found in {args.maps}; pass --maps DIR")
    config = WorldConfig.preset(args.preset)
    seeds = range(args.first_seed, args.first_seed + args.draws)
    print(f"{args.policy}, preset {args.preset}, the authors' worlds of seed {args.authors_seed}, "
          f"draws with seeds {seeds.start}..{seeds.stop - 1}")
    for name in PAPER_MAPS:
        grid = load_grid(args.maps / name)
        ptcs = draw_ptcs(grid, args.policy, config, seeds, args.authors_seed)
        print(f"{grid.name}: " + " ".join(f"{p:.2f}" for p in ptcs))
        print(f"  {summary(ptcs, paper_ptc(grid.name, args.policy))}")


if __name__ == "__main__":
    main()
