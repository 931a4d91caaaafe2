# The avalanche as only the simulator knows it (ground truth). The companion never reads this.
# Units: SI (metres, seconds, degrees for angles on the Earth); local frame NED from home.
# One realistic avalanche: a 300 m x 150 m debris field, flat, four buried victims.

home:                      # launch point, origin of the local NED frame; the vehicle starts on the ground here
  lat_deg: 47.4210         # latitude, degrees WGS84 (north positive)
  lon_deg: 10.9850         # longitude, degrees WGS84 (east positive)
  alt_m: 2600.0            # altitude AMSL, metres; must lie on the terrain plane (within 1 m)

area:                      # the debris field: a parallelogram, corners in order around it
  # [north, east] metres from home. Home is 20 m south of the south edge: the drone launches
  # from the edge of the debris. (Alternatively corners_latlon_deg: [[lat, lon] x 4].)
  corners_ne_m: [[20.0, -150.0], [20.0, 150.0], [170.0, 150.0], [170.0, -150.0]]
  # corner altitudes AMSL, metres, one per corner; the terrain is the plane through them
  # (coplanar within 1 m, slope <= 45 deg). Flat here; omit for "all at home alt_m".
  corner_alt_m: [2600.0, 2600.0, 2600.0, 2600.0]

transmitters:              # the buried avalanche transceivers (victims)
  count: 4                 # how many, placed uniformly at random inside the area from the run's seed
  depth_m: [0.5, 2.0]      # [min, max] burial depth below the terrain surface, metres (uniform)
  # explicit:              # optional: list them instead of count (channel = list index + 1)
  #   - {ne_m: [60.0, -40.0], depth_m: 1.0, moment_ned: [1, 0, 0]}   # moment: direction, normalised
  #   - {ne_m: [120.0, 80.0], depth_m: 1.5, moment_ned: [0, 1, 1], period_s: 1.0}  # period 0.5..1.3 s

arva:                      # the receiver on the drone (seed eq. 2, 6, 7)
  range_m: 50.0            # no signal beyond this estimated distance, metres
  fine_range_m: 5.0        # below: fine phase (all three antennas); above: coarse (two horizontal), metres
  kappa_eq: 1.542          # distance constant kappa_eq (dimensionless, |m| = 1 A m^2)
  noise_floor_range_m: 80.0  # noise floor = field strength of a transmitter at this range, metres (.inf: none)
  relative_noise: 0.05     # 1-sigma relative noise of each reading's field strength (dimensionless)
  no_signal_period_s: 1.0  # a "no signal" reading at most this often, seconds

wind:                      # mean wind and gusts
  speed_m_s: 0.0           # mean wind speed, m/s
  from_deg: 0.0            # direction the wind blows from, degrees clockwise from north
  gust_m_s: 0.0            # 1-sigma gust speed, m/s
  gust_tau_s: 2.0          # gust correlation time, seconds

gps:                       # GPS position error: Gauss-Markov bias per axis
  horizontal_m: 0.1        # 1-sigma north/east bias, metres
  vertical_m: 0.15         # 1-sigma down bias, metres
  tau_s: 60.0              # bias correlation time, seconds
