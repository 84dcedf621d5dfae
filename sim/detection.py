"""A camera detection: the one type the simulated cameras produce and the planner fuses.

On the bus a detection travels as :class:`planner.messages.DetectionPoint` (validated JSON);
the planner converts it to this type where it reads the bus. This module imports nothing
beyond the standard library.
"""

from __future__ import annotations

from typing import NamedTuple


class Detection(NamedTuple):
    """One item a boat's camera reports: WGS84 degrees and how sure the camera is, in [0, 1]."""

    lat: float
    lon: float
    confidence: float = 1.0
