"""The cleanup world: grid, trash, shared belief, observations, rewards, metrics, batched env.

The core modules here do no I/O (map loading in ``grid.load_grid`` aside) and import no
sockets, asyncio or MAVLink (``tests/test_layering.py`` checks). The simulated autopilots
(MAVLink boats on loopback) live in the :mod:`sim.sitl` subpackage and the field trash world in
:mod:`sim.field_world`; the core never imports either.

The names below load their module (and with it numpy and scipy) on first use, so that
:mod:`sim.team`, which the wire format uses, loads with the standard library alone;
``from sim import CleanupEnv`` works as before.
"""

from typing import TYPE_CHECKING

import lazy_loader as lazy

from .team import CLEANER, SCOUT, Team

if TYPE_CHECKING:
    from .belief import SharedBelief
    from .config import Fleet, WorldConfig
    from .env import CleanupEnv, StepResult, episode_rng
    from .grid import ACTION_DELTAS, N_ACTIONS, STAY, Grid, MapError, load_grid
    from .state import FleetState

__getattr__, __dir__, _ = lazy.attach(__name__, submod_attrs={
    "belief": ["SharedBelief"],
    "config": ["Fleet", "WorldConfig"],
    "env": ["CleanupEnv", "StepResult", "episode_rng"],
    "grid": ["ACTION_DELTAS", "N_ACTIONS", "STAY", "Grid", "MapError", "load_grid"],
    "state": ["FleetState"],
})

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
    "Team",
    "WorldConfig",
    "episode_rng",
    "load_grid",
]

