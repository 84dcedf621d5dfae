# Plymouth Sound (Plymouth, England): an open, convex harbour basin. The default site.
#
# Where: the middle of the Sound, between Drake's Island (to the north-west) and the
# Breakwater (to the south), ~1.7 km south of Plymouth Hoe / Smeaton's Tower
# (50.364 N, 4.142 W). The Sound is ~3 km across here, so the polygon below keeps 400 m or
# more from Drake's Island and ~1 km from every other shore.
# UNCERTAINTY: drawn from memory of the chart, without map access. Shore distances are
# believed good to a few hundred metres, which this polygon's margins absorb; depths, buoys
# and shoals are NOT modelled. Check against an Admiralty chart or an orthophoto and get
# the harbour authority's (King's Harbour Master Plymouth) permission before sailing.
#
# Grid: 10 m cells, ~620 m north-south x ~460 m east-west (the paper's 62 x 46 map size),
# UTM zone 30N.
name: plymouth-sound
description: Open basin in the middle of Plymouth Sound (convex, no obstacles)

area:
  # Outer ring as [lon, lat] pairs (WGS84 degrees, longitude first, GeoJSON order).
  # A convex octagon with the corners cut.
  polygon:
    - [-4.14600, 50.35179]
    - [-4.14150, 50.35179]
    - [-4.14076, 50.35100]
    - [-4.14076, 50.34700]
    - [-4.14200, 50.34621]
    - [-4.14650, 50.34621]
    - [-4.14724, 50.34720]
    - [-4.14724, 50.35080]
  holes: []

cell_size_m: 10.0

# Launch box in the north-east corner, the side facing Mount Batten's slipways.
deploy:
  polygon:
    - [-4.14200, 50.35100]
    - [-4.14130, 50.35100]
    - [-4.14130, 50.35150]
    - [-4.14200, 50.35150]

# Two fast scouts (paper: 2 cells/step, vision radius 4 cells) and two slow cleaners
# (1 cell/step, radius 1 cell). A camera is fused over the cells it sees whole from near its
# node (planner.site_grid.fused_radius_cells), so the paper's 4-cell disc takes a 51 m camera
# and its 1-cell disc a 21 m one. Ports follow ArduPilot SITL's +10 per instance; system
# ids are unique.
fleet:
  - {id: scout-1, team: scout, mavlink: "udpin:127.0.0.1:14550", sysid: 1,
     speed_mps: 1.5, camera_radius_m: 51.0}
  - {id: scout-2, team: scout, mavlink: "udpin:127.0.0.1:14560", sysid: 2,
     speed_mps: 1.5, camera_radius_m: 51.0}
  - {id: cleaner-1, team: cleaner, mavlink: "udpin:127.0.0.1:14570", sysid: 3,
     speed_mps: 0.8, camera_radius_m: 21.0}
  - {id: cleaner-2, team: cleaner, mavlink: "udpin:127.0.0.1:14580", sysid: 4,
     speed_mps: 0.8, camera_radius_m: 21.0}

# 150 steps (the paper's episode); 30 s lets a scout cover a 2-cell diagonal (28 m) at 1.5 m/s.
mission:
  steps: 150
  step_seconds: 30.0
  step_timeout_s: 60.0
  return_home: true

# Peer on loopback; no multicast scouting (the endpoint is explicit).
zenoh:
  mode: peer
  # the planner listens here; boats and viewers connect to it (or list a field router
  # under connect, which the planner connects to)
  listen: ["tcp/127.0.0.1:7447"]
  key_prefix: trashfleet/plymouth-sound

# Each team's policy: the shipped fleet trained across harbours (dddql:generalist), a
# registered name (greedy: the paper's baseline), or a checkpoint path relative to this file.
policy:
  scout: dddql:generalist
  cleaner: dddql:generalist
