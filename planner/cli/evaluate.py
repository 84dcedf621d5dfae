"""``trashfleet eval``: policies on a map with the paper's protocol, as a table and JSON."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from .arguments import add_world_arguments, load_map_or_site, world_config
from .dispatch import CliError, register


def _eval_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--map", help="0/1 CSV map (1 = water) with its YAML sidecar, or a site "
                        "YAML (its grid, launch cells, fleet and mission length)")
    parser.add_argument(
        "--suite", choices=("heldout",), help="instead of --map: the held-out generated "
        "harbours, the paper's maps (from --paper-maps, when there) and the shipped sites, "
        "the policy against Greedy on the same episodes (paired differences)")
    parser.add_argument("--paper-maps", default="../shared/anchor_maps", metavar="DIR",
                        help="where the suite finds the paper's maps (skipped when absent)")
    parser.add_argument(
        "--policy", default="all", help="a registered policy name, or 'all' (default)"
    )
    parser.add_argument(
        "--checkpoint",
        action="append",
        default=[],
        help="DDDQL checkpoint (path or shipped name) for --policy dddql/all (repeatable; "
        "default: the shipped ones trained on this map)",
    )
    parser.add_argument("--no-escape", action="store_true",
                        help="DDDQL fleets decide by their networks alone, without the loop "
                        "escape (policies/escape.py), as the fleets were scored before it")
    parser.add_argument("--episodes", type=int, default=100, help="evaluation episodes (100)")
    parser.add_argument("--seed", type=int, default=3, help="evaluation seed (3)")
    parser.add_argument("--batch", type=int, help="episodes stepped together (default: all)")
    parser.add_argument(
        "--episodes-from", choices=("ours", "authors"), default="ours",
        help="where the episodes' start cells and trash come from: 'ours' (each drawn from its "
        "world seed, default) or 'authors' (those the authors' evaluation drew with --seed: "
        "with --seed 3, the 100 worlds behind the paper's table; fluctuations stay ours)")
    parser.add_argument(
        "--authors-seed", type=int, metavar="N", help="with --episodes-from authors: draw "
        "the authors' worlds with seed N instead of --seed, so --seed redraws only our "
        "fluctuations and policy streams on the same worlds")
    parser.add_argument(
        "--unbatched-timing",
        type=int,
        default=0,
        metavar="N",
        help="also time decisions one episode at a time over N episodes",
    )
    add_world_arguments(parser)
    parser.add_argument("--out", help="JSON results (default: results/<map>_<policy>.json)")
    parser.add_argument("--plot", metavar="DIR", help="write PNG figures into DIR")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _eval_policies(name: str, checkpoints: list[str], grid_name: str, escape: bool = True) -> list[Any]:
    """Policy names and DDDQL checkpoint factories to evaluate, in table order."""
    from policies.registry import policy_names

    known = policy_names()
    if name not in (*known, "all", "dddql"):
        raise CliError(f"unknown policy '{name}'; expected one of {[*known, 'dddql']} or 'all'")
    learned = (_checkpoint_factories(checkpoints, grid_name, escape)
               if name in ("all", "dddql") else [])
    if name == "dddql" and not learned:
        raise CliError(f"no DDDQL checkpoint for '{grid_name}': give --checkpoint PATH|NAME")
    return [*learned, *known] if name == "all" else learned or [name]


def _checkpoint_factories(checkpoints: list[str], grid_name: str, escape: bool = True) -> list[Any]:
    from policies.dddql.checkpoint import CheckpointError
    from policies.dddql.policy import CheckpointPolicyFactory, checkpoints_for_grid

    try:
        names = checkpoints or checkpoints_for_grid(grid_name)
        return [CheckpointPolicyFactory(c, escape) for c in names]
    except CheckpointError as exc:
        raise CliError(str(exc)) from None


def _check_eval_inputs(args: argparse.Namespace, grid: Any, config: Any) -> None:
    """Fail before any work on values the evaluation would reject half-way."""
    from policies.evaluation import evaluation_seeds
    from sim import CleanupEnv

    if args.batch is not None and args.batch < 1:
        raise CliError(f"--batch must be a positive number of episodes, got {args.batch}")
    if args.unbatched_timing < 0:
        raise CliError(f"--unbatched-timing must be >= 0, got {args.unbatched_timing}")
    _check_episode_source(args)
    from planner.site_memory import map_memory_problem

    too_big = map_memory_problem(grid, config, n_envs=min(args.batch or args.episodes, args.episodes))
    if too_big is not None:
        raise CliError(f"{too_big} (--batch)")
    try:
        evaluation_seeds(args.seed, args.episodes)
        CleanupEnv(grid, config, n_envs=1, with_rewards=False)  # fleet fits the deployment zone
    except ValueError as exc:
        raise CliError(str(exc)) from None


def _check_episode_source(args: argparse.Namespace) -> None:
    if args.authors_seed is not None and args.episodes_from != "authors":
        raise CliError("--authors-seed applies to the authors' episodes only: add "
                       "--episodes-from authors, or drop --authors-seed")
    if args.authors_seed is not None and args.authors_seed < 0:
        raise CliError(f"--authors-seed must be a non-negative integer, got {args.authors_seed}")
    if args.suite and args.episodes_from != "ours":
        raise CliError("--suite runs our own episodes on every map (the authors drew theirs "
                       "for the paper's maps only): drop --episodes-from")


def _run_eval(args: argparse.Namespace) -> int:
    from policies.evaluation import evaluate, paper_rows

    if args.suite:
        _check_episode_source(args)
        return _run_suite(args)
    if not args.map:
        raise CliError("give --map CSV|SITE.yaml (or --suite heldout)")
    grid, site_world = load_map_or_site(args.map)
    config = world_config(args, base=site_world)
    names = _eval_policies(args.policy, args.checkpoint, grid.name, not args.no_escape)
    _check_eval_inputs(args, grid, config)
    results = []
    with _progress(not args.no_progress) as bar:
        for name in names:
            results.append(
                evaluate(
                    grid,
                    name,
                    episodes=args.episodes,
                    seed=args.seed,
                    config=config,
                    batch=args.batch,
                    progress=bar,
                    unbatched_episodes=min(args.unbatched_timing, args.episodes),
                    episodes_from=args.episodes_from,
                    authors_seed=args.authors_seed,
                )
            )
    reference = paper_rows(grid.name)
    _print_table(grid.name, results, reference)
    out = Path(args.out or f"results/{Path(args.map).stem}_{_policy_label(args)}.json")
    _write_results(out, args, grid.name, results, reference)
    print(f"results: {out}")
    if args.plot:
        from policies.plots import write_plots

        for png in write_plots(grid, results, args.plot):
            print(f"figure: {png}")
    return 0


class _NoProgress:
    def __enter__(self) -> None:
        return None

    def __exit__(self, *_: object) -> None:
        return None


def _progress(show: bool) -> Any:
    """A rich progress bar on stderr (so stdout keeps only the table), or a no-op context."""
    if not show:
        return _NoProgress()
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} episode-steps"),
        TimeElapsedColumn(),
        console=Console(stderr=True),
        transient=True,
    )


def _print_table(map_name: str, results: list[Any], reference: list[dict[str, Any]]) -> None:
    from rich.console import Console
    from rich.table import Table

    batch = results[0].batch
    table = Table(
        title=f"{map_name}: final step, {results[0].episodes} episodes, seed {results[0].seed}"
        + (f", the authors' episodes of seed {results[0].authors_seed}"
           if results[0].episodes_from == "authors" else ""),
        caption=(
            "CI = 1.96*std/sqrt(n). MSE (paper) = mean over columns of the row-RMSE of "
            "G(Y)-G(Y_hat), as the paper's code computed it; MSE plain = mean squared error of "
            f"G(Y)-G(Y_hat). ms/decision: act() wall time amortised over a batch of {batch}"
            " episodes (E=1 in brackets when measured)."
        ),
        caption_justify="left",
    )
    for header in ("Algorithm", "PTC", "CI", "MSE (paper)", "CI", "MSE plain", "CI"):
        table.add_column(header, justify="left" if header == "Algorithm" else "right")
    table.add_column(f"ms/decision\n(amortised over\na batch of {batch})", justify="right")
    for result in results:
        table.add_row(*_result_cells(result.row()))
    if reference:
        table.add_section()
        for row in reference:
            table.add_row(
                f"paper: {row['algorithm']}",
                f"{row['ptc']:.2f}", f"{row['ptc_ci']:.2f}",
                f"{row['mse']:.4f}", f"{row['mse_ci']:.4f}",
                "-", "-", str(row["ms"]),
            )  # fmt: skip
    console = Console(width=None if sys.stdout.isatty() else 160)
    console.print(table)
    walls = ", ".join(f"{r.policy} {r.wall_s:.1f} s" for r in results)
    console.print(f"wall time (all episodes, metrics included): {walls}")


def _result_cells(row: dict[str, Any]) -> list[str]:
    ms = f"{row['ms_per_decision']:.3g}"
    if row["ms_per_decision_unbatched"] is not None:
        ms += f" (E=1: {row['ms_per_decision_unbatched']:.3g})"
    return [
        row["algorithm"],
        f"{row['ptc']:.2f}", f"{row['ptc_ci']:.2f}",
        f"{row['mse_paper']:.4f}", f"{row['mse_paper_ci']:.4f}",
        f"{row['mse_plain']:.5f}", f"{row['mse_plain_ci']:.5f}",
        ms,
    ]  # fmt: skip


def _write_results(
    path: Path,
    args: argparse.Namespace,
    map_name: str,
    results: list[Any],
    reference: list[dict[str, Any]],
) -> None:
    import json

    payload = {
        "format": "trashfleet-eval-run/1",
        "map": str(args.map),
        "map_name": map_name,
        "episodes": args.episodes,
        "seed": args.seed,
        "episodes_from": args.episodes_from,
        "authors_seed": results[0].authors_seed,
        "policies": [r.policy for r in results],
        "rows": [r.row() for r in results],
        "paper_rows": reference,
        "results": [r.to_dict() for r in results],
    }
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(payload, default=_json_default))
    except OSError as exc:
        raise CliError(f"cannot write results to {path}: {exc.strerror}") from None


def _json_default(value: object) -> object:
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"cannot write {type(value).__name__} as JSON")


# -- the suite ------------------------------------------------------------------------------
def _run_suite(args: argparse.Namespace) -> int:
    import json

    from policies.suite import format_suite, group_summary, run_suite

    if args.map:
        raise CliError("give --map or --suite, not both")
    policy = _suite_policy(args)
    maps = suite_maps(Path(args.paper_maps))
    with _progress(not args.no_progress) as bar:
        rows = run_suite(maps, policy, episodes=args.episodes, seed=args.seed,
                         config=world_config(args), progress=bar)
    print(format_suite(rows))
    out = Path(args.out or f"results/suite_{args.suite}_{_policy_label(args)}.json")
    payload = {"format": "trashfleet-suite/1", "suite": args.suite, "episodes": args.episodes,
               "seed": args.seed, "rows": [r.cells() for r in rows],
               "groups": {g: group_summary(rows, g) for g in ("heldout", "paper", "sites")}}
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(payload, indent=1))
    except OSError as exc:
        raise CliError(f"cannot write results to {out}: {exc.strerror}") from None
    print(f"results: {out}")
    if args.plot:
        from policies.plots import plot_suite

        print(f"figure: {plot_suite(rows, Path(args.plot) / f'suite_{args.suite}.png')}")
    return 0


def _suite_policy(args: argparse.Namespace) -> Any:
    """The one policy the suite compares with Greedy: a registered name or a checkpoint."""
    if args.policy == "dddql" or args.checkpoint:
        if len(args.checkpoint) != 1:
            raise CliError("the suite compares one policy: give one --checkpoint PATH|NAME")
        return _checkpoint_factories(args.checkpoint, "", not args.no_escape)[0]
    from policies.registry import policy_names

    if args.policy not in policy_names():
        raise CliError(f"the suite compares one policy with Greedy: give --policy one of "
                       f"{policy_names()} or --checkpoint PATH|NAME, not {args.policy!r}")
    return args.policy


def _policy_label(args: argparse.Namespace) -> str:
    """What a default results file is named for: the policy (or the suite's checkpoint), and
    whether the loop escape was off."""
    label = Path(args.checkpoint[0]).stem if args.checkpoint and args.suite else str(args.policy)
    return label + ("_no-escape" if args.no_escape else "")


def suite_maps(paper_dir: Path) -> list[Any]:
    """The held-out generated harbours, the paper's maps where ``paper_dir`` has them, and the
    shipped sites' grids."""
    from planner.site import load_site, shipped_sites
    from policies.suite import SuiteMap
    from sim.grid import load_grid
    from sim.harbour import heldout_harbours

    maps = [SuiteMap("heldout", g) for g in heldout_harbours()]
    for name in ("acoruna_port.csv", "comb_port.csv"):
        if (paper_dir / name).is_file():
            maps.append(SuiteMap("paper", load_grid(paper_dir / name)))
    for path in shipped_sites():
        site = load_site(path)
        maps.append(SuiteMap("sites", site.grid))
    return maps


register("eval", "evaluate policies on a map with the paper's protocol", _eval_arguments, _run_eval)
