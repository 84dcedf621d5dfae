"""What a mission writes each step so that a killed planner can resume: ``state.npz``.

After every step record reaches the log (flushed and fsynced), the mission saves its state
next to it: the shared belief (model and its history, coverage, trails), the steps done (also the
last model version: one per step), the run ids so far (the lineage: each resume is a new planner
run), the rejected counts, and the byte length of the log up to and including that step's
record. The file is written to a temporary name, fsynced and renamed over the old one, so at
any instant ``state.npz`` is one whole step's state (a kill mid-write leaves the previous one).

Resuming (``trashfleet run --resume`` / ``sim --resume``) loads it, cuts the log back to the
recorded length (a step record written after the last saved state, or a line cut by the kill,
is removed: that step is planned again, so no step is lost or logged twice), and goes on from
the next step. Simulated missions add their world (trash, boats) under ``extras``. The state
must be of the same site and fleet (checked).
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sim import SharedBelief

from .mission_log import MissionLog

FORMAT = "trashfleet-mission-state/1"
STATE_FILE = "state.npz"
_BELIEF_ARRAYS = ("_models", "coverage", "covered_count", "trail")


class MissionStateError(ValueError):
    """A state file that cannot be resumed from (names the file and what is wrong)."""


@dataclass
class MissionState:
    """One step's durable state (see the module doc)."""

    steps_done: int  # step records in the log: the next step's index, the last model version
    runs: list[dict[str, Any]]  # [{"id", "started"}, ...], oldest first
    log_bytes: int
    belief: dict[str, np.ndarray]
    belief_head: int
    rejected: Counter = field(default_factory=Counter)
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)  # e.g. site name, shape: checked on load

    # -- from and into the live objects -------------------------------------------------------
    @classmethod
    def capture(cls, belief: SharedBelief, **fields: Any) -> MissionState:
        """A copy of ``belief``'s arrays plus the given fields."""
        arrays = {name: np.array(getattr(belief, name)) for name in _BELIEF_ARRAYS}
        return cls(belief=arrays, belief_head=int(belief._head), **fields)

    def restore_belief(self, belief: SharedBelief) -> None:
        """Write the saved arrays into ``belief`` (same grid and fleet: checked)."""
        for name in _BELIEF_ARRAYS:
            have, saved = getattr(belief, name), self.belief[name]
            if have.shape != saved.shape or have.dtype != saved.dtype:
                raise MissionStateError(
                    f"saved belief array {name} is {saved.dtype}{list(saved.shape)}, this site "
                    f"needs {have.dtype}{list(have.shape)}: the state is from another site or fleet")
            np.copyto(have, saved)
        belief._head = self.belief_head

    # -- file ----------------------------------------------------------------------------------
    def save(self, folder: Path) -> Path:
        """Write ``folder/state.npz`` atomically and durably."""
        path = Path(folder) / STATE_FILE
        tmp = path.with_name(path.name + ".tmp")
        header = {"format": FORMAT, "steps_done": self.steps_done,
                  "runs": self.runs, "log_bytes": self.log_bytes,
                  "belief_head": self.belief_head, "rejected": dict(self.rejected),
                  "meta": self.meta, "extras": sorted(self.extras)}
        arrays = {f"belief.{k}": v for k, v in self.belief.items()}
        arrays.update({f"extra.{k}": np.asarray(v) for k, v in self.extras.items()})
        with open(tmp, "wb") as f:
            # numpy's stub: **kwds also match savez's allow_pickle: bool, so any dict is refused
            np.savez(f, header=np.array(json.dumps(header)), **arrays)  # type: ignore[arg-type]
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        _fsync_dir(path.parent)
        return path

    @classmethod
    def load(cls, folder: Path) -> MissionState:
        """Read ``folder/state.npz``; MissionStateError says what is missing or wrong."""
        path = Path(folder) / STATE_FILE
        if not path.is_file():
            raise MissionStateError(f"no {STATE_FILE} in {folder}: nothing to resume (a mission "
                                    "writes it after its first step)")
        expected = (f"a {FORMAT} file with the belief arrays {list(_BELIEF_ARRAYS)}, as a "
                    "mission writes it")
        try:
            with np.load(path, allow_pickle=False) as data:
                header = json.loads(str(data["header"]))
                belief = {k.removeprefix("belief."): data[k] for k in data.files
                          if k.startswith("belief.")}
                extras = {k.removeprefix("extra."): data[k] for k in data.files
                          if k.startswith("extra.")}
            if header.get("format") != FORMAT or set(belief) != set(_BELIEF_ARRAYS):
                raise ValueError("another format")
            return cls(steps_done=int(header["steps_done"]),
                       runs=list(header["runs"]), log_bytes=int(header["log_bytes"]),
                       belief=belief, belief_head=int(header["belief_head"]),
                       rejected=Counter(header["rejected"]), extras=extras,
                       meta=dict(header["meta"]))
        # a cut or foreign file fails in zipfile, numpy or json, or has fields of other types
        except (OSError, ValueError, KeyError, TypeError, AttributeError, EOFError,
                zipfile.BadZipFile) as exc:
            raise MissionStateError(f"{path}: expected {expected} ({type(exc).__name__}: "
                                    f"{exc}); not resuming") from None

    def autopilot_originals(self) -> dict[str, dict[str, float]]:
        """Each boat's autopilot parameters as the first run found them (vehicle id -> name ->
        value), for restoring at the end; MissionStateError when the saved table is not that
        (the names are sent to the autopilots, so nothing else may get through)."""
        saved = self.meta.get("autopilot_originals", {})
        expected = ("{vehicle id: {parameter name of 1-16 ASCII characters: finite number}}, "
                    "as a mission saves it")
        if not isinstance(saved, dict) or not all(
                isinstance(vehicle, str) and isinstance(table, dict)
                and all(_param_entry(name, value) for name, value in table.items())
                for vehicle, table in saved.items()):
            raise MissionStateError(f"the saved state's autopilot_originals is not {expected}; "
                                    "not resuming")
        return {vehicle: {name: float(value) for name, value in table.items()}
                for vehicle, table in saved.items()}

    def check_site(self, site_name: str, vehicle_ids: list[str]) -> None:
        """MissionStateError unless the state was saved by a mission of this site and fleet
        (a belief of the same shape from another site would be restored silently)."""
        saved = (self.meta.get("site"), self.meta.get("vehicles"))
        if saved != (site_name, list(vehicle_ids)):
            raise MissionStateError(
                f"the saved state is of site {saved[0]!r} with vehicles {saved[1]}, this "
                f"mission is {site_name!r} with {list(vehicle_ids)}: resume with that site file")


def _param_entry(name: object, value: object) -> bool:
    return (isinstance(name, str) and 0 < len(name) <= 16 and name.isascii()
            and isinstance(value, int | float) and not isinstance(value, bool)
            and bool(np.isfinite(value)))


def open_run_log(folder: Path, state: MissionState | None) -> MissionLog:
    """The run's ``mission.jsonl``: a new log, or the old one cut back to what ``state``
    covers (a resume)."""
    path = Path(folder) / "mission.jsonl"
    return MissionLog.resume(path, state.log_bytes) if state is not None else MissionLog(path)


def model_digest(belief: SharedBelief) -> str:
    """A short hash of the model and coverage now: logged per step, so a resume can be checked
    against the last step before a kill."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(belief.model[0, :-1]).tobytes())
    h.update(np.ascontiguousarray(belief.coverage[0, :-1]).tobytes())
    return h.hexdigest()[:16]


def _fsync_dir(folder: Path) -> None:
    """Make a rename durable (POSIX: the directory entry lives in the directory)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return  # e.g. a platform without directory fds: the rename is still atomic
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
