# The default avalanche on a slope: 50 m of climb over its 150 m (18°), four victims.
home: {lat_deg: 47.4210, lon_deg: 10.9850, alt_m: 2593.33}
area:
  corners_ne_m: [[20, -150], [20, 150], [170, 150], [170, -150]]
  corner_alt_m: [2600, 2600, 2650, 2650]
transmitters:
  count: 4
  depth_m: [0.5, 2.0]
