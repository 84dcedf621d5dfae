"""The mission commands: ``site`` (check and show a site), ``sim`` (a whole simulated mission on
loopback), ``run`` (the real vehicles of a site) and ``replay`` (render a logged mission)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .dispatch import CliError, register

if TYPE_CHECKING:  # rich is imported only when a bar is shown (the CLI starts fast)
    from rich.progress import Progress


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
    parser.add_argument("--policy", action="append", default=[], metavar="[TEAM=]REF",
                        help="fly this policy instead of the site's: REF for both teams, or "
                             "scout=REF / cleaner=REF for one (repeatable); REF is a registered "
                             "name (greedy), dddql:NAME or a checkpoint path")


def _with_policy(site: Any, specs: list[str]) -> Any:
    """The site with its teams' policies replaced by --policy (unchanged without one)."""
    if not specs:
        return site
    import dataclasses

    from policies.registry import parse_policy_ref
    from sim.team import TEAM_LABELS

    policy = dict(site.policy)
    for spec in specs:
        team, _, ref = spec.rpartition("=") if "=" in spec else ("", "", spec)
        if team and team not in TEAM_LABELS:
            raise CliError(f"--policy {spec}: expected a team ({' or '.join(TEAM_LABELS)}) "
                           "before '=', or no team for both")
        try:
            parsed = parse_policy_ref(ref)
        except ValueError as exc:
            raise CliError(f"--policy {spec}: {exc}") from None
        for label in [team] if team else TEAM_LABELS:
            policy[label] = parsed
    return dataclasses.replace(site, policy=policy)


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
    parser.add_argument("--view", action="store_true",
                        help="serve the live web view of the mission on 127.0.0.1 "
                             "(--view-port) and print its URL")
    parser.add_argument("--view-port", type=int, default=8765, help="the view's port (8765)")
    parser.add_argument("--forward", action="append", default=[], metavar="ADDRESS",
                        help="share the boats with a ground station (QGroundControl, MAVProxy) "
                             "on this host, e.g. udpout:127.0.0.1:14550; repeatable")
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
    from planner.service import (
        Interrupted,
        configure_logging,
        operational_error,
        release_logging,
        run_until_signal,
    )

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
    finally:
        release_logging()


def _run_sim(args: argparse.Namespace) -> int:
    from planner.simulate import SimOptions, simulate

    site = _with_policy(_site_or_default(_resumed_site_path(args)), args.policy)
    if args.speedup <= 0 or (args.steps is not None and args.steps < 1):
        raise CliError("--speedup must be > 0 and --steps >= 1")
    ardurover = _ardurover(args)
    out = _mission_out(args, site)
    _check_resume_folder(args, out)
    options = SimOptions(out=out, speedup=args.speedup, seed=args.seed, steps=args.steps,
                         free_ports=not args.site_ports, resume=bool(args.resume),
                         secure=not args.insecure, zenoh_tls=args.zenoh_tls,
                         autopilot=args.autopilot, ardurover=ardurover, view=_view_options(args),
                         forward=_forward_options(args))
    steps = args.steps or site.mission_steps
    verb = "resuming the simulated mission" if args.resume else "simulated mission"
    boats = "ArduPilot SITL boats" if ardurover else "boats"
    print(f"{verb} on {site.name} ({site.path}): {len(site.vehicles)} {boats}, "
          f"{steps} steps, speed-up {args.speedup:g}x; writing {out}", flush=True)
    with _mission_progress(not args.no_progress, steps) as on_step:
        try:
            report = _run_service(args, out, simulate(site, options, on_step=on_step))
        except ValueError as exc:  # the view's port taken (a ViewError) is one line too
            if options.view is None:
                raise
            from planner.view_server import ViewError

            if not isinstance(exc, ViewError):
                raise
            raise CliError(str(exc)) from None
    if isinstance(report, int):
        return report
    print(report.summary())
    print(f"report: {out / 'report.json'}\nfigure: {report.png}")
    return 0


def _forward_options(args: argparse.Namespace) -> tuple[str, ...]:
    """--forward addresses, checked as the site's ``forward:`` is (loopback only here)."""
    from planner.site_schema import check_forward, forward_is_local

    for address in args.forward:
        try:
            check_forward(address)
        except ValueError as exc:
            raise CliError(f"--forward: {exc}") from None
        if not forward_is_local(address):
            raise CliError(f"--forward {address}: not loopback; a ground station on another "
                           "machine goes in the site's forward: with forward_allow_remote: true")
    return tuple(args.forward)


def _view_options(args: argparse.Namespace) -> Any:
    """The web view's options for --view (None without it)."""
    if not args.view:
        return None
    if not 1 <= args.view_port <= 65535:
        raise CliError(f"--view-port {args.view_port}: expected 1..65535")
    from planner.view_server import ViewOptions

    return ViewOptions(port=args.view_port,
                       on_listening=lambda url: print(f"view: {url}", flush=True))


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
        self.show, self.steps = show, steps
        self._bar: Progress | None = None

    def __enter__(self) -> Any:
        if not self.show:
            return None
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        bar = self._bar = Progress(TextColumn("mission"), BarColumn(),
                                   TextColumn("step {task.completed}/{task.total}"),
                                   TimeElapsedColumn())
        bar.start()
        task = bar.add_task("mission", total=self.steps)
        return lambda plan: bar.update(task, completed=plan.step + 1)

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
    site = _with_policy(_site_or_default(site_path), args.policy)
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
