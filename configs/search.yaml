# The search as the rescue team knows it: the area, the receiver, the pattern, the vehicle's
# limits. Read by the companion (python -m companion fly/sim --search FILE). Units: SI, written
# in every key; local frame NED from the vehicle's home (north, east metres; down positive).
# One realistic avalanche: a 300 m x 150 m debris field, flat, four buried victims; the same
# area as the simulator's default world (configs/world.yaml).

area:                        # the debris field: a parallelogram, corners in order around it
  # [north, east] metres from home. Home is 20 m south of the south edge: the drone launches
  # from the edge of the debris. (Alternatively corners_latlon_deg: [[lat, lon] x 4], WGS84.)
  corners_ne_m: [[20.0, -150.0], [20.0, 150.0], [170.0, 150.0], [170.0, -150.0]]
  # corner_alt_m: [a, b, c, d]   # corner altitudes AMSL, metres; the terrain is the plane
  #                              # through them. Omitted: flat at the home altitude.

sensor:                      # the avalanche transceiver (ARVA) receiver
  range_m: 50.0              # a transmitter is heard within this distance, metres (seed eq. 2)
  # overlap_m: 20.0          # overlap of neighbouring strips, metres: line spacing = 2·range − overlap.
  #                          # Omitted: the spacing that guarantees a burial of victims.max_depth_m,
  #                          # in any orientation, is heard inside approach_range_m (42 m here).
  track_range_m: 50.0        # from here the flux direction is tracked, pattern continues, metres
  approach_range_m: 35.0     # from here the pattern is left to follow the flux, metres
  found_range_m: 2.5         # a victim counts as found this close, metres

pattern:                     # the S-shaped boustrophedon (seed §IV)
  step_m: 5.0                # waypoint spacing along the path, metres (seed stepSize; TOPPRA grid)
  altitude_m: 10.0           # flight height above the terrain plane, metres
  turn_radius_m: 10.0        # radius of the arcs that round the pattern's corners, metres
  fence_margin_m: 15.0       # geofence = the area grown by this (joined with home), metres

limits:                      # the vehicle's kinematic limits (ArduPilot: horizontal norm, vertical apart)
  speed_m_s: 5.0             # horizontal speed, m/s (WPNAV_SPEED)
  climb_m_s: 2.5             # up speed, m/s (WPNAV_SPEED_UP)
  descent_m_s: 1.5           # down speed, m/s (WPNAV_SPEED_DN)
  accel_m_s2: 2.0            # horizontal acceleration, m/s² (WPNAV_ACCEL)
  vertical_accel_m_s2: 1.0   # vertical acceleration, m/s² (WPNAV_ACCEL_Z)
  jerk_m_s3: 4.0             # horizontal jerk, m/s³ (PSC_JERK_XY)
  vertical_jerk_m_s3: 2.0    # vertical jerk, m/s³ (PSC_JERK_Z)

approach:                    # closing in on a heard victim (seed §VII, eq. 8-10)
  offset_to_plane_m: 1.5     # never closer to the terrain plane than this, metres (eq. 10)
  speed_gain_per_s: 0.2      # approach speed = gain · distance, 1/s (eq. 8: distance / 5) ...
  min_speed_m_s: 0.5         # ... but at least this, m/s
  max_speed_m_s: 2.0         # ... and at most this, m/s
  signal_hold_s: 4.0         # a lost signal is bridged with the last reliable reading this long, s
  #                          # (more than two pulses of the slowest transmitter, 2 x 1.3 s)
  fine_search_half_width_m: 3.0  # the final bracketing search: half its width, metres
  fine_search_speed_m_s: 1.0     # the final bracketing search: speed, m/s

victims:
  expected: 4                # the search ends once this many are found (0: cover the whole area)
  max_depth_m: 2.5           # the deepest burial planned for, metres below the snow surface

control:
  rate_hz: 25.0              # setpoint rate, Hz (one Ruckig step per setpoint), 2..100

takeoff:
  altitude_m: 10.0           # take-off height above home, metres

navigation:                  # how well the vehicle knows where it is (the victims' estimates carry it)
  height_sigma_m: 0.3        # 1-sigma error of its height estimate over a flight, metres: EKF3 flies
  #                          # on the barometer (EK3_SRC1_POSZ 1), which drifts 0.2-0.5 m in 10 minutes.
  #                          # The horizontal 1-sigma is the GNSS's own, GPS_RAW_INT h_acc.
  #                          # The approach keeps 3 of these + 0.5 m above the snow where that is
  #                          # more than approach.offset_to_plane_m (a poor baro: fly higher).
