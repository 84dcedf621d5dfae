"""Policies by name, for the CLI, the evaluation protocol and field configs, and the one parser
of a policy reference: a registered name (``greedy``), a shipped DDDQL fleet
(``dddql:<name>``) or a checkpoint file (a path).
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from .base import Policy, RandomValidPolicy
from .greedy import AuthorsCodeGreedyPolicy, GreedyPolicy
from .lawn_mower import LawnMowerPolicy
from .pso import PSOPolicy
from .random_walker import RandomWalkerPolicy

POLICIES: dict[str, Callable[..., Policy]] = {
    "random": RandomValidPolicy,
    GreedyPolicy.name: GreedyPolicy,
    AuthorsCodeGreedyPolicy.name: AuthorsCodeGreedyPolicy,
    PSOPolicy.name: PSOPolicy,
    LawnMowerPolicy.name: LawnMowerPolicy,
    RandomWalkerPolicy.name: RandomWalkerPolicy,
}


def _dddql(seed: int | None = None, checkpoint: str = "") -> Policy:
    from .dddql import DDDQLPolicy  # torch loads only when a learned policy is asked for

    if not checkpoint:
        raise ValueError("policy 'dddql' needs a checkpoint (a path or a shipped name)")
    return DDDQLPolicy(seed=seed, checkpoint=checkpoint)


# Policies that need a trained checkpoint: not part of ``policy_names()``.
LEARNED: dict[str, Callable[..., Policy]] = {"dddql": _dddql}


def policy_names() -> list[str]:
    """Policies that need nothing but a seed (the heuristics and the random baseline)."""
    return sorted(POLICIES)


def make_policy(name: str, seed: int | None = None, **options: object) -> Policy:
    """Build a policy by name; raises ValueError naming the known ones."""
    known = {**POLICIES, **LEARNED}
    if name not in known:
        raise ValueError(f"unknown policy '{name}'; expected one of {sorted(known)}")
    return known[name](seed=seed, **options)


SHIPPED_PREFIX = "dddql:"
"""How a reference names a checkpoint shipped in the package: ``dddql:scenario_B_greedy-guided``."""
CHECKPOINT_SUFFIXES = (".pt", ".pth", ".ckpt")
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]*$")


@dataclass(frozen=True)
class PolicyRef:
    """A parsed policy reference: exactly one of a registered policy ``name``, a ``shipped``
    checkpoint name, or a checkpoint ``path`` (relative to whoever wrote it until
    :meth:`resolved`)."""

    name: str | None = None
    shipped: str | None = None
    path: Path | None = None

    @property
    def learned(self) -> bool:
        """Whether the reference runs a DDDQL network (a checkpoint, shipped or not)."""
        return self.name is None

    def resolved(self, base_dir: Path) -> PolicyRef:
        """The same reference with a checkpoint path made absolute against ``base_dir``."""
        if self.path is None:
            return self
        return PolicyRef(path=(base_dir / self.path).resolve())

    def sidecar(self) -> Path | None:
        """The JSON sidecar of a learned reference's checkpoint (None for a registered name)."""
        if self.shipped is not None:
            from .dddql.checkpoint import SHIPPED_DIR  # torch: only for a learned policy

            return SHIPPED_DIR / f"{self.shipped}.json"
        return None if self.path is None else self.path.with_suffix(".json")

    def make(self, seed: int | None = None) -> Policy:
        """The policy this reference names."""
        if self.name is not None:
            return make_policy(self.name, seed=seed)
        return make_policy("dddql", seed=seed, checkpoint=str(self.shipped or self.path))

    def __str__(self) -> str:
        if self.shipped is not None:
            return SHIPPED_PREFIX + self.shipped
        return self.name if self.name is not None else str(self.path)


def parse_policy_ref(text: str) -> PolicyRef:
    """Parse a policy reference; a ValueError says what was expected. A shipped name must be
    shipped and a registered name registered; a checkpoint path is not opened here."""
    if not text.strip():
        raise ValueError("expected a policy name (e.g. 'greedy') or a checkpoint path, got ''")
    if text.startswith(SHIPPED_PREFIX):
        return PolicyRef(shipped=_shipped_name(text.removeprefix(SHIPPED_PREFIX)))
    if text.endswith(CHECKPOINT_SUFFIXES) or "/" in text or "\\" in text:
        return PolicyRef(path=Path(text))
    if not _NAME_RE.match(text):
        raise ValueError(
            "expected a policy name (letters, digits, '-', '_') or a checkpoint path ending in "
            f"{', '.join(CHECKPOINT_SUFFIXES)}, got {text!r}")
    if text not in policy_names():
        raise ValueError(f"expected a policy name (one of: {', '.join(policy_names())}), "
                         f"'{SHIPPED_PREFIX}<shipped checkpoint>' or a checkpoint path, got {text!r}")
    return PolicyRef(name=text)


def _shipped_name(name: str) -> str:
    from .dddql.checkpoint import shipped_checkpoints  # torch: only when one is named

    shipped = shipped_checkpoints()
    if name not in shipped:
        raise ValueError(f"expected '{SHIPPED_PREFIX}' and a shipped DDDQL checkpoint "
                         f"(one of: {', '.join(shipped) or 'none shipped'}), got {name!r}")
    return name
