# The rescue team's view of tests/e2e/data/slope_world.yaml.
area:
  corners_ne_m: [[20, -150], [20, 150], [170, 150], [170, -150]]
  corner_alt_m: [2600, 2600, 2650, 2650]
