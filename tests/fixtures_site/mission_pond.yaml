# A 200 m x 200 m square of open water in Plymouth Sound for fast simulated-mission tests.
name: test-pond
area:
  polygon:
    - [-4.15000, 50.34500]
    - [-4.14720, 50.34500]
    - [-4.14720, 50.34680]
    - [-4.15000, 50.34680]
cell_size_m: 10.0
deploy:
  polygon:
    - [-4.14995, 50.34505]
    - [-4.14930, 50.34505]
    - [-4.14930, 50.34545]
    - [-4.14995, 50.34545]
fleet:
  - {id: scout-1, team: scout, mavlink: "udpin:127.0.0.1:14650", sysid: 1, speed_mps: 1.5, camera_radius_m: 40.0}
  - {id: scout-2, team: scout, mavlink: "udpin:127.0.0.1:14660", sysid: 2, speed_mps: 1.5, camera_radius_m: 40.0}
  - {id: cleaner-1, team: cleaner, mavlink: "udpin:127.0.0.1:14670", sysid: 3, speed_mps: 0.8, camera_radius_m: 10.0}
  - {id: cleaner-2, team: cleaner, mavlink: "udpin:127.0.0.1:14680", sysid: 4, speed_mps: 0.8, camera_radius_m: 10.0}
mission:
  steps: 40
  step_seconds: 30.0
  step_timeout_s: 60.0
zenoh:
  mode: peer
  connect: ["tcp/127.0.0.1:7457"]
policy:
  scout: greedy
  cleaner: greedy
