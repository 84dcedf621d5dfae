"""Mission logs: JSON Lines, one record per step, flushed and fsynced as it is written.

Records: ``header`` (site, grid mask, vehicles, policy, run id), one ``step`` per mission step
(positions, nodes, targets, model version and digest, detections accepted/rejected, the
bridge's and bus's rejected counts, and in simulated missions the ground truth collected so
far), ``resume`` when a killed or stopped mission is continued (the new run id and the step it
goes on from), and ``end`` (why it ended, wall time, summary). A crash or a kill loses at most
the step in progress: each record is on disk before the next step starts.

``read_log`` reads one back. A line that is not a valid record (a kill can cut the last one)
is skipped and named in ``LoggedMission.skipped``; only an unreadable file or a missing header
is an error.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Self

import numpy as np

FORMAT = "trashfleet-mission-log/1"


class MissionLogError(ValueError):
    """A mission log that cannot be read (names the file and line)."""


class MissionLog:
    """Append-only writer; use as a context manager.

    ``MissionLog(path)`` starts a new log. ``MissionLog.resume(path, keep_bytes)`` continues an
    existing one after cutting it back to its first ``keep_bytes`` bytes (what the last saved
    mission state covers): anything written after that is dropped, except ``end`` records,
    which are kept so that an earlier stop stays on record.
    """

    def __init__(self, path: str | Path, *, durable: bool = True, _append: bool = False):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.durable = durable  # fsync every record: the resume state points into this file
        self._file: IO[str] | None = open(self.path, "a" if _append else "w")
        self.bytes_written = self._file.tell()

    @classmethod
    def resume(cls, path: str | Path, keep_bytes: int, *, durable: bool = True) -> MissionLog:
        """Continue the log at ``path`` from byte ``keep_bytes`` (see the class doc)."""
        path = Path(path)
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise MissionLogError(f"cannot read mission log {path}: {exc.strerror}") from None
        if keep_bytes > len(data):
            raise MissionLogError(
                f"{path} is {len(data)} bytes but the mission state covers {keep_bytes}: the log "
                "was cut after the state was saved, so steps would be lost; not resuming")
        kept_ends = [line for line in data[keep_bytes:].splitlines()
                     if _record_type(line) == "end"]
        with open(path, "r+b") as f:
            f.truncate(keep_bytes)
            for line in kept_ends:
                f.seek(0, os.SEEK_END)
                f.write(line + b"\n")
            f.flush()
            os.fsync(f.fileno())
        return cls(path, durable=durable, _append=True)

    def write(self, record: dict[str, Any]) -> None:
        if self._file is None:
            raise ValueError(f"mission log {self.path} is closed")
        self._file.write(json.dumps(record, default=_plain) + "\n")
        self._file.flush()
        if self.durable:
            os.fsync(self._file.fileno())
        self.bytes_written = self._file.tell()

    def header(self, **fields: Any) -> None:
        self.write({"type": "header", "format": FORMAT, **fields})

    def step(self, **fields: Any) -> None:
        self.write({"type": "step", **fields})

    def resumed(self, **fields: Any) -> None:
        self.write({"type": "resume", **fields})

    def end(self, **fields: Any) -> None:
        self.write({"type": "end", **fields})

    def autopilot(self, **fields: Any) -> None:
        """One boat's autopilot parameters as found and as set (or restored)."""
        self.write({"type": "autopilot", **fields})

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def _record_type(line: bytes) -> str | None:
    try:
        record = json.loads(line)
    except (json.JSONDecodeError, UnicodeDecodeError):
        return None
    return record.get("type") if isinstance(record, dict) else None


def _plain(value: object) -> object:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"cannot write {type(value).__name__} to a mission log")


@dataclass
class LoggedMission:
    """A mission read back: header, step records in order, end record (None if cut short),
    resume records, autopilot parameter records, and the lines skipped as unreadable (line
    number, why)."""

    header: dict[str, Any]
    steps: list[dict[str, Any]] = field(default_factory=list)
    end: dict[str, Any] | None = None
    resumes: list[dict[str, Any]] = field(default_factory=list)
    stops: list[dict[str, Any]] = field(default_factory=list)  # end records followed by a resume
    autopilot: list[dict[str, Any]] = field(default_factory=list)
    skipped: list[tuple[int, str]] = field(default_factory=list)

    @property
    def mask(self) -> np.ndarray:
        return np.array([[ch == "1" for ch in row] for row in self.header["mask"]])

    def skipped_summary(self) -> str:
        """'' or e.g. 'skipped 1 unreadable line (412: cut short, not JSON)'."""
        if not self.skipped:
            return ""
        shown = ", ".join(f"{n}: {why}" for n, why in self.skipped[:3])
        more = f" and {len(self.skipped) - 3} more" if len(self.skipped) > 3 else ""
        s = "s" if len(self.skipped) > 1 else ""
        return f"skipped {len(self.skipped)} unreadable line{s} ({shown}{more})"


def read_log(path: str | Path) -> LoggedMission:
    """Read a mission log; MissionLogError when the file or its header cannot be read."""
    path = Path(path)
    try:
        lines = path.read_bytes().split(b"\n")
    except OSError as exc:
        raise MissionLogError(f"cannot read mission log {path}: {exc.strerror}") from None
    mission: LoggedMission | None = None
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        record, why = _parse_record(line)
        if mission is None:
            if record is None or record["type"] != "header" or record.get("format") != FORMAT:
                raise MissionLogError(f"{path}:{number}: expected a {FORMAT} header first")
            mission = LoggedMission(record)
        elif record is None:
            mission.skipped.append((number, why))
        else:
            _add_record(mission, record)
    if mission is None:
        raise MissionLogError(f"{path}: empty mission log")
    return mission


def _parse_record(line: bytes) -> tuple[dict[str, Any] | None, str]:
    try:
        record = json.loads(line)
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError):
        return None, "cut short or not JSON"
    if not isinstance(record, dict) or not isinstance(record.get("type"), str):
        return None, "not a record (expected a JSON object with a 'type')"
    return record, ""


def _add_record(mission: LoggedMission, record: dict[str, Any]) -> None:
    kind = record["type"]
    if kind == "step":
        mission.steps.append(record)
    elif kind == "end":
        mission.end = record
    elif kind == "autopilot":
        mission.autopilot.append(record)
    elif kind == "resume":
        mission.resumes.append(record)
        if mission.end is not None:  # the mission was stopped, then continued
            mission.stops.append(mission.end)
            mission.end = None
