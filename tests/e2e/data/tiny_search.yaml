# The rescue team's view of tests/e2e/data/tiny_world.yaml.
area:
  corners_ne_m: [[10, -30], [10, 30], [50, 30], [50, -30]]
victims:
  expected: 1
