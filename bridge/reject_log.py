"""A drop counter that logs without flooding, for anything that refuses untrusted input.

:class:`RejectLog` counts every dropped message by a short reason ("GLOBAL_POSITION_INT.lat
out of range", "unsigned", "json", "future stamp", ...) and logs a WARNING the first time a
reason occurs, then at most one line per reason every ``interval_s`` carrying the count since
the last line.

Standard library only: the bridge (:mod:`bridge.edge`, with the MAVLink rules as hints) and the
Zenoh bus client (:mod:`planner.bus_client`, which must not load pymavlink) both use it.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from collections.abc import Callable

log = logging.getLogger(__name__)

LOG_INTERVAL_S = 10.0


class RejectLog:
    """Counts dropped messages by reason and logs them without one line per packet: the first
    of a reason at once, then one line per reason per ``interval_s`` with the count since.
    ``what`` names the messages in the log ("MAVLink message", "detection"); ``hint`` says
    what a reason's field expects (none by default)."""

    def __init__(self, interval_s: float = LOG_INTERVAL_S,
                 clock: Callable[[], float] = time.monotonic,
                 logger: logging.Logger = log, *, what: str = "message",
                 hint: Callable[[str], str] | None = None) -> None:
        self.counts: Counter[str] = Counter()
        self.interval_s = interval_s
        self._clock = clock
        self._log = logger
        self._what = what
        self._hint = hint if hint is not None else (lambda _reason: "")
        self._last_line: dict[str, float] = {}
        self._pending: Counter[str] = Counter()

    def reject(self, reason: str, detail: str = "") -> None:
        """Count one dropped message; log it if this reason has not been logged lately."""
        self.counts[reason] += 1
        now = self._clock()
        last = self._last_line.get(reason)
        if last is None:
            self._last_line[reason] = now
            hint = self._hint(reason)
            self._log.warning("dropped a %s: %s%s%s", self._what, reason,
                              f" (expected {hint})" if hint else "",
                              f"; {detail}" if detail else "")
            return
        self._pending[reason] += 1
        if now - last >= self.interval_s:
            self._line(reason, now - last)
            self._last_line[reason] = now

    def flush(self) -> None:
        """Log the counts not logged yet (on close)."""
        now = self._clock()
        for reason in list(self._pending):
            self._line(reason, now - self._last_line[reason])
            self._last_line[reason] = now

    def _line(self, reason: str, seconds: float) -> None:
        count = self._pending.pop(reason, 0)
        if count:
            self._log.warning("dropped %d more %s%s in %.0f s: %s", count, self._what,
                              "" if count == 1 else "s", seconds, reason)
