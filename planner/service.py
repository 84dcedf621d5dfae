"""Running the mission service as a process: signals, logging, and errors a user can act on.

``run_until_signal`` runs a coroutine with SIGINT and SIGTERM both turned into a cancellation
that names the signal (``task.cancel("SIGTERM")``), so the mission's cleanup (hold the boats,
write the end record) runs for ``kill``, ``systemctl stop`` and ``docker stop`` as it does for
Ctrl-C. ``configure_logging`` sends log records to stderr at the chosen level and to a file in
the run folder at INFO or finer, so the bridge's "lost"/"regained" events are on record.
``operational_error`` turns the failures a user can fix (a port in use, a bad endpoint, a
boat that never answered, a damaged state file) into one line.
"""

from __future__ import annotations

import asyncio
import logging
import signal
from collections.abc import Coroutine
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")
LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")
LOG_FILE = "planner.log"
_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


class Interrupted(Exception):
    """The service was stopped by a signal (its name in ``signal_name``)."""

    def __init__(self, signal_name: str):
        self.signal_name = signal_name
        super().__init__(f"stopped by {signal_name}")

    @property
    def exit_status(self) -> int:
        """The shell's convention: 128 + the signal number."""
        return 128 + int(getattr(signal, self.signal_name, signal.SIGINT))


def run_until_signal(coro: Coroutine[Any, Any, T]) -> T:
    """``asyncio.run(coro)``, with SIGINT/SIGTERM cancelling it; raises :class:`Interrupted`."""
    return asyncio.run(_main(coro))


async def _main(coro: Coroutine[Any, Any, T]) -> T:
    loop = asyncio.get_running_loop()
    task = asyncio.ensure_future(coro)
    caught: list[str] = []

    def stop(name: str) -> None:
        caught.append(name)
        task.cancel(name)

    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop, sig.name)
    try:
        return await task
    except asyncio.CancelledError:
        if caught:
            raise Interrupted(caught[0]) from None
        raise
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)


def configure_logging(folder: Path, level: str = "WARNING") -> Path:
    """Log to stderr at ``level`` and to ``folder/planner.log`` at min(level, INFO)."""
    if level.upper() not in LOG_LEVELS:
        raise ValueError(f"log level must be one of {', '.join(LOG_LEVELS)}, got {level!r}")
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / LOG_FILE
    release_logging()
    root = logging.getLogger()
    console = logging.StreamHandler()
    console.setLevel(level.upper())
    file = logging.FileHandler(path)
    file.setLevel(min(logging.getLevelName(level.upper()), logging.INFO))
    for handler in (console, file):
        handler.setFormatter(logging.Formatter(_FORMAT))
        handler._trashfleet = True  # type: ignore[union-attr]  # our marker (see above)
        root.addHandler(handler)
    root.setLevel(min(h.level for h in (console, file)))
    return path


def release_logging() -> None:
    """Remove and close the handlers :func:`configure_logging` added (planner.log is flushed
    and closed; a later command or test does not write to this one's streams)."""
    root = logging.getLogger()
    for handler in list(root.handlers):
        if getattr(handler, "_trashfleet", False):
            root.removeHandler(handler)
            handler.close()


def operational_error(exc: BaseException) -> str | None:
    """One line for a failure the user can act on, or None for anything else (a bug)."""
    import pydantic
    import zenoh

    from bridge import BridgeError
    from policies.dddql.checkpoint import CheckpointError

    from .bus_security import SecurityConfigError
    from .mission_log import MissionLogError
    from .mission_state import MissionStateError

    if isinstance(exc, pydantic.ValidationError):  # e.g. a BusConfig the site led to
        err = exc.errors()[0]
        where = ".".join(str(p) for p in err["loc"]) or exc.title
        return f"{exc.title} {where}: {err['msg']}"
    if isinstance(exc, zenoh.ZError):
        return (f"Zenoh: {_first_line(exc)} (check the site's zenoh endpoints: a port in use, "
                "an address that is not this machine's, or a missing certificate)")
    if isinstance(exc, (BridgeError, MissionLogError, MissionStateError, SecurityConfigError,
                        CheckpointError)):  # a fleet file given by --policy or the site
        return _first_line(exc)
    if isinstance(exc, OSError):
        return f"{exc.strerror or exc}{f': {exc.filename}' if exc.filename else ''}"
    return None


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__
