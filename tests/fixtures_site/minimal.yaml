# A small valid site for tests (a rectangle in open water in Plymouth Sound, one hole).
# The vehicles are listed cleaners first on purpose: the loader must order scouts first.
name: test-basin
area:
  polygon:
    - [-4.14600, 50.34800]
    - [-4.14300, 50.34800]
    - [-4.14300, 50.34940]
    - [-4.14600, 50.34940]
  holes:
    - [[-4.14480, 50.34850], [-4.14440, 50.34850], [-4.14440, 50.34880], [-4.14480, 50.34880]]
cell_size_m: 10.0
deploy:
  polygon:
    - [-4.14590, 50.34805]
    - [-4.14540, 50.34805]
    - [-4.14540, 50.34840]
    - [-4.14590, 50.34840]
fleet:
  - id: cleaner-a
    team: cleaner
    mavlink: "udpin:127.0.0.1:14570"
    sysid: 3
    speed_mps: 0.8
    camera_radius_m: 10.0
  - id: scout-a
    team: scout
    mavlink: "udpin:127.0.0.1:14550"
    sysid: 1
    speed_mps: 1.5
    camera_radius_m: 40.0
  - id: scout-b
    team: scout
    mavlink: "udpin:127.0.0.1:14560"
    sysid: 2
    speed_mps: 1.5
    camera_radius_m: 35.0
    cells_per_step: 3
  - id: cleaner-b
    team: cleaner
    mavlink: "tcp:127.0.0.1:5760"
    sysid: 4
    speed_mps: 0.8
    camera_radius_m: 10.0
mission:
  steps: 50
  step_seconds: 30.0
zenoh:
  mode: peer
  connect: ["tcp/127.0.0.1:7447"]
policy:
  scout: greedy
  cleaner: checkpoints/cleaner.pt
