# The default avalanche in the ideal world: no wind, the estimate is the truth. The SITL's own
# acceptance tests measure its control laws here, as ArduPilot's autotests do in still air.
realism: ideal
home: {lat_deg: 47.4210, lon_deg: 10.9850, alt_m: 2600.0}
area:
  corners_ne_m: [[20.0, -150.0], [20.0, 150.0], [170.0, 150.0], [170.0, -150.0]]
transmitters:
  count: 4
  depth_m: [0.5, 2.0]
