"""The default simulated mission on real ArduPilot Rover SITL boats and on our mock boats.

Runs ``simulate`` (what ``trashfleet sim`` runs) on the embedded default site twice, once per
autopilot, at the same speed-up and seed, and prints for each: wall time, the time from start
to the first step (boot + start-up), steps completed, PTC, the median step length in simulated seconds (a
step ends when the slowest boat arrives) and how far any boat got from where it started. The ArduPilot run needs
../shared/sitl/ardurover (or --ardurover); each of its boats uses ~0.2-0.45 of a CPU core, so
on a 2-core machine keep the speed-up at about 25x for four boats.

    python benchmarks/ardupilot_mission.py [--steps 150] [--speedup 25] [--ardurover PATH]
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bridge import distance_m
from planner.mission_log import read_log
from planner.simulate import SimOptions, simulate
from planner.site import default_site_path, load_site

DEFAULT_ARDUROVER = ROOT.parent / "shared" / "sitl" / "ardurover"


def farthest_m(log_path: Path) -> float:
    """How far any boat got from where it started, metres."""
    log = read_log(log_path)
    start = log.steps[0]["positions"]
    return max(distance_m(*first, *now) for step in log.steps
               for first, now in zip(start, step["positions"], strict=True))


async def one_run(autopilot: str, args: argparse.Namespace, out: Path) -> dict[str, float]:
    site = load_site(default_site_path())
    options = SimOptions(out=out, speedup=args.speedup, seed=args.seed, steps=args.steps,
                         free_ports=True, autopilot=autopilot,
                         ardurover=args.ardurover if autopilot == "ardupilot" else None)
    started = time.time()
    report = await simulate(site, options)
    planned = [s["planned"] for s in read_log(out / "mission.jsonl").steps]
    step_wall = statistics.median(b - a for a, b in itertools.pairwise(planned))
    return {"wall_s": report.wall_s, "to_first_step_s": planned[0] - started,
            "steps": report.steps, "ptc": report.ptc, "step_sim_s": step_wall * args.speedup,
            "farthest_m": farthest_m(out / "mission.jsonl"), "reason": report.reason}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=150)
    parser.add_argument("--speedup", type=float, default=25.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--ardurover", type=Path, default=DEFAULT_ARDUROVER)
    args = parser.parse_args()
    if not args.ardurover.is_file():
        print(f"no ArduPilot SITL binary at {args.ardurover} (give --ardurover)")
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        results = {name: asyncio.run(one_run(name, args, Path(tmp) / name))
                   for name in ("mock", "ardupilot")}
    print(f"{args.steps} steps of the default site at {args.speedup:g}x, seed {args.seed}")
    print(f"{'':10} {'wall s':>8} {'to step 1 s':>12} {'steps':>6} {'PTC %':>6} "
          f"{'step sim s':>10} {'farthest m':>11}  end")
    for name, r in results.items():
        print(f"{name:10} {r['wall_s']:8.1f} {r['to_first_step_s']:12.1f} {r['steps']:6d} "
              f"{r['ptc']:6.1f} {r['step_sim_s']:10.1f} {r['farthest_m']:11.0f}  {r['reason']}")
    ratio = results["ardupilot"]["wall_s"] / results["mock"]["wall_s"]
    print(f"ArduPilot / mock wall time: {ratio:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
