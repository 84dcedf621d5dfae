"""Two fleet policies flown by ``trashfleet sim`` on the shipped sites, seed by seed.

For each shipped site and each seed, runs the whole simulated mission (boats, MAVLink, Zenoh,
planner: exactly ``trashfleet sim --seed S --policy REF``) once per policy and prints the
per-seed PTC of both, their means and the paired difference (policy minus baseline) with a 95%
confidence interval over seeds. Missions run one after another (each is a few processes'
worth of work on loopback); at ``--speedup 200`` one takes about 30 s on this machine.

    python benchmarks/site_policies.py [--policy dddql:generalist] [--baseline greedy]
        [--seeds 10] [--speedup 200] [--site field_configs/x.yaml ...]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from planner.site import shipped_sites


def mission_ptc(site: Path, policy: str, seed: int, speedup: float, out: Path) -> tuple[float, int]:
    """PTC (%) of one ``trashfleet sim`` mission and how often the fleet fell short of the
    plan (waypoints not sent, moves blocked); raises with its output if it failed."""
    cmd = [sys.executable, "-c", "import sys; from planner.cli import main; sys.exit(main())", "sim", "--site", str(site), "--seed", str(seed),
           "--policy", policy, "--speedup", str(speedup), "--no-progress", "--out", str(out)]
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stdout}{done.stderr}")
    report = json.loads((out / "report.json").read_text())
    if report["reason"] != "completed":
        raise RuntimeError(f"{out}: mission ended {report['reason']!r}, not completed")
    return float(report["ptc"]), sum(report.get("shortfalls", {}).values())


def paired_summary(ours: list[float], base: list[float]) -> str:
    """Means and the paired difference with a 95% CI (t-free 1.96: a rough band for 10 seeds)."""
    diffs = [a - b for a, b in zip(ours, base, strict=True)]
    half = 1.96 * statistics.stdev(diffs) / len(diffs) ** 0.5 if len(diffs) > 1 else float("nan")
    return (f"mean {statistics.mean(ours):.2f} vs {statistics.mean(base):.2f}; "
            f"paired difference {statistics.mean(diffs):+.2f} +- {half:.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default="dddql:generalist")
    parser.add_argument("--baseline", default="greedy")
    parser.add_argument("--seeds", type=int, default=10, help="seeds 0..N-1 (10)")
    parser.add_argument("--speedup", type=float, default=200.0)
    parser.add_argument("--site", action="append", type=Path,
                        help="site YAML (repeatable; default: every shipped site)")
    args = parser.parse_args()
    sites = args.site or shipped_sites()
    with tempfile.TemporaryDirectory(prefix="site-policies-") as tmp:
        for site in sites:
            print(f"{Path(site).stem}: {args.policy} vs {args.baseline}, PTC % per seed", flush=True)
            ours, base = [], []
            for seed in range(args.seeds):
                a, short_a = mission_ptc(site, args.policy, seed, args.speedup, Path(tmp) / f"{Path(site).stem}-{seed}-a")
                b, short_b = mission_ptc(site, args.baseline, seed, args.speedup, Path(tmp) / f"{Path(site).stem}-{seed}-b")
                ours.append(a)
                base.append(b)
                print(f"  seed {seed}: {a:6.2f} {b:6.2f}  ({a - b:+.2f})  shortfalls {short_a} {short_b}",
                      flush=True)
            print(f"  {paired_summary(ours, base)}", flush=True)
    print("shortfalls: waypoints not sent + moves blocked per mission; more than a few mean the "
          "boats fell behind the planner's clock (a loaded machine at this speed-up): rerun "
          "those seeds on an idle machine or at a lower --speedup", flush=True)


if __name__ == "__main__":
    main()
