# The tiny avalanche on a 30° slope, the steepest a search config takes without complaint
# short of its 45° limit. An approach flown up it used to sink to 0.74 m above the snow.
home: {lat_deg: 47.4210, lon_deg: 10.9850, alt_m: 2600.0}
area:
  corners_ne_m: [[10, -30], [10, 30], [50, 30], [50, -30]]
  corner_alt_m: [2605.77, 2605.77, 2628.87, 2628.87]
transmitters:
  count: 1
  depth_m: [0.5, 2.0]
