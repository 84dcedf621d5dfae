"""The ``trashfleet`` command line: one sub-command per job, dispatched from a table.

Adding a command is one function that declares its arguments, one that runs it, and one
``register(...)`` line (:mod:`planner.cli.dispatch`) at the bottom of the module that owns the
job (here :mod:`~planner.cli.evaluate`, :mod:`~planner.cli.train`, :mod:`~planner.cli.mission`,
:mod:`~planner.cli.view`)::

    def _train_arguments(parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--map", required=True)

    def _train(args: argparse.Namespace) -> int:
        ...
        return 0

    register("train", "train the DDDQL teams", _train_arguments, _train)

A command reports a user mistake by raising :class:`CliError`: ``main`` prints it as one line
(``trashfleet <command>: error: ...``) and exits with status 2, without a traceback.
"""

from . import evaluate, mission, train, view  # noqa: F401  (each registers its commands)
from .arguments import (
    add_world_arguments,
    config_arguments,
    config_from_arguments,
    load_map,
    parse_duration,
    world_config,
)
from .dispatch import COMMANDS, CliError, build_parser, main, register

__all__ = ["COMMANDS", "CliError", "add_world_arguments", "build_parser", "config_arguments",
           "config_from_arguments", "load_map", "main", "parse_duration", "register",
           "world_config"]
