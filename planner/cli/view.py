"""``trashfleet view``: the operator's web page, live from a mission's bus or replaying a log.

    trashfleet view --site field_configs/plymouth_sound.yaml --credentials secure/bus
    trashfleet view --connect tcp/127.0.0.1:7447 --prefix trashfleet/test-pond
    trashfleet view runs/missions/<run>/mission.jsonl
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from .dispatch import CliError, register

VIEW_HELP = "watch a mission in the browser: live from its Zenoh bus, or replay a mission.jsonl"


def _view_arguments(parser: argparse.ArgumentParser) -> None:
    from planner.view_server import DEFAULT_PORT

    parser.add_argument("log", nargs="?", help="a mission.jsonl to replay (leave out for live)")
    parser.add_argument("--site", help="site YAML: the water area, and (live) the bus to join")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                        help="the planner's Zenoh endpoint, e.g. tcp/127.0.0.1:7447 "
                             "(default: the site's); repeatable")
    parser.add_argument("--prefix", help="the bus's key prefix (default: the site's, "
                                         "trashfleet/<site name>)")
    parser.add_argument("--credentials", metavar="DIR",
                        help="log in as the viewer: a credentials folder (credentials.json or "
                             "users/viewer.json in it) or a viewer's user file")
    parser.add_argument("--mission-log", metavar="FILE",
                        help="live: also read this mission.jsonl as it grows, for PTC and "
                             "rejected detections (which the bus does not carry)")
    parser.add_argument("--host", default="127.0.0.1", help="address to serve on (127.0.0.1)")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"port ({DEFAULT_PORT})")
    parser.add_argument("--allow-remote", action="store_true",
                        help="allow a --host beyond this machine (the page has no login)")
    parser.add_argument("--tiles", metavar="DIR",
                        help="a local XYZ tile folder (z/x/y.png) drawn under the map")


def viewer_security(path: str | Path) -> Any:
    """The viewer's :class:`~planner.bus_security.BusSecurity` from ``--credentials``."""
    from planner.bus_security import BusCredentials, BusSecurity, SecurityConfigError

    p = Path(path)
    try:
        if p.is_file() and p.name == "credentials.json":
            return BusSecurity.for_role(BusCredentials.load(p), "viewer")
        if p.is_file():
            return BusSecurity(role="viewer", user_file=p)
        if (p / "credentials.json").is_file():
            return BusSecurity.for_role(BusCredentials.load(p / "credentials.json"), "viewer")
        for user_file in (p / "users" / "viewer.json", p / "viewer.json"):
            if user_file.is_file():
                return BusSecurity(role="viewer", user_file=user_file)
    except SecurityConfigError as exc:
        raise CliError(str(exc)) from None
    raise CliError(f"--credentials {path}: no credentials.json, users/viewer.json or "
                   "viewer.json there")


def _load_site(path: str | None) -> Any:
    if path is None:
        return None
    from planner.site import SiteConfigError, load_site

    try:
        return load_site(path)
    except SiteConfigError as exc:
        raise CliError(str(exc)) from None


def live_bus_config(args: argparse.Namespace, site: Any) -> Any:
    """The viewer's BusConfig from --site/--connect/--prefix/--credentials (CliError if
    something is missing)."""
    import pydantic

    from planner.bus_client import BusConfig

    connect = list(args.connect)
    if not connect and site is not None:
        # the planner listens where boats and viewers connect
        connect = list(site.zenoh.connect) or list(site.zenoh.listen)
    if not connect:
        raise CliError("live view: give --connect ENDPOINT (or a --site whose zenoh section "
                       "names the planner's endpoint), or a mission.jsonl to replay")
    prefix = args.prefix or (site.key_prefix if site is not None else None)
    if prefix is None:
        raise CliError("live view: give --prefix (e.g. trashfleet/<site name>) or --site")
    security = viewer_security(args.credentials) if args.credentials else None
    try:
        return BusConfig(mode="client" if security is not None else "peer", connect=connect,
                         site=site.name if site is not None else prefix.rsplit("/", 1)[-1],
                         key_prefix=prefix, security=security)
    except pydantic.ValidationError as exc:
        err = exc.errors()[0]
        raise CliError(f"{'.'.join(map(str, err['loc'])) or 'bus'}: {err['msg']}") from None


def _run_view(args: argparse.Namespace) -> int:
    from planner.service import Interrupted, operational_error, run_until_signal
    from planner.view_replay import ReplayError
    from planner.view_server import ViewError, ViewOptions, check_host

    try:
        check_host(args.host, args.allow_remote)
    except ViewError as exc:
        raise CliError(str(exc)) from None
    if not 0 <= args.port <= 65535:
        raise CliError(f"--port {args.port}: expected 0..65535")
    tiles = Path(args.tiles) if args.tiles else None
    if tiles is not None and not tiles.is_dir():
        raise CliError(f"--tiles {tiles}: not a folder (expected z/x/y.png tiles in it)")
    options = ViewOptions(host=args.host, port=args.port, allow_remote=args.allow_remote,
                          tiles=tiles)
    if args.log:
        if args.connect or args.credentials or args.mission_log:
            raise CliError("a replay reads the log only: leave out --connect, --credentials "
                           "and --mission-log")
        if not Path(args.log).is_file():
            raise CliError(f"{args.log}: no such mission log")
        coro = _replay(options, Path(args.log), Path(args.site) if args.site else None)
    else:
        site = _load_site(args.site)
        config = live_bus_config(args, site)
        log_path = Path(args.mission_log) if args.mission_log else None
        coro = _live(options, config, site, log_path)
    try:
        run_until_signal(coro)
    except Interrupted:
        print("view stopped")
        return 0
    except (ViewError, ReplayError) as exc:
        raise CliError(str(exc)) from None
    except Exception as exc:
        line = operational_error(exc)
        if line is None:
            raise
        raise CliError(line) from None
    return 0


async def _live(options: Any, config: Any, site: Any, log_path: Path | None) -> None:
    from planner.view_server import live_view, serve_forever

    steps = site.mission_steps if site is not None else None
    async with live_view(options, config, site=site, steps=steps, log_path=log_path) as server:
        print(f"view of {config.key_prefix} on {', '.join(config.connect)}: {server.url} "
              "(Ctrl-C stops)", flush=True)
        await serve_forever()


async def _replay(options: Any, log: Path, site: Path | None) -> None:
    from planner.view_server import replay_view, serve_forever

    async with replay_view(options, log, site) as server:
        print(f"replay of {log}: {server.url} (Ctrl-C stops)", flush=True)
        await serve_forever()


register("view", VIEW_HELP, _view_arguments, _run_view)
