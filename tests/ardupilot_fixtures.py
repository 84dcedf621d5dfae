"""Real ArduPilot Rover SITL for integration tests (../shared/sitl/ardurover, loopback only).

The boats themselves are :class:`sim.sitl.ardupilot.ArduPilotBoat` (what ``trashfleet sim
--autopilot ardupilot`` flies); this module finds the binary, or skips the test saying why
where it is absent (a user's machine).
"""

from __future__ import annotations

from pathlib import Path

import pytest

SITL = Path(__file__).resolve().parents[2] / "shared" / "sitl"
BINARY = SITL / "ardurover"
SKIP_REASON = ("needs ../shared/sitl/ardurover (ArduPilot Rover SITL; absent on a user's "
               "machine)")


def need_sitl() -> Path:
    """The SITL binary, or skip the test with the reason."""
    if not BINARY.is_file():
        pytest.skip(SKIP_REASON)
    return BINARY


