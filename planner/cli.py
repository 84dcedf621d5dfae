"""The ``trashfleet`` command line: one sub-command per job, dispatched from a table.

Adding a command is one function that declares its arguments, one that runs it, and one
``register(...)`` line at the bottom of this file (or in the module that owns the job)::

    def _train_arguments(parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--map", required=True)

    def _train(args: argparse.Namespace) -> int:
        ...
        return 0

    register("train", "train the DDDQL teams", _train_arguments, _train)

A command reports a user mistake by raising :class:`CliError`: ``main`` prints it as one line
(``trashfleet <command>: error: ...``) and exits with status 2, without a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

EXIT_USAGE = 2  # argparse's own status for a bad command line; ours for bad inputs too


class CliError(Exception):
    """A mistake in what the user asked for: printed as one line, exit status 2."""


@dataclass(frozen=True)
class Command:
    """One sub-command: its help line, how it declares arguments, and how it runs."""

    name: str
    help: str
    configure: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


COMMANDS: dict[str, Command] = {}


def register(
    name: str,
    help: str,
    configure: Callable[[argparse.ArgumentParser], None],
    run: Callable[[argparse.Namespace], int],
) -> None:
    """Add a sub-command to the dispatch table (a later registration of a name replaces it)."""
    COMMANDS[name] = Command(name, help, configure, run)


def build_parser() -> argparse.ArgumentParser:
    """The parser with one sub-parser per registered command."""
    parser = argparse.ArgumentParser(
        prog="trashfleet",
        description="Plan and evaluate fleets of autonomous surface vehicles collecting trash.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for command in COMMANDS.values():
        command.configure(sub.add_parser(command.name, help=command.help, description=command.help))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``trashfleet`` console script; returns the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse already printed usage and the reason
        return int(exc.code or 0)
    if args.command is None:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    try:
        return COMMANDS[args.command].run(args)
    except CliError as exc:
        print(f"trashfleet {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE


# -- shared argument helpers ------------------------------------------------------------------
def add_world_arguments(parser: argparse.ArgumentParser) -> None:
    """--preset, --scout-radius and --set KEY=VALUE: every WorldConfig value is settable."""
    parser.add_argument(
        "--preset",
        default="paper",
        help="world parameter set: paper (default; docs/world.md), paper_text (scout radius 6) or "
        "authors_code (the authors' code's reset rule: launch discs not marked covered)",
    )
    parser.add_argument(
        "--scout-radius", type=float, help="scout vision radius in cells (paper preset: 4)"
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one WorldConfig field, e.g. --set episode_length=50 (repeatable)",
    )


def world_config(args: argparse.Namespace) -> Any:
    """The WorldConfig the arguments ask for, or CliError naming the bad value."""
    import yaml
    from pydantic import ValidationError

    from sim import WorldConfig

    overrides: dict[str, object] = {}
    for item in args.overrides:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise CliError(f"--set expects KEY=VALUE, got '{item}'")
        overrides[key.strip()] = yaml.safe_load(value)  # numbers, lists like [0.01, 0.1]
    if args.scout_radius is not None:
        overrides["scout_radius"] = args.scout_radius
    try:
        return WorldConfig.preset(args.preset, **overrides)
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in err['loc']) or 'config'}: {err['msg']}"
            for err in exc.errors()
        )
        raise CliError(f"bad world parameter ({problems})") from None
    except ValueError as exc:
        raise CliError(str(exc)) from None


def load_map(path: str) -> Any:
    """The grid of a 0/1 CSV map (with its YAML sidecar), or CliError saying what is wrong."""
    import yaml

    from sim import MapError, load_grid

    try:
        return load_grid(path)
    except MapError as exc:
        raise CliError(str(exc)) from None
    except yaml.YAMLError as exc:
        raise CliError(f"map sidecar of {path} is not valid YAML: {exc}".splitlines()[0]) from None
    except OSError as exc:
        raise CliError(f"cannot read map file {path}: {exc.strerror}") from None


# -- eval -------------------------------------------------------------------------------------
def _eval_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--map", required=True, help="0/1 CSV map (1 = water), YAML sidecar")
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
    parser.add_argument("--episodes", type=int, default=100, help="evaluation episodes (100)")
    parser.add_argument("--seed", type=int, default=3, help="evaluation seed (3)")
    parser.add_argument("--batch", type=int, help="episodes stepped together (default: all)")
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


def _eval_policies(name: str, checkpoints: list[str], grid_name: str) -> list[Any]:
    """Policy names and DDDQL checkpoint factories to evaluate, in table order."""
    from policies.registry import policy_names

    known = policy_names()
    if name not in (*known, "all", "dddql"):
        raise CliError(f"unknown policy '{name}'; expected one of {[*known, 'dddql']} or 'all'")
    learned = _checkpoint_factories(checkpoints, grid_name) if name in ("all", "dddql") else []
    if name == "dddql" and not learned:
        raise CliError(f"no DDDQL checkpoint for '{grid_name}': give --checkpoint PATH|NAME")
    return [*learned, *known] if name == "all" else learned or [name]


def _checkpoint_factories(checkpoints: list[str], grid_name: str) -> list[Any]:
    from policies.dddql.checkpoint import CheckpointError
    from policies.dddql.policy import CheckpointPolicyFactory, checkpoints_for_grid

    try:
        names = checkpoints or checkpoints_for_grid(grid_name)
        return [CheckpointPolicyFactory(c) for c in names]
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
    try:
        evaluation_seeds(args.seed, args.episodes)
        CleanupEnv(grid, config, n_envs=1, with_rewards=False)  # fleet fits the deployment zone
    except ValueError as exc:
        raise CliError(str(exc)) from None


def _run_eval(args: argparse.Namespace) -> int:
    from policies.evaluation import evaluate, paper_rows

    grid = load_map(args.map)
    config = world_config(args)
    names = _eval_policies(args.policy, args.checkpoint, grid.name)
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
                )
            )
    reference = paper_rows(grid.name)
    _print_table(grid.name, results, reference)
    out = Path(args.out or f"results/{Path(args.map).stem}_{args.policy}.json")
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
        title=f"{map_name}: final step, {results[0].episodes} episodes, seed {results[0].seed}",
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


register("eval", "evaluate policies on a map with the paper's protocol", _eval_arguments, _run_eval)


# -- train ------------------------------------------------------------------------------------
def parse_duration(text: str) -> float:
    """'2h', '30m', '90s', '1h30m' or plain seconds -> seconds."""
    import re

    parts = re.fullmatch(r"\s*(?:(\d+(?:\.\d+)?)h)?\s*(?:(\d+(?:\.\d+)?)m)?\s*(?:(\d+(?:\.\d+)?)s?)?\s*", text)
    if not text.strip() or parts is None:
        raise CliError(f"--budget expects a duration like 2h, 45m, 90s or 1h30m, got '{text}'")
    h, m, sec = (float(x) if x else 0.0 for x in parts.groups())
    return h * 3600 + m * 60 + sec


def _train_arguments(parser: argparse.ArgumentParser) -> None:
    """Generated from TrainConfig's fields (their flags and help texts), plus --resume and
    the world options."""
    from policies.dddql.train import TrainConfig

    config_arguments(parser, TrainConfig, required=("map", "out"), skip=("world",))
    parser.add_argument("--resume", action="store_true", help="continue the run in --out")
    add_world_arguments(parser)


def config_arguments(parser: argparse.ArgumentParser, config: type, *,
                     required: Sequence[str] = (), skip: Sequence[str] = ()) -> None:
    """One option per field of the dataclass ``config`` (see ``policies.dddql.train.knob``:
    its metadata holds the flag, help, kind and choices); the defaults are the field's."""
    import dataclasses

    for f in dataclasses.fields(config):
        if f.name in skip:
            continue
        meta, flag = f.metadata, _flag(f)
        kind = meta.get("kind")
        if kind == "negate":
            parser.add_argument(flag, dest=f.name, action="store_false", help=meta["help"])
            continue
        shown = "" if f.default in (None, "") else f" ({_shown(f.default, kind)})"
        parser.add_argument(flag, dest=f.name, required=f.name in required,
                            metavar=None if meta.get("choices") else
                            flag.removeprefix("--").upper().replace("-", "_"),
                            type=_parser_for(f, kind), choices=meta.get("choices"),
                            default=None if f.name in required else f.default,
                            help=meta.get("help", "") + ("" if f.name in required else shown))


def config_from_arguments(config: type, args: argparse.Namespace, **fixed: Any) -> Any:
    """The dataclass ``config`` built from the options :func:`config_arguments` declared
    (``fixed`` fields come from elsewhere); CliError names a value it refuses."""
    import dataclasses

    values = {f.name: getattr(args, f.name) for f in dataclasses.fields(config)
              if f.name not in fixed and hasattr(args, f.name)}
    try:
        return config(**values, **fixed)
    except ValueError as exc:
        raise CliError(str(exc)) from None


def _flag(f: Any) -> str:
    return f.metadata.get("flag") or "--" + f.name.replace("_", "-")


def _shown(default: Any, kind: str | None) -> str:
    if kind == "duration":
        hours, rest = divmod(int(default), 3600)
        return f"{hours}h" if not rest else f"{default / 60:g}m"
    return f"{default:g}" if isinstance(default, float) else str(default)


def _duration_argument(text: str) -> float:
    try:
        return parse_duration(text)
    except CliError:  # argparse reports it with the option's name, exit 2
        raise argparse.ArgumentTypeError(f"expects a duration like 2h, 45m, 90s or 1h30m, "
                                         f"got '{text}'") from None


def _parser_for(f: Any, kind: str | None) -> Callable[[str], Any]:
    if kind == "duration":
        return _duration_argument
    if f.type in ("int", int):
        return int
    if f.type in ("float", float, "float | None"):
        return float
    return str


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


# -- site -------------------------------------------------------------------------------------
def _register_site() -> None:
    from planner.site_show import SITE_HELP, configure_site_parser, run_site

    register("site", SITE_HELP, configure_site_parser, run_site)


_register_site()


# -- sim, run, replay ---------------------------------------------------------------------------
def _site_or_default(path: str | None) -> Any:
    from planner.site import SiteConfigError, default_site_path, load_site

    try:
        return load_site(path or default_site_path())
    except SiteConfigError as exc:
        raise CliError(str(exc)) from None


def _service_arguments(parser: argparse.ArgumentParser) -> None:
    """What every mission command takes: steps, output folder, resume, logging."""
    from planner.service import LOG_LEVELS

    parser.add_argument("--steps", type=int, help="mission steps (default: the site's)")
    parser.add_argument("--out", help="output folder (default: runs/missions/<site>-<time>)")
    parser.add_argument("--resume", metavar="RUN_FOLDER",
                        help="continue the mission saved in RUN_FOLDER (its state.npz and log)")
    parser.add_argument("--log-level", default="WARNING", choices=LOG_LEVELS,
                        help="console log level (WARNING); the run folder's planner.log gets INFO")


def _sim_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--site", help="site YAML (default: the shipped default site)")
    parser.add_argument("--speedup", type=float, default=50.0,
                        help="simulated seconds per wall second (50)")
    parser.add_argument("--seed", type=int, default=0, help="trash world seed (0)")
    parser.add_argument("--site-ports", action="store_true",
                        help="use the site's MAVLink/Zenoh ports (default: free loopback ports)")
    parser.add_argument("--no-progress", action="store_true")
    parser.add_argument("--insecure", action="store_true",
                        help="no Zenoh login/ACL and no MAVLink signing (default: throwaway "
                             "credentials in the run folder, all links authenticated)")
    parser.add_argument("--zenoh-tls", action="store_true",
                        help="also TLS with a local CA and per-node certificates on Zenoh")
    parser.add_argument("--autopilot", choices=("mock", "ardupilot"), default="mock",
                        help="the boats' autopilots: 'mock' (built-in SITL-like boats, the "
                             "default) or 'ardupilot' (real ArduPilot Rover SITL processes, "
                             "one per boat, on loopback)")
    parser.add_argument("--ardurover", metavar="PATH",
                        help="the ArduPilot Rover SITL binary for --autopilot ardupilot "
                             "(default: $TRASHFLEET_ARDUROVER; its default parameters are "
                             "read from params/ next to it)")
    _service_arguments(parser)


def _mission_out(args: argparse.Namespace, site: Any) -> Path:
    import time

    if args.resume:
        return Path(args.resume)
    return Path(args.out or f"runs/missions/{site.name}-{time.strftime('%Y%m%d-%H%M%S')}")


def _resumed_site_path(args: argparse.Namespace) -> str | None:
    """--site, or for --resume the site file named in the run's log header."""
    if args.site or not args.resume:
        return args.site
    from planner.mission_log import MissionLogError, read_log

    try:
        return read_log(Path(args.resume) / "mission.jsonl").header["site_file"]
    except MissionLogError as exc:
        raise CliError(f"--resume {args.resume}: {exc}") from None


def _run_service(args: argparse.Namespace, out: Path, coro: Any) -> Any:
    """Run a mission coroutine: logging into ``out``, signals, one-line operational errors.
    Returns the coroutine's result, or an int exit status when it was stopped by a signal."""
    from planner.service import Interrupted, configure_logging, operational_error, run_until_signal

    log_file = configure_logging(out, args.log_level)
    try:
        return run_until_signal(coro)
    except Interrupted as stop:
        print(f"stopped by {stop.signal_name}: boats told to hold, log kept in "
              f"{out / 'mission.jsonl'} (continue with --resume {out}; details in {log_file})")
        return stop.exit_status
    except Exception as exc:
        line = operational_error(exc)
        if line is None:
            raise
        raise CliError(f"{line} (log: {log_file})") from None


def _run_sim(args: argparse.Namespace) -> int:
    from planner.simulate import SimOptions, simulate

    site = _site_or_default(_resumed_site_path(args))
    if args.speedup <= 0 or (args.steps is not None and args.steps < 1):
        raise CliError("--speedup must be > 0 and --steps >= 1")
    ardurover = _ardurover(args)
    out = _mission_out(args, site)
    _check_resume_folder(args, out)
    options = SimOptions(out=out, speedup=args.speedup, seed=args.seed, steps=args.steps,
                         free_ports=not args.site_ports, resume=bool(args.resume),
                         secure=not args.insecure, zenoh_tls=args.zenoh_tls,
                         autopilot=args.autopilot, ardurover=ardurover)
    steps = args.steps or site.mission_steps
    verb = "resuming the simulated mission" if args.resume else "simulated mission"
    boats = "ArduPilot SITL boats" if ardurover else "boats"
    print(f"{verb} on {site.name} ({site.path}): {len(site.vehicles)} {boats}, "
          f"{steps} steps, speed-up {args.speedup:g}x; writing {out}", flush=True)
    with _mission_progress(not args.no_progress, steps) as on_step:
        report = _run_service(args, out, simulate(site, options, on_step=on_step))
    if isinstance(report, int):
        return report
    print(report.summary())
    print(f"report: {out / 'report.json'}\nfigure: {report.png}")
    return 0


def _ardurover(args: argparse.Namespace) -> Path | None:
    """The ardurover binary --autopilot ardupilot runs (None for the mock), or CliError."""
    if args.autopilot != "ardupilot":
        if args.ardurover:
            raise CliError("--ardurover is for --autopilot ardupilot")
        return None
    from sim.sitl.ardupilot import ArduPilotError, resolve_ardurover

    try:
        return resolve_ardurover(args.ardurover)
    except ArduPilotError as exc:
        raise CliError(str(exc)) from None


def _check_resume_folder(args: argparse.Namespace, out: Path) -> None:
    if args.resume and args.out:
        raise CliError("--resume continues in its own folder: leave out --out")
    if args.resume and not (out / "state.npz").is_file():
        raise CliError(f"--resume {out}: no state.npz there (a mission saves it after each step)")
    if not args.resume and (out / "mission.jsonl").exists():
        raise CliError(f"{out} already holds a mission log: choose another --out, or continue "
                       f"it with --resume {out}")


class _mission_progress:
    """A rich progress bar over mission steps (the step callback), or nothing."""

    def __init__(self, show: bool, steps: int):
        self.show, self.steps, self._bar = show, steps, None

    def __enter__(self) -> Any:
        if not self.show:
            return None
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        self._bar = Progress(TextColumn("mission"), BarColumn(),
                             TextColumn("step {task.completed}/{task.total}"), TimeElapsedColumn())
        self._bar.start()
        task = self._bar.add_task("mission", total=self.steps)
        return lambda plan: self._bar.update(task, completed=plan.step + 1)

    def __exit__(self, *_exc: object) -> None:
        if self._bar is not None:
            self._bar.stop()


def _run_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--site", help="site YAML with the real boats' addresses "
                        "(required unless --resume)")
    _service_arguments(parser)


def _run_real(args: argparse.Namespace) -> int:
    from planner.field_run import run_mission

    site_path = _resumed_site_path(args)
    if site_path is None:
        raise CliError("--site is required (or --resume RUN_FOLDER)")
    site = _site_or_default(site_path)
    out = _mission_out(args, site)
    _check_resume_folder(args, out)
    print(f"mission on {site.name} with real vehicles: {', '.join(site.vehicle_ids)}; log {out}")
    result = _run_service(args, out, run_mission(site, out, steps=args.steps,
                                                 resume=bool(args.resume)))
    if isinstance(result, int):
        return result
    print(f"{result.steps} steps, {result.reason}, {result.wall_s:.0f} s; log {out / 'mission.jsonl'}")
    return 0


def _replay_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", help="mission.jsonl written by 'trashfleet sim' or 'run'")
    parser.add_argument("--png", help="output picture (default: next to the log)")


def _run_replay(args: argparse.Namespace) -> int:
    from planner.mission_log import MissionLogError, read_log
    from planner.report import render_mission

    try:
        mission = read_log(args.log)
        png = render_mission(args.log, args.png or Path(args.log).with_suffix(".png"))
    except MissionLogError as exc:
        raise CliError(str(exc)) from None
    last = mission.steps[-1] if mission.steps else {}
    print(f"{mission.header['site']}: {len(mission.steps)} steps, "
          f"{mission.end['reason'] if mission.end else 'no end record'}"
          + (f", PTC {last['ptc']:.1f}%" if "ptc" in last else ""))
    if mission.skipped:
        print(f"{args.log}: {mission.skipped_summary()}; rendered the rest", file=sys.stderr)
    print(f"figure: {png}")
    return 0


register("sim", "run a whole simulated mission (boats, trash, planner) on loopback",
         _sim_arguments, _run_sim)
register("run", "run the planner against the real vehicles of a site", _run_arguments, _run_real)
register("replay", "render a logged mission", _replay_arguments, _run_replay)
