"""The ``trashfleet`` dispatch table: sub-commands register here, ``main`` runs one."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass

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
