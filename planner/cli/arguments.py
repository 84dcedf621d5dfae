"""Arguments several commands share: the world options, map loading, durations, and options
generated from a config dataclass (one declaration per knob, with its help text)."""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
from typing import Any

from .dispatch import CliError

SITE_SUFFIXES = (".yaml", ".yml")


def add_world_arguments(parser: argparse.ArgumentParser) -> None:
    """--preset, --scout-radius and --set KEY=VALUE: every WorldConfig value is settable."""
    parser.add_argument(
        "--preset",
        default="paper",
        help="world parameter set: paper (default; docs/world.md), paper_text (scout radius 6) or "
        "authors_code (the two rules of the authors' code that move results: launch discs not "
        "marked covered at reset, scouts hop one-cell strips of land)",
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


def world_config(args: argparse.Namespace, base: dict[str, Any] | None = None) -> Any:
    """The WorldConfig the arguments ask for on top of ``base`` (a site's fleet, say), or
    CliError naming the bad value."""
    import yaml
    from pydantic import ValidationError

    from sim import WorldConfig

    overrides: dict[str, object] = dict(base or {})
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
    from sim import MapError, load_grid

    try:
        return load_grid(path)
    except MapError as exc:  # a bad sidecar too: load_grid names it
        raise CliError(str(exc)) from None
    except OSError as exc:
        raise CliError(f"cannot read map file {path}: {exc.strerror}") from None


def load_site(path: str) -> Any:
    """A site config, or CliError saying what is wrong with it."""
    from planner.site import SiteConfigError
    from planner.site import load_site as load

    try:
        return load(path)
    except SiteConfigError as exc:
        raise CliError(str(exc)) from None


def site_fleet_world(site: Any) -> dict[str, Any]:
    """WorldConfig settings for a site's fleet (each team's vehicles must share a speed and a
    camera radius: the world has one per team) and its mission length."""
    from sim.team import Team

    world: dict[str, Any] = {"episode_length": site.mission_steps}
    for team in Team:
        vehicles = [v for v in site.vehicles if v.team == team.label]
        world[f"n_{team.label}s"] = len(vehicles)
        if not vehicles:
            continue
        speeds = {v.cells_per_step for v in vehicles}
        radii = {v.radius_cells for v in vehicles}
        if len(speeds) > 1 or len(radii) > 1:
            raise CliError(f"site {site.name}: the {team.label}s differ in speed {sorted(speeds)} "
                           f"or camera radius {sorted(radii)} cells; the simulator needs one of each "
                           "per team (export the grid with 'trashfleet site export' and give "
                           "--set values instead)")
        world[f"{team.label}_speed"] = speeds.pop()
        world[f"{team.label}_radius"] = radii.pop()
    return world


def load_map_or_site(path: str) -> tuple[Any, dict[str, Any]]:
    """The grid of a CSV map or of a site YAML, and the world settings of a site's fleet and
    mission length (none for a CSV map)."""
    if path.endswith(SITE_SUFFIXES):
        site = load_site(path)
        return site.grid, site_fleet_world(site)
    return load_map(path), {}


def parse_duration(text: str) -> float:
    """'2h', '30m', '90s', '1h30m' or plain seconds -> seconds."""
    import re

    parts = re.fullmatch(r"\s*(?:(\d+(?:\.\d+)?)h)?\s*(?:(\d+(?:\.\d+)?)m)?\s*(?:(\d+(?:\.\d+)?)s?)?\s*", text)
    if not text.strip() or parts is None:
        raise CliError(f"--budget expects a duration like 2h, 45m, 90s or 1h30m, got '{text}'")
    h, m, sec = (float(x) if x else 0.0 for x in parts.groups())
    return h * 3600 + m * 60 + sec



def config_arguments(parser: argparse.ArgumentParser, config: type, *,
                     required: Sequence[str] = (), skip: Sequence[str] = ()) -> None:
    """One option per field of the dataclass ``config`` (see ``policies.dddql.train_config.knob``:
    its metadata holds the flag, help, kind and choices); the defaults are the field's."""
    import dataclasses

    for f in dataclasses.fields(config):
        if f.name in skip:
            continue
        meta, flag = f.metadata, _flag(f)
        kind = meta.get("kind")
        if kind in ("negate", "switch"):
            parser.add_argument(flag, dest=f.name, help=meta["help"],
                                action="store_false" if kind == "negate" else "store_true")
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
