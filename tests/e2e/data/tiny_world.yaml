# The smallest avalanche worth a whole mission, for end-to-end tests whose point is not the
# search itself (campaigns, signing, auditing, pacing): 60 m x 40 m, one victim.
home: {lat_deg: 47.4210, lon_deg: 10.9850, alt_m: 2600.0}
area:
  corners_ne_m: [[10, -30], [10, 30], [50, 30], [50, -30]]
transmitters:
  count: 1
  depth_m: [0.5, 2.0]
