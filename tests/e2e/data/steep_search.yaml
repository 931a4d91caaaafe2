# The rescue team's view of tests/e2e/data/steep_world.yaml: the tiny area on a 30° slope
# rising north from just beyond home (tan 30° = 0.5774: 23.1 m of rise over its 40 m).
area:
  corners_ne_m: [[10, -30], [10, 30], [50, 30], [50, -30]]
  corner_alt_m: [2605.77, 2605.77, 2628.87, 2628.87]
victims:
  expected: 1
