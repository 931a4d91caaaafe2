# The default avalanche in a mountain wind: 8 m/s from 250° with 2 m/s gusts, and a GNSS
# three times noisier than the default (0.3 m horizontal, 0.5 m vertical, 1-sigma).
home: {lat_deg: 47.4210, lon_deg: 10.9850, alt_m: 2600.0}
area:
  corners_ne_m: [[20, -150], [20, 150], [170, 150], [170, -150]]
transmitters:
  count: 4
  depth_m: [0.5, 2.0]
wind: {speed_m_s: 8.0, from_deg: 250.0, gust_m_s: 2.0}
gps: {horizontal_m: 0.3, vertical_m: 0.5, tau_s: 60}
