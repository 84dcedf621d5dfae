"""The cleanup world: grid, trash, shared belief, observations, rewards, metrics, batched env.

The core modules here do no I/O (map loading in ``grid.load_grid`` aside) and import no
sockets, asyncio or MAVLink (``tests/test_layering.py`` checks). The simulated autopilots
(MAVLink boats on loopback) live in the :mod:`sim.sitl` subpackage and the field trash world in
:mod:`sim.field_world`; the core never imports either.
"""

from .belief import SharedBelief
from .config import CLEANER, SCOUT, Fleet, WorldConfig
from .env import CleanupEnv, StepResult, episode_rng
from .grid import ACTION_DELTAS, N_ACTIONS, STAY, Grid, MapError, load_grid
from .state import FleetState

__all__ = [
    "ACTION_DELTAS",
    "CLEANER",
    "N_ACTIONS",
    "SCOUT",
    "STAY",
    "CleanupEnv",
    "Fleet",
    "FleetState",
    "Grid",
    "MapError",
    "SharedBelief",
    "StepResult",
    "WorldConfig",
    "episode_rng",
    "load_grid",
]
