# Port Vauban, Antibes, France: a marina with narrow lanes between pontoons.
#
# Where: the main basin of Port Vauban, between Vieil Antibes (the old town, south) and the
# Fort Carre headland (north, ~43.590 N 7.126 E); the outer mole with the superyacht quay
# (Quai des Milliardaires, IYCC) closes it to the east, the entrance opens to the north /
# north-east. The basin is believed to span ~43.5828-43.5890 N and ~7.1240-7.1300 E
# (~690 m x ~480 m).
# UNCERTAINTY: coordinates drawn from memory, without map access; the quay positions may be
# off by tens of metres, possibly ~100 m. The outer ring keeps ~25-40 m inside the believed
# quays, and its south-east (Bastion Saint-Jaume) and north-west (Anse Saint-Roch) corners
# are cut off. The pontoons below are SCHEMATIC: two rows of eight regular north-south
# pontoons stand in for the real ones, whose number, length and orientation are not known
# here. Check the ring against an orthophoto, survey the pontoons and replace the holes (or
# import a surveyed GeoJSON), and get the harbour master's permission before any field use.
#
# Grid: 10 m cells (the paper's size), ~580 m north-south x ~435 m east-west, UTM zone 32N.
name: antibes-port-vauban
description: Port Vauban marina, two rows of schematic pontoons with lanes, free water at the entrance

area:
  # Outer ring as [lon, lat] pairs (WGS84 degrees, longitude first, GeoJSON order).
  polygon:
    - [7.12430, 43.58340]
    - [7.12888, 43.58340]
    - [7.12969, 43.58398]
    - [7.12969, 43.58862]
    - [7.12517, 43.58862]
    - [7.12430, 43.58799]
  # Pontoons with their moored boats (~22 m wide, rows 50 m apart, so lanes of ~28 m, i.e.
  # 2-3 cells). The south row (~175 m long) reaches over the area's edge towards the old
  # town quay; only the part inside is cut out. An east-west fairway (~55 m) separates it
  # from the middle row (~160 m long); the northern ~180 m, towards the entrance, is free.
  holes:
    # south row (old town side)
    - [[7.12455, 43.58326], [7.12482, 43.58326], [7.12482, 43.58484], [7.12455, 43.58484]]
    - [[7.12517, 43.58326], [7.12544, 43.58326], [7.12544, 43.58484], [7.12517, 43.58484]]
    - [[7.12579, 43.58326], [7.12606, 43.58326], [7.12606, 43.58484], [7.12579, 43.58484]]
    - [[7.12640, 43.58326], [7.12668, 43.58326], [7.12668, 43.58484], [7.12640, 43.58484]]
    - [[7.12702, 43.58326], [7.12730, 43.58326], [7.12730, 43.58484], [7.12702, 43.58484]]
    - [[7.12764, 43.58326], [7.12792, 43.58326], [7.12792, 43.58484], [7.12764, 43.58484]]
    - [[7.12826, 43.58326], [7.12853, 43.58326], [7.12853, 43.58484], [7.12826, 43.58484]]
    - [[7.12888, 43.58326], [7.12915, 43.58326], [7.12915, 43.58484], [7.12888, 43.58484]]
    # middle row
    - [[7.12455, 43.58538], [7.12482, 43.58538], [7.12482, 43.58682], [7.12455, 43.58682]]
    - [[7.12517, 43.58538], [7.12544, 43.58538], [7.12544, 43.58682], [7.12517, 43.58682]]
    - [[7.12579, 43.58538], [7.12606, 43.58538], [7.12606, 43.58682], [7.12579, 43.58682]]
    - [[7.12640, 43.58538], [7.12668, 43.58538], [7.12668, 43.58682], [7.12640, 43.58682]]
    - [[7.12702, 43.58538], [7.12730, 43.58538], [7.12730, 43.58682], [7.12702, 43.58682]]
    - [[7.12764, 43.58538], [7.12792, 43.58538], [7.12792, 43.58682], [7.12764, 43.58682]]
    - [[7.12826, 43.58538], [7.12853, 43.58538], [7.12853, 43.58682], [7.12826, 43.58682]]
    - [[7.12888, 43.58538], [7.12915, 43.58538], [7.12915, 43.58682], [7.12888, 43.58682]]

cell_size_m: 10.0

# Launch box in the free north-east water, just inside the entrance.
deploy:
  polygon:
    - [7.12888, 43.58808]
    - [7.12950, 43.58808]
    - [7.12950, 43.58849]
    - [7.12888, 43.58849]

# Paper fleet: scouts 2 cells/step with a 4-cell vision radius, cleaners 1 cell/step with
# 1 cell. A camera is fused over the cells it sees whole from near its node
# (planner.site_grid.fused_radius_cells), so these discs take 51 m and 21 m cameras. Slower boats than in open water: the port has a 3-knot limit. Ports
# follow ArduPilot SITL's +10 per instance; system ids are unique.
fleet:
  - {id: scout-1, team: scout, mavlink: "udpin:127.0.0.1:14550", sysid: 1,
     speed_mps: 1.2, camera_radius_m: 51.0}
  - {id: scout-2, team: scout, mavlink: "udpin:127.0.0.1:14560", sysid: 2,
     speed_mps: 1.2, camera_radius_m: 51.0}
  - {id: cleaner-1, team: cleaner, mavlink: "udpin:127.0.0.1:14570", sysid: 3,
     speed_mps: 0.6, camera_radius_m: 21.0}
  - {id: cleaner-2, team: cleaner, mavlink: "udpin:127.0.0.1:14580", sysid: 4,
     speed_mps: 0.6, camera_radius_m: 21.0}

# 150 steps (the paper's episode); 30 s steps: a scout's 2-cell diagonal is 28.3 m
# (0.94 m/s), a cleaner's 14.1 m (0.47 m/s), both within the 3-knot limit.
mission:
  steps: 150
  step_seconds: 30.0
  step_timeout_s: 60.0
  return_home: true

zenoh:
  mode: peer
  # the planner listens here; boats and viewers connect to it (or list a field router
  # under connect, which the planner connects to)
  listen: ["tcp/127.0.0.1:7447"]
  key_prefix: trashfleet/antibes-port-vauban

# Each team's policy: the shipped fleet trained across harbours (dddql:generalist), a
# registered name (greedy: the paper's baseline), or a checkpoint path relative to this file.
policy:
  scout: dddql:generalist
  cleaner: dddql:generalist
