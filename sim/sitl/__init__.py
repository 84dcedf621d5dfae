"""Simulated autopilots on loopback MAVLink: what ``trashfleet sim`` and the tests fly.

* :mod:`sim.sitl.boat`: :class:`~sim.sitl.boat.SitlBoat`, our SITL-like ArduPilot Rover
  motorboat (asyncio, UDP/TCP on 127.0.0.1, pymavlink), with its parts as mixins in
  ``boat_fence``, ``boat_telemetry``, ``boat_commands``, ``boat_mission`` and ``boat_params``
  (Rover's mode tables in ``boat_modes``);
* :mod:`sim.sitl.ardupilot`: :class:`~sim.sitl.ardupilot.ArduPilotBoat`, a real ArduPilot
  Rover SITL process (``ardurover``) per boat;
* :mod:`sim.sitl.boat_model`: the boat's motion in WGS84 (pure, no I/O), and
  :mod:`sim.sitl.autopilot_params`: its ArduPilot parameter table.

Unlike the sim core (:mod:`sim`), these do I/O; the core never imports them
(``tests/test_layering.py``). This file imports nothing: import the module you need.
"""
