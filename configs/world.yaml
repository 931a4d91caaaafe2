# The avalanche as only the simulator knows it (ground truth). The companion never reads this.
# Units: SI (metres, seconds, degrees for angles on the Earth); local frame NED from home.
# One realistic avalanche: a 300 m x 150 m debris field, flat, four buried victims.

realism: realistic         # ideal | realistic | harsh: the values the wind, gps and estimator
                           # sections take where they leave a key out (table below; an explicit
                           # key always wins). ideal: truth everywhere (the paper's setting).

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
  # The receiver's imperfections (keys left out: the profile's; the companion knows none):
  # moment_spread: 0.1     # 1-sigma spread of the transmitters' moment (so of kappa and the range)
  # antenna_noise: 0.03    # 1-sigma noise of each antenna, relative to the field: the direction's noise, rad
  # gain_error: 0.02       # 1-sigma gain error of each antenna, fixed per receiver
  # misalignment_deg: 1.0  # 1-sigma misalignment of the antennas with the body, per axis, degrees
  # current_noise_a: 40.0  # the noise floor doubles at this motor current, amperes (.inf: none)

# Profile values (realistic / harsh; ideal is all zero, and its receiver the seed's: 5 % noise
# and the floor only):
#   arva.moment_spread 0.1 / 0.2: EN 300 718 leaves the field strength to the maker; range tests
#     of one model find the range 5-10 % apart between units, between models far more.
#   arva.antenna_noise 0.03 / 0.06: the direction indicator of a digital transceiver jitters a
#     few degrees close to a transmitter. arva.gain_error 0.02 / 0.05: ferrite-rod antennas'
#     factory trim. arva.misalignment_deg 1 / 3: the receiver's mounting on the airframe.
#   arva.current_noise_a 40 / 15: ESC switching harmonics near 457 kHz; at a 17 A hover the floor
#     rises 40 % (realistic), doubles at 15 A (harsh: an unshielded installation).
#   wind.speed_m_s 3 / 10, from_deg 270 / 250, gust_m_s 1 / 3, gust_tau_s 2 / 2
#     realistic: a valley breeze; harsh: a storm front's gusty flow in a couloir (Beaufort 5).
#   gps.horizontal_m 0.8 / 2.5, vertical_m 1.5 / 4.0, tau_s 120 / 60, latency_s 0.2 / 0.3
#     u-blox M8/M9 class single-band receivers with SBAS: CEP 1.5-2.5 m open sky (data sheets),
#     h_acc 0.5-2 m as ArduPilot logs show them; terrain masking in a couloir roughly doubles it.
#     0.2 s: ArduPilot's default fix delay for u-blox (GPS_DELAY_MS unset: 220 ms).
#   estimator.attitude_deg 0.3 / 1.0 (tau 30 / 20 s): EKF3 tilt error from accelerometer bias
#     (0.05 m/s^2 ~ 0.3 deg) and vibration.
#   estimator.heading_deg 2 / 8 (tau 600 / 300 s): compass error after a calibration, 1-3 deg;
#     8 deg near ferrous rock or with motor-current interference (ArduPilot's COMPASS_MOT docs).
#   estimator.velocity_m_s 0.05 / 0.15 (tau 5 / 3 s): GNSS Doppler speed accuracy, 0.05 m/s.
#   estimator.baro_m 0.25 / 0.8 (tau 300 / 120 s): the barometric height EKF3 flies on
#     (EK3_SRC1_POSZ 1): MS5611-class drift over a flight; gusts' static-pressure errors.

wind:                      # mean wind and gusts (keys left out: the profile's)
  # speed_m_s: 3.0         # mean wind speed, m/s
  # from_deg: 270.0        # direction the wind blows from, degrees clockwise from north
  # gust_m_s: 1.0          # 1-sigma gust speed, m/s
  # gust_tau_s: 2.0        # gust correlation time, seconds

gps:                       # GNSS position error: Gauss-Markov wander per axis (keys left out: the profile's)
  # horizontal_m: 0.8      # 1-sigma north/east wander, metres (GPS_RAW_INT h_acc says it)
  # vertical_m: 1.5        # 1-sigma down wander, metres (v_acc)
  # tau_s: 120.0           # wander correlation time, seconds
  # latency_s: 0.2         # age of the fix GPS_RAW_INT reports, seconds

estimator:                 # the EKF's other errors: Gauss-Markov, 1-sigma per axis (keys left out: the profile's)
  # attitude_deg: 0.3      # roll and pitch error, degrees
  # attitude_tau_s: 30.0
  # heading_deg: 2.0       # compass heading bias, degrees
  # heading_tau_s: 600.0
  # velocity_m_s: 0.05     # velocity error, m/s
  # velocity_tau_s: 5.0
  # baro_m: 0.25           # drift of the barometric height, metres
  # baro_tau_s: 300.0
