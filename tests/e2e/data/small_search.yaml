# The rescue team's view of tests/e2e/data/small_world.yaml.
area:
  corners_ne_m: [[10, -70], [10, 70], [100, 70], [100, -70]]
victims:
  expected: 2
