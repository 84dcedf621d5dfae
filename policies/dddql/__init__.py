"""DDDQL: a dueling double deep Q-network per team with prioritized replay (docs/world.md, "DDDQL").

features (egocentric multi-scale views) -> network (small dueling CNN) -> policy (masked
greedy in Q) ; replay (sum-tree PER) + train (the loop) ; checkpoint (the file format).
"""

from .checkpoint import load_checkpoint, save_checkpoint, shipped_checkpoints
from .policy import DDDQLPolicy

__all__ = ["DDDQLPolicy", "load_checkpoint", "save_checkpoint", "shipped_checkpoints"]
