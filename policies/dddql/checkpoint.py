"""Checkpoint format of a trained fleet: one network per team plus what it was trained on.

A checkpoint is a torch file ``NAME.pt`` holding ``{"format", "networks": {team: state_dict},
"network": {config}, "world": WorldConfig fields, "metadata": {...}}`` and a JSON sidecar
``NAME.json`` with the same metadata for people and tools (map, fleet, parameters, network,
training wall time, env steps, updates, evaluation row).

Shipped checkpoints live in ``policies/dddql/checkpoints/``; ``resolve_checkpoint`` accepts a
path or the name of a shipped one.
"""

from __future__ import annotations

import json
import os
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from sim import WorldConfig
from sim.team import TEAM_LABELS

from .network import DuelingQNet

FORMAT = "trashfleet-dddql/1"
SHIPPED_DIR = Path(__file__).resolve().parent / "checkpoints"
TEAMS = TEAM_LABELS  # the networks of a fleet checkpoint, by team label


TORCH_READ_ERRORS = (OSError, RuntimeError, EOFError, ValueError, pickle.UnpicklingError)
"""What ``torch.load(..., weights_only=True)`` raises for a missing, damaged or code-carrying file."""


def torch_read_problem(exc: BaseException) -> str:
    """One line saying why ``torch.load(..., weights_only=True)`` refused a file (torch's own
    text for a refused unpickling advises weights_only=False, which would run what it holds)."""
    if isinstance(exc, pickle.UnpicklingError):
        return ("not a file of tensors and plain values (damaged, or it would run code when "
                "loaded; not loaded)")
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


class CheckpointError(ValueError):
    """A checkpoint that cannot be found or read."""


@dataclass
class FleetCheckpoint:
    networks: dict[str, DuelingQNet]
    world: WorldConfig
    metadata: dict[str, Any]


def shipped_checkpoints() -> list[str]:
    """Names of the checkpoints shipped with the package."""
    return sorted(p.stem for p in SHIPPED_DIR.glob("*.pt"))


def resolve_checkpoint(name_or_path: str | os.PathLike) -> Path:
    """A checkpoint path from a path or the name of a shipped checkpoint."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    shipped = SHIPPED_DIR / f"{name_or_path}.pt"
    if shipped.is_file():
        return shipped
    raise CheckpointError(
        f"checkpoint '{name_or_path}' is neither a file nor a shipped checkpoint; "
        f"shipped: {shipped_checkpoints() or 'none'}"
    )


def save_checkpoint(
    path: str | os.PathLike,
    networks: dict[str, DuelingQNet],
    world: WorldConfig,
    metadata: dict[str, Any],
) -> Path:
    """Write ``path`` (.pt) and its JSON sidecar atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    first = next(iter(networks.values()))
    payload = {
        "format": FORMAT,
        "networks": {team: net.state_dict() for team, net in networks.items()},
        "network": dict(first.config),
        "world": world.model_dump(),
        "metadata": metadata,
    }
    tmp = path.with_suffix(".pt.tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)
    sidecar = {"format": FORMAT, "network": dict(first.config), "world": world.model_dump(),
               **metadata}
    tmp_json = path.with_suffix(".json.tmp")
    tmp_json.write_text(json.dumps(sidecar, indent=2, default=str) + "\n")
    os.replace(tmp_json, path.with_suffix(".json"))
    return path


def load_checkpoint(name_or_path: str | os.PathLike) -> FleetCheckpoint:
    """Load a checkpoint written by :func:`save_checkpoint`."""
    path = resolve_checkpoint(name_or_path)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except TORCH_READ_ERRORS as exc:
        raise CheckpointError(f"cannot read checkpoint {path}: {torch_read_problem(exc)}") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a {FORMAT} checkpoint")
    try:
        return _fleet_from(payload)
    except (KeyError, TypeError, AttributeError, RuntimeError, ValueError) as exc:
        # a file of the right format whose content is not a fleet (damaged, or written by
        # something else): one error naming the file, never a traceback from deep in torch
        detail = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise CheckpointError(f"{path}: not a usable {FORMAT} checkpoint "
                              f"({type(exc).__name__}: {detail})") from None


def _fleet_from(payload: dict[str, Any]) -> FleetCheckpoint:
    weights_by_team = payload["networks"]
    if not isinstance(weights_by_team, dict) or sorted(weights_by_team) != sorted(TEAMS):
        raise ValueError(f"expected one network per team {list(TEAMS)}, got "
                         f"{sorted(weights_by_team) if isinstance(weights_by_team, dict) else type(weights_by_team).__name__}")
    networks = {}
    for team, weights in weights_by_team.items():
        net = DuelingQNet(**payload["network"])
        net.load_state_dict(weights)
        net.eval()
        networks[team] = net
    metadata = payload["metadata"]
    if not isinstance(metadata, dict):
        raise ValueError(f"metadata: expected a mapping, got {type(metadata).__name__}")
    return FleetCheckpoint(networks, WorldConfig(**payload["world"]), metadata)


def ship_checkpoint(
    source: str | os.PathLike, name: str, evaluation: dict[str, Any],
    training_phases: list[dict[str, Any]] | None = None,
) -> Path:
    """Copy a trained checkpoint into the package as ``name`` with its evaluation row(s)
    (``evaluation``: e.g. ``{"scenario_A": row, "scenario_B": row}`` from ``trashfleet eval``)
    and, for a run resumed with other settings, what each phase ran (a checkpoint's
    ``train_config`` holds only the last phase's)."""
    loaded = load_checkpoint(source)
    metadata = {**loaded.metadata, "name": name, "evaluation": evaluation,
                "shipped_from": str(source)}
    if training_phases:
        metadata["training_phases"] = training_phases
    return save_checkpoint(SHIPPED_DIR / f"{name}.pt", loaded.networks, loaded.world, metadata)
