"""The vehicle's telemetry as MAVLink messages, built from the simulated state.

One function per message, each reading the vehicle at the current tick. Values are what
ArduCopter reports: the navigation estimate (not the truth), times from the simulation clock,
integers in MAVLink's units (1e-7 degrees, millimetres, centimetres per second, centidegrees).
"""

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from avalanche import Geodetic, geodetic_from_ned
from sitl.autopilot.control import euler_from_quat
from sitl.autopilot.modes import AUTOPILOT_MODES, Mode
from sitl.vehicle import Vehicle

FIRMWARE_VERSION = (4, 5, 7)
"""The ArduCopter release whose MAVLink behaviour this SITL follows."""
SATELLITES = 16
UINT16_MAX = 65535

# SYS_STATUS sensor bits: gyro, accel, mag, baro, GPS, motor outputs, AHRS, battery.
SENSORS = 0x1 | 0x2 | 0x4 | 0x8 | 0x20 | 0x8000 | 0x200000 | 0x2000000
GPS_SENSOR = 0x20
AHRS_SENSOR = 0x200000
GEOFENCE_SENSOR = 0x100000
PREARM_CHECK = mavlink.MAV_SYS_STATUS_PREARM_CHECK

CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
)

EKF_USING_GPS = 831
EKF_NO_GPS = 167


class Telemetry:
    """Builds the autopilot component's messages for one vehicle."""

    def __init__(self, vehicle: Vehicle, home: Geodetic, boot_unix_us: int) -> None:
        self.vehicle = vehicle
        self.home = home
        self.boot_unix_us = boot_unix_us
        # The receiver's accuracy estimate (1-σ), as a GNSS module reports it.
        nav = vehicle.noise.nav
        self.h_acc_m = max(nav.gps_horizontal_m, 0.01)
        self.v_acc_m = max(nav.gps_vertical_m, 0.01)

    @property
    def time_boot_ms(self) -> int:
        return self.vehicle.clock.time_ms

    def _geodetic(self) -> Geodetic:
        n, e, d = self.vehicle.estimate.pos_ned_m
        return geodetic_from_ned(self.home, n, e, d)

    def heartbeat(self) -> mavlink.MAVLink_message:
        ap = self.vehicle.autopilot
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if ap.mode in AUTOPILOT_MODES:
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if ap.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if ap.gcs_failsafe or ap.battery_failsafe or ap.fence_breached:
            status = mavlink.MAV_STATE_CRITICAL
        elif ap.armed:
            status = mavlink.MAV_STATE_ACTIVE
        elif self.vehicle.estimate.position_ok:
            status = mavlink.MAV_STATE_STANDBY
        else:
            status = mavlink.MAV_STATE_BOOT
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR,
            mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
            base,
            int(ap.mode),
            status,
            3,
        )

    def sys_status(self) -> mavlink.MAVLink_message:
        v = self.vehicle
        bat = v.battery
        cap = v.params["BATT_CAPACITY"]
        health = SENSORS
        if not v.estimate.position_ok:
            health &= ~(GPS_SENSOR | AHRS_SENSOR)
        present = SENSORS | PREARM_CHECK | (GEOFENCE_SENSOR if v.params["FENCE_ENABLE"] else 0)
        # As ArduPilot: the fence bit is healthy unless breached, present or not (a clear
        # bit without a fence makes MAVProxy announce "fence breach" on connecting).
        if not v.autopilot.fence_breached:
            health |= GEOFENCE_SENSOR
        # The pre-arm bit, present always, enabled with the checks, healthy when they pass or
        # the vehicle is armed (GCS_Common.cpp): what MAVSDK's is_armable and QGroundControl's
        # "Ready To Fly" read.
        enabled = present
        if not v.params["ARMING_CHECK"]:
            enabled &= ~PREARM_CHECK
        elif v.autopilot.prearm_ok:
            health |= PREARM_CHECK
        return mavlink.MAVLink_sys_status_message(
            present,
            enabled,
            health,
            150,
            int(bat.voltage_v * 1000),
            int(bat.current_a * 100),
            round(bat.remaining_fraction(cap) * 100),
            0,
            0,
            0,
            0,
            0,
            0,
        )

    def battery_status(self) -> mavlink.MAVLink_message:
        v = self.vehicle
        bat = v.battery
        cap = v.params["BATT_CAPACITY"]
        voltages = [int(bat.voltage_v * 1000)] + [UINT16_MAX] * 9
        remaining = bat.remaining_fraction(cap)
        time_left = int(remaining * cap / max(bat.current_a, 0.1) * 3.6)
        return mavlink.MAVLink_battery_status_message(
            0,
            mavlink.MAV_BATTERY_FUNCTION_ALL,
            mavlink.MAV_BATTERY_TYPE_LIPO,
            32767,
            voltages,
            int(bat.current_a * 100),
            int(bat.consumed_mah),
            -1,
            round(remaining * 100),
            time_left,
            mavlink.MAV_BATTERY_CHARGE_STATE_OK,
        )

    def gps_raw_int(self) -> mavlink.MAVLink_message:
        v = self.vehicle
        ok = v.estimate.position_ok
        fix = v.estimator.gnss_fix_ned_m() or v.estimate.pos_ned_m
        g = geodetic_from_ned(self.home, *fix)
        vn, ve, _ = v.estimate.vel_ned_m_s
        cog = math.degrees(math.atan2(ve, vn)) % 360.0
        return mavlink.MAVLink_gps_raw_int_message(
            v.clock.time_us,
            3 if ok else 1,
            round(g.lat_deg * 1e7) if ok else 0,
            round(g.lon_deg * 1e7) if ok else 0,
            round(g.alt_m * 1000) if ok else 0,
            70 if ok else UINT16_MAX,
            110 if ok else UINT16_MAX,
            int(math.hypot(vn, ve) * 100),
            int(cog * 100),
            SATELLITES if ok else 0,
            round(g.alt_m * 1000) if ok else 0,
            int(self.h_acc_m * 1000) if ok else 0,
            int(self.v_acc_m * 1000) if ok else 0,
            30 if ok else 0,
            0,
            0,
        )

    def global_position_int(self) -> mavlink.MAVLink_message:
        v = self.vehicle
        g = self._geodetic()
        vn, ve, vd = v.estimate.vel_ned_m_s
        rel = v.autopilot.home_ned_m[2] - v.estimate.pos_ned_m[2]
        return mavlink.MAVLink_global_position_int_message(
            self.time_boot_ms,
            round(g.lat_deg * 1e7),
            round(g.lon_deg * 1e7),
            round(g.alt_m * 1000),
            round(rel * 1000),
            int(vn * 100),
            int(ve * 100),
            int(vd * 100),
            int(math.degrees(v.estimate.yaw_rad) % 360.0 * 100),
        )

    def local_position_ned(self) -> mavlink.MAVLink_message:
        est = self.vehicle.estimate
        return mavlink.MAVLink_local_position_ned_message(
            self.time_boot_ms, *est.pos_ned_m, *est.vel_ned_m_s
        )

    def attitude(self) -> mavlink.MAVLink_message:
        s = self.vehicle.state
        roll, pitch, yaw = euler_from_quat(self.vehicle.estimator.attitude(s))
        return mavlink.MAVLink_attitude_message(
            self.time_boot_ms, roll, pitch, yaw, s.rate_p_rad_s, s.rate_q_rad_s, s.rate_r_rad_s
        )

    def vfr_hud(self) -> mavlink.MAVLink_message:
        v = self.vehicle
        vn, ve, vd = v.estimate.vel_ned_m_s
        wn, we, _ = v.wind_ned_m_s
        thr = v.autopilot.att_target.thrust_n / (4.0 * v.airframe.thrust_max_n)
        return mavlink.MAVLink_vfr_hud_message(
            math.hypot(vn - wn, ve - we),
            math.hypot(vn, ve),
            int(math.degrees(v.estimate.yaw_rad) % 360.0),
            int(min(max(thr, 0.0), 1.0) * 100) if v.autopilot.armed else 0,
            self._geodetic().alt_m,
            -vd,
        )

    def distance_sensor(self) -> mavlink.MAVLink_message | None:
        """The downward rangefinder (None: none fitted). Out of range or no return: one
        centimetre beyond its maximum, signal quality 1 (invalid)."""
        v = self.vehicle
        p = v.params
        if not p["RNGFND1_TYPE"]:
            return None
        lo, hi = int(p["RNGFND1_MIN_CM"]), int(p["RNGFND1_MAX_CM"])
        reading = v.rangefinder_m()
        cm = round(reading * 100.0) if reading is not None else hi + 1
        valid = lo <= cm <= hi
        return mavlink.MAVLink_distance_sensor_message(
            self.time_boot_ms,
            lo,
            hi,
            cm if valid else hi + 1,
            mavlink.MAV_DISTANCE_SENSOR_LASER,
            0,
            mavlink.MAV_SENSOR_ROTATION_PITCH_270,
            0,
            signal_quality=100 if valid else 1,
        )

    def extended_sys_state(self) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_extended_sys_state_message(
            mavlink.MAV_VTOL_STATE_UNDEFINED, int(self.vehicle.autopilot.landed_state)
        )

    def home_position(self) -> mavlink.MAVLink_message:
        hn, he, hd = self.vehicle.autopilot.home_ned_m
        g = geodetic_from_ned(self.home, hn, he, hd)
        return mavlink.MAVLink_home_position_message(
            round(g.lat_deg * 1e7),
            round(g.lon_deg * 1e7),
            round(g.alt_m * 1000),
            hn,
            he,
            hd,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            self.vehicle.clock.time_us,
        )

    def position_target_local_ned(self) -> mavlink.MAVLink_message:
        """The target GUIDED is flying to, with the type_mask and yaw actually in use.

        Offset and body-frame targets are converted to local NED when they arrive, so the
        coordinates are local NED and so is the frame reported (as ArduCopter's): echoing
        BODY_OFFSET_NED with absolute coordinates would misplace the target.
        """
        ap = self.vehicle.autopilot
        ref, mask = ap.target_in_use
        yaw = ap.yaw_target_rad
        if ap.yaw_rate_target_rad_s:
            mask |= 0x400
        else:
            mask |= 0x800
        return mavlink.MAVLink_position_target_local_ned_message(
            self.time_boot_ms,
            mavlink.MAV_FRAME_LOCAL_NED,
            mask,
            *ref.pos_ned_m,
            *ref.vel_ned_m_s,
            *ref.acc_ned_m_s2,
            yaw,
            ap.yaw_rate_target_rad_s,
        )

    def ekf_status_report(self) -> mavlink.MAVLink_message:
        # As ArduCopter 4.6.3 (docs/arducopter-4.6.3-probe.md): 831 once the EKF uses GPS
        # (attitude, velocities, horizontal position relative and absolute, vertical absolute,
        # predicted horizontal); 167 before (attitude, velocities, vertical, CONST_POS_MODE).
        flags = EKF_USING_GPS if self.vehicle.estimate.position_ok else EKF_NO_GPS
        return mavlink.MAVLink_ekf_status_report_message(flags, 0.02, 0.02, 0.02, 0.01, 0.0)

    def system_time(self) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_system_time_message(
            self.boot_unix_us + self.vehicle.clock.time_us, self.time_boot_ms
        )

    def autopilot_version(self) -> mavlink.MAVLink_message:
        major, minor, patch = FIRMWARE_VERSION
        version = (
            (major << 24) | (minor << 16) | (patch << 8) | mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL
        )
        return mavlink.MAVLink_autopilot_version_message(
            CAPABILITIES,
            version,
            0,
            0,
            0,
            list(b"avalsitl"),
            [0] * 8,
            [0] * 8,
            0x1209,
            0x5741,
            int(self.vehicle.params["SYSID_THISMAV"]),
        )

    def mode_name(self) -> str:
        return Mode(self.vehicle.autopilot.mode).name
