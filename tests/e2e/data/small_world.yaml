# A small avalanche for end-to-end tests: 140 m x 90 m, two victims, default noise.
home: {lat_deg: 47.4210, lon_deg: 10.9850, alt_m: 2600.0}
area:
  corners_ne_m: [[10, -70], [10, 70], [100, 70], [100, -70]]
transmitters:
  count: 2
  depth_m: [0.5, 2.0]
