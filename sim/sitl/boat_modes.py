"""Rover's flight modes as :class:`~sim.sitl.boat.SitlBoat` models them: their numbers, and
which of them behave alike (need a position estimate, steer themselves, take pilot input).

Tables only, read by the boat and by its parts (:mod:`sim.sitl.boat_telemetry`,
:mod:`sim.sitl.boat_commands`, :mod:`sim.sitl.boat_fence`); the mode changes themselves are
:mod:`sim.sitl.boat_commands`'.
"""

from __future__ import annotations

from pymavlink import mavutil

# Rover's mode numbers: pymavlink's table, the one the bridge reads too (bridge/modes.py);
# the boat models only these of them (others are refused, as a mode it cannot enter)
MODELLED_MODES = ("MANUAL", "ACRO", "STEERING", "HOLD", "LOITER", "AUTO", "RTL", "SMART_RTL",
                  "GUIDED", "INITIALISING")
MODES = {name: number for number, name in mavutil.mode_mapping_rover.items()
         if name in MODELLED_MODES}
MODE_NAMES = {v: k for k, v in MODES.items()}
_NEEDS_POSITION = {"LOITER", "AUTO", "RTL", "SMART_RTL", "GUIDED"}
_AUTOPILOT_MODES = {"GUIDED", "AUTO", "RTL", "SMART_RTL", "LOITER"}  # base_mode GUIDED_ENABLED
_MANUAL_INPUT_MODES = {"MANUAL", "ACRO", "STEERING"}  # base_mode MANUAL_INPUT_ENABLED
_THROTTLE_OFF_MODES = {"HOLD", "MANUAL", "ACRO", "STEERING"}  # no pilot: the boat glides
_DRIVING_MODES = {"GUIDED", "AUTO", "RTL", "SMART_RTL"}  # where DO_CHANGE_SPEED applies
