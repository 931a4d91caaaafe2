"""The autopilot: arming, flight modes, GUIDED targets, failsafes and the control cascade.

It behaves as ArduCopter does where a companion computer or a ground station can tell: the
mode numbers and their meaning, the pre-arm checks and their messages, GUIDED's dispatch of
setpoints and its GUID_TIMEOUT brake, take-off, LAND ending disarmed, RTL's climb-return-land,
the GCS, battery and fence failsafes. It knows nothing of MAVLink encoding (the adapter in
``sitl.mavlink_io`` turns messages into these calls) and reads no clock: every call carries
the simulation time.
"""

import logging
import math
from collections.abc import Callable
from enum import Enum
from typing import NamedTuple

from sitl.airframe import GRAVITY_M_S2, Airframe
from sitl.autopilot import control as ctl
from sitl.autopilot import scurve
from sitl.autopilot.auto import AutoMission, MissionItem, Stage
from sitl.autopilot.control import AttitudeTarget, PositionState, RateState, Reference
from sitl.autopilot.fence import FenceLimits, breach
from sitl.autopilot.guided import STREAMED, GuidedTarget, TargetKind
from sitl.autopilot.modes import (
    ACCEPTED,
    ARMABLE,
    FLYABLE,
    NEEDS_POSITION,
    CommandResult,
    LandedState,
    Mode,
    Outcome,
    Severity,
)
from sitl.autopilot.params import ParamStore
from sitl.battery import INTERNAL_RESISTANCE_OHM, BatteryState

log = logging.getLogger(__name__)

FORCE_ARM_MAGIC = 2989.0
"""MAV_CMD_COMPONENT_ARM_DISARM param2 that arms without the pre-arm checks (ArduPilot's)."""
FORCE_DISARM_MAGIC = 21196.0
"""param2 that disarms even in flight."""
LANDED_CONFIRM_S = 0.5
# ArduCopter's crash_check (crash_check.cpp): leaning more than 15°, more than 30° from the
# attitude asked for, slower than 10 m/s, for 2 s: disarm.
CRASH_CHECK_TRIGGER_S = 2.0
CRASH_CHECK_ANGLE_DEVIATION_DEG = 30.0
CRASH_CHECK_ANGLE_MIN_DEG = 15.0
CRASH_CHECK_SPEED_MAX_M_S = 10.0
CRASH_CHECK_ACCEL_MAX_M_S2 = 3.0
TAKEOFF_DONE_M = 0.5
BATT_VOLT_FILT_HZ = 0.5
"""Cut-off of the voltage compensation's filter (ArduPilot's AP_MOTORS_BATT_VOLT_FILT_HZ)."""
ARMING_DELAY_S = 2.0
"""ArduCopter's ARMING_DELAY_SEC: the motors stay stopped this long after arming."""
TAKEOFF_CLIMB_FRACTION = 0.1
"""The take-off's ground run ends at this fraction of WPNAV_SPEED_UP of climb (auto_takeoff_run)."""
_HOLDING = frozenset({Mode.LOITER, Mode.POSHOLD, Mode.BRAKE, Mode.ALT_HOLD})
"""Modes whose reference stops where it is and holds (made once: see guided.STREAMED)."""


class Estimate(NamedTuple):
    """The navigation estimate the autopilot flies on (local NED from the EKF origin)."""

    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    yaw_rad: float
    on_ground: bool
    """Ground contact as the land detector sees it."""
    position_ok: bool
    """GPS fix and EKF position estimate available."""
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    """Attitude body→NED (the AHRS's), scalar first."""


class SpeedType(Enum):
    """What MAV_CMD_DO_CHANGE_SPEED changes (its param1)."""

    GROUND = "ground"
    CLIMB = "climb"
    DESCENT = "descent"


MIN_SPEED_M_S = 0.2
MAX_GROUND_SPEED_M_S = 20.0
MAX_VERTICAL_SPEED_M_S = 10.0
"""DO_CHANGE_SPEED beyond these is refused: not a flight plan."""


AUTO_YAW_MIN_SPEED_SHARE = 0.05
"""LOOK_AT_NEXT_WP turns the vehicle only above this share of the speed limit (AC_PosControl)."""
LOOK_AHEAD_MIN_SPEED_M_S = 1.0
"""LOOK_AHEAD's minimum speed (ArduCopter's YAW_LOOK_AHEAD_MIN_SPEED, 100 cm/s)."""


class RtlPhase(Enum):
    CLIMB = "climb"
    RETURN = "return"
    LOITER = "loiter"
    LAND = "land"
    FINAL = "final"


class Autopilot:
    """One vehicle's flight controller: ``update`` at the outer rate; ``inner`` (attitude →
    rate → mixer, with ``att_target`` and ``rate_state``) every physics tick, at 400 Hz."""

    def __init__(
        self,
        params: ParamStore,
        airframe: Airframe,
        *,
        physics_dt_s: float,
        outer_dt_s: float,
        rangefinder_m: Callable[[], float | None] = lambda: None,
        laws: ctl.OuterLaws = ctl.PYTHON_LAWS,
    ) -> None:
        self.params = params
        self.laws = laws
        """The outer loop's controllers: the Python's, or the extension's twin of them."""
        self.af = airframe
        self.physics_dt_s = physics_dt_s
        self.outer_dt_s = outer_dt_s
        self.rangefinder_m = rangefinder_m
        """The downward rangefinder's reading now, metres (None: none fitted, or no return)."""
        self.mode = Mode.STABILIZE
        self.armed = False
        self.landed = True
        self.landed_state = LandedState.ON_GROUND
        self.home_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.home_changed = True
        self.messages: list[tuple[Severity, str]] = []
        self.fence_polygon_ne_m: tuple[tuple[float, float], ...] = ()
        self.mission_items: list[MissionItem] = []
        """The uploaded mission (item 0 is home), for AUTO."""
        self.origin_alt_m = 0.0
        """The EKF origin's altitude above mean sea level (global-frame mission altitudes)."""
        self.auto: AutoMission | None = None
        """AUTO's progress through the mission (None outside AUTO)."""

        self.ref = Reference(0.0, 0.0, 0.0)
        self.pva_input = Reference(0.0, 0.0, 0.0)
        """GUIDED's last position-velocity-acceleration target, propagated (the reference
        chases it: ``ctl.shape_to_input``)."""
        self.pos_target: tuple[float, float, float] | None = None
        self.vel_target: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.acc_target: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.guided: GuidedTarget | None = None
        self.guided_time_s = 0.0
        self.guided_timed_out = False
        self.taking_off = False
        self.takeoff_start_s = 0.0
        """When the take-off began (its ground run: spool-up, then the throttle ramp)."""
        self.speed_override_m_s: dict[SpeedType, float] = {}
        """DO_CHANGE_SPEED's speeds, until the next mode change."""
        self.yaw_target_rad = 0.0
        self.yaw_rate_target_rad_s = 0.0
        self.auto_yaw = False
        """Whether the heading is the autopilot's own (WP_YAW_BEHAVIOR): no yaw commanded."""
        self.heading_rad = 0.0
        """The attitude target's heading: ``yaw_target_rad`` reached at most at ATC_SLEW_YAW."""
        self.heading_rate_rad_s = 0.0
        """Its rate, fed forward to the yaw rate loop."""
        self.rtl_phase = RtlPhase.CLIMB
        self.rtl_phase_time_s = 0.0
        self.rtl_d = 0.0
        self.rtl_nav: scurve.WaypointNav | None = None
        """RTL's climb and return legs (AC_WPNav), from the start of an RTL."""
        self.brake_speed_m_s = 0.0
        """The horizontal speed when the mode last changed (BRAKE's speed limit)."""
        self.battery = BatteryState()
        self.air_density_ratio = 1.0
        """The air's density over ISA sea level's, from the barometer (AP_AHRS's
        get_air_density_ratio): the vehicle sets it."""
        self.motor_comp = ctl.MotorCompensation()
        self._batt_voltage_filt = 1.0
        """Resting voltage over MOT_BAT_VOLT_MAX, low-passed at ``BATT_VOLT_FILT_HZ``."""

        self.pos_state = PositionState()
        self.rate_state = RateState()
        self.att_target = AttitudeTarget(1.0, 0.0, 0.0, 0.0, 0.0)
        self.armed_time_s = 0.0
        self.ground_since_s: float | None = 0.0
        self.last_est: Estimate | None = None

        self.last_gcs_heartbeat_s: float | None = None
        self.gcs_failsafe = False
        self.battery_failsafe = 0  # 0 none, 1 low, 2 critical
        self.battery_low_since_s: dict[int, float] = {}
        """Since when the voltage has been below each level's threshold (2 critical, 1 low)."""
        self.fence_breached: str | None = None
        self._crash_since_s: float | None = None
        self._crash_last_vel: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._crash_accel = 0.0
        """Low-passed acceleration magnitude, m/s² (reported in the crash message)."""

        self._gains_dirty = True
        self._limits: ctl.MotionLimits | None = None
        params.on_change(self._on_param)
        self._rebuild_gains()

    # --- parameters -----------------------------------------------------------------------

    def _on_param(self, name: str, value: float) -> None:
        self._gains_dirty = True
        self._limits = None

    def _rebuild_gains(self) -> None:
        p = self.params
        self.pos_gains = ctl.PositionGains(
            pos_xy_p=p["PSC_POSXY_P"],
            vel_xy_p=p["PSC_VELXY_P"],
            vel_xy_i=p["PSC_VELXY_I"],
            vel_xy_d=p["PSC_VELXY_D"],
            vel_xy_filt_e_hz=p["PSC_VELXY_FLTE"],
            vel_xy_filt_d_hz=p["PSC_VELXY_FLTD"],
            vel_xy_imax=p["PSC_VELXY_IMAX"] / 100.0,
            pos_z_p=p["PSC_POSZ_P"],
            vel_z_p=p["PSC_VELZ_P"],
            vel_z_i=p["PSC_VELZ_I"],
            angle_max_rad=math.radians(p["ANGLE_MAX"] / 100.0),
        )
        yaw_max = math.radians(p["ATC_SLEW_YAW"] / 100.0)
        gains = ctl.AttitudeGains(
            ang_p=(p["ATC_ANG_RLL_P"], p["ATC_ANG_PIT_P"], p["ATC_ANG_YAW_P"]),
            rate_p=(p["ATC_RAT_RLL_P"], p["ATC_RAT_PIT_P"], p["ATC_RAT_YAW_P"]),
            rate_i=(p["ATC_RAT_RLL_I"], p["ATC_RAT_PIT_I"], p["ATC_RAT_YAW_I"]),
            rate_d=(p["ATC_RAT_RLL_D"], p["ATC_RAT_PIT_D"], 0.0),
            rate_imax=(p["ATC_RAT_RLL_IMAX"], p["ATC_RAT_PIT_IMAX"], p["ATC_RAT_YAW_IMAX"]),
            rate_max_rad_s=(math.radians(360.0), math.radians(360.0), yaw_max),
            input_tc_s=p["ATC_INPUT_TC"] if p["ATC_RATE_FF_ENAB"] else 0.0,
            accel_max_rad_s2=(
                math.radians(p["ATC_ACCEL_R_MAX"] / 100.0),
                math.radians(p["ATC_ACCEL_P_MAX"] / 100.0),
            ),
        )
        self.inner_constants = ctl.inner_constants(
            gains, self.af, p["MOT_SPIN_ARM"], self.physics_dt_s
        )
        self.inner = ctl.make_inner_loop(self.inner_constants, self.motor_comp)
        self._gains_dirty = False

    def limits(self) -> ctl.MotionLimits:
        if not self._gains_dirty and self._limits is not None:
            return self._limits
        p = self.params
        limits = ctl.MotionLimits(
            speed_xy_m_s=self.speed_override_m_s.get(SpeedType.GROUND) or p["WPNAV_SPEED"] / 100.0,
            speed_up_m_s=self.speed_override_m_s.get(SpeedType.CLIMB)
            or p["WPNAV_SPEED_UP"] / 100.0,
            speed_down_m_s=self.speed_override_m_s.get(SpeedType.DESCENT)
            or p["WPNAV_SPEED_DN"] / 100.0,
            accel_xy_m_s2=p["WPNAV_ACCEL"] / 100.0,
            accel_z_m_s2=p["WPNAV_ACCEL_Z"] / 100.0,
            jerk_xy_m_s3=p["PSC_JERK_XY"],
            jerk_z_m_s3=p["PSC_JERK_Z"],
        )
        self._limits = limits
        return limits

    def nav_limits(self, rtl: bool = False) -> scurve.NavLimits:
        """What AUTO's and RTL's S-curve legs are planned within (AC_WPNav). RTL's are its
        parameters' (RTL_SPEED, else WPNAV_SPEED; WPNAV_SPEED_UP / _DN), whatever
        DO_CHANGE_SPEED set before (ModeRTL's ``wp_and_spline_init(RTL_SPEED)``)."""
        p = self.params
        lim = self.limits()
        up, down, speed = lim.speed_up_m_s, lim.speed_down_m_s, lim.speed_xy_m_s
        if rtl:
            speed = (p["RTL_SPEED"] or p["WPNAV_SPEED"]) / 100.0
            up, down = p["WPNAV_SPEED_UP"] / 100.0, p["WPNAV_SPEED_DN"] / 100.0
        return scurve.NavLimits(
            speed_xy_m_s=speed,
            speed_up_m_s=up,
            speed_down_m_s=down,
            accel_xy_m_s2=lim.accel_xy_m_s2,
            accel_z_m_s2=lim.accel_z_m_s2,
            jerk_m_s3=p["WPNAV_JERK"],
            radius_m=p["WPNAV_RADIUS"] / 100.0,
            input_tc_s=p["ATC_INPUT_TC"],
        )

    # --- messages -----------------------------------------------------------------------

    def say(self, severity: Severity, text: str) -> None:
        log.info("%s", text)
        self.messages.append((severity, text[:50]))

    def refuse(self, text: str, result: CommandResult = CommandResult.DENIED) -> Outcome:
        self.say(
            Severity.CRITICAL if text.startswith(("PreArm", "Arm")) else Severity.WARNING, text
        )
        return Outcome(result, text)

    # --- commands -----------------------------------------------------------------------

    def set_mode(self, mode_number: int, now_s: float) -> Outcome:
        """Switch flight mode (MAV_CMD_DO_SET_MODE / SET_MODE)."""
        try:
            mode = Mode(mode_number)
        except ValueError:
            return self.refuse(
                f"Mode change failed: unknown mode {mode_number}", CommandResult.UNSUPPORTED
            )
        if mode not in FLYABLE:
            return self.refuse(f"Mode change failed: {mode.name} not available")
        est = self.last_est
        if mode in NEEDS_POSITION and (est is None or not est.position_ok):
            return self.refuse(f"Mode change failed: {mode.name} requires position")
        if mode is self.mode:
            return ACCEPTED
        if mode is Mode.AUTO:
            why = AutoMission(self.mission_items, self.origin_alt_m).refusal(
                self.armed, self.landed
            )
            if why is not None:
                return self.refuse(why)
        self._enter(mode, now_s)
        return ACCEPTED

    def set_mission(self, items: list[MissionItem], origin_alt_m: float) -> None:
        """A mission uploaded (or cleared): what AUTO flies from its next start."""
        self.mission_items = items
        self.origin_alt_m = origin_alt_m

    def _enter(self, mode: Mode, now_s: float) -> None:
        self.mode = mode
        self.guided = None
        self.auto = None
        self.taking_off = False
        self.speed_override_m_s = {}
        self._limits = None
        self.yaw_rate_target_rad_s = 0.0
        # As ArduCopter's AutoYaw: GUIDED, AUTO and RTL start in their default (by
        # WP_YAW_BEHAVIOR), the other modes hold the heading.
        self.auto_yaw = mode in {Mode.GUIDED, Mode.AUTO, Mode.RTL}
        est = self.last_est
        if est is not None:
            self.yaw_target_rad = self.heading_rad = est.yaw_rad
            self.brake_speed_m_s = math.hypot(est.vel_ned_m_s[0], est.vel_ned_m_s[1])
        if mode in {Mode.GUIDED, Mode.LOITER, Mode.POSHOLD, Mode.BRAKE}:
            self._hold_here()
        elif mode is Mode.RTL:
            self.start_rtl(now_s)
        elif mode is Mode.LAND:
            self.pos_target = None
        self.say(Severity.INFO, f"Mode {mode.name}")
        if mode is Mode.AUTO:
            self._hold_here()
            self.auto = AutoMission(self.mission_items, self.origin_alt_m)
            self.auto.start(self, now_s)

    def _hold_here(self) -> None:
        """Brake and hold: the reference stops where its motion can stop."""
        self.pos_target = None
        self.vel_target = (0.0, 0.0, 0.0)
        self.acc_target = (0.0, 0.0, 0.0)

    def arm(self, now_s: float, force: bool = False) -> Outcome:
        if self.armed:
            return ACCEPTED
        if self.mode not in ARMABLE:
            return self.refuse("Arm: Mode not armable")
        if not force and self.params["ARMING_CHECK"]:
            failure = self._prearm_failure()
            if failure:
                return self.refuse(f"PreArm: {failure}")
            est = self.last_est
            if est is not None and _lean_deg(est.quat) > self.params["ANGLE_MAX"] / 100.0:
                return self.refuse("Arm: Leaning")
        self.armed = True
        self.armed_time_s = now_s
        self.landed = True
        est = self.last_est
        if est is not None:
            self.home_ned_m = est.pos_ned_m
            self.home_changed = True
            self.ref = Reference(*est.pos_ned_m)
            self.yaw_target_rad = self.heading_rad = est.yaw_rad
        self.pos_state = PositionState()
        self.rate_state = RateState()
        self.say(Severity.INFO, "Arming motors")
        return ACCEPTED

    @property
    def prearm_ok(self) -> bool:
        """SYS_STATUS's pre-arm bit, as ArduPilot's GCS sets it: healthy when armed or when the
        pre-arm checks pass (meaningless, and not enabled, with ARMING_CHECK 0)."""
        return self.armed or self._prearm_failure() is None

    def _prearm_failure(self) -> str | None:
        est = self.last_est
        if est is None or not est.position_ok:
            return "GPS 1: Waiting for 3D fix"
        if not est.on_ground:
            return "Vehicle is not on the ground"
        if self.battery.voltage_v < self.params["BATT_LOW_VOLT"]:
            return f"Battery 1 below minimum arming voltage ({self.battery.voltage_v:.1f} V)"
        if self.params["FENCE_ENABLE"]:
            where = breach(self.fence_limits(), est.pos_ned_m, est.pos_ned_m)
            if where:
                return f"Vehicle outside {where} fence"
        return None

    def disarm(self, now_s: float, force: bool = False, reason: str = "") -> Outcome:
        if not self.armed:
            return ACCEPTED
        if not self.landed and not force:
            return self.refuse("Disarm: vehicle is flying")
        self.armed = False
        self.taking_off = False
        self.guided = None
        self.say(Severity.INFO, f"Disarming motors{': ' + reason if reason else ''}")
        return ACCEPTED

    def start_takeoff(self, target_ned_m: tuple[float, float, float], now_s: float) -> None:
        """Leave the ground for ``target_ned_m`` (GUIDED's NAV_TAKEOFF, AUTO's take-off).

        As ArduCopter's auto_takeoff_run, the vehicle stays landed (ON_GROUND) through its
        ground run (``_takeoff_ground_run``) and climbs from where it leaves the ground.
        A take-off asked for again during the ground run carries on with it."""
        if not (self.taking_off and self.landed):
            self.takeoff_start_s = now_s
        self.taking_off = True
        self.pos_target = target_ned_m
        self.vel_target = (0.0, 0.0, 0.0)

    def start_rtl(self, now_s: float) -> None:
        """RTL's climb, return, loiter and land from the start (the mode, or AUTO's item)."""
        self.rtl_phase = RtlPhase.CLIMB
        self.rtl_phase_time_s = now_s
        self.rtl_nav = None

    def takeoff(self, alt_m: float, now_s: float) -> Outcome:
        """MAV_CMD_NAV_TAKEOFF in GUIDED: climb to ``alt_m`` above home."""
        if self.mode is not Mode.GUIDED:
            return self.refuse("Takeoff: only in GUIDED", CommandResult.DENIED)
        if not self.armed:
            return self.refuse("Takeoff: vehicle not armed")
        if not self.landed:
            return self.refuse("Takeoff: already flying")
        if not math.isfinite(alt_m) or not 0.5 <= alt_m <= 1000.0:
            return self.refuse(f"Takeoff: altitude {alt_m} m rejected")
        est = self.last_est
        if est is None:
            return self.refuse("Takeoff: no position estimate")
        self.guided = None
        self.start_takeoff((est.pos_ned_m[0], est.pos_ned_m[1], self.home_ned_m[2] - alt_m), now_s)
        self.say(Severity.INFO, f"Takeoff to {alt_m:.1f} m")
        return ACCEPTED

    def set_guided_target(self, target: GuidedTarget, now_s: float) -> bool:
        """A decoded SET_POSITION_TARGET_*; ignored (False) outside GUIDED, like ArduCopter."""
        if self.mode is not Mode.GUIDED:
            return False
        self.guided = target
        self.guided_time_s = now_s
        self.guided_timed_out = False
        if self.taking_off and target.kind is not TargetKind.STOP:
            # The take-off is over; during its ground run (ArduCopter's pos_control_run on a
            # landed vehicle) the vehicle stays on the ground.
            self.taking_off = False
            if not self.landed:
                self.landed_state = LandedState.IN_AIR
        self._apply_guided(target)
        if target.yaw_rad is not None:
            self.yaw_target_rad = target.yaw_rad
        self.yaw_rate_target_rad_s = target.yaw_rate_rad_s or 0.0
        # ModeGuided::set_yaw_state: neither yaw nor yaw rate given, AutoYaw's default.
        self.auto_yaw = target.yaw_rad is None and target.yaw_rate_rad_s is None
        return True

    def _apply_guided(self, t: GuidedTarget) -> None:
        if t.kind is TargetKind.POSITION:
            self.pos_target = t.pos_ned_m
            self.vel_target = (0.0, 0.0, 0.0)
            self.acc_target = (0.0, 0.0, 0.0)
        elif t.kind is TargetKind.POS_VEL_ACCEL and t.pos_ned_m is not None:
            self.pos_target = None
            self.pva_input = Reference(*t.pos_ned_m, *t.vel_ned_m_s, *t.acc_ned_m_s2)
        elif t.kind is TargetKind.VELOCITY:
            self.pos_target = None
            self.vel_target = t.vel_ned_m_s
            self.acc_target = t.acc_ned_m_s2
        elif t.kind is TargetKind.ACCELERATION:
            self.pos_target = None
            self.acc_target = t.acc_ned_m_s2
        else:
            self._hold_here()

    def condition_yaw(
        self, angle_deg: float, rate_dps: float, direction: float, relative: bool
    ) -> Outcome:
        """MAV_CMD_CONDITION_YAW: face a heading (absolute, or relative to the current one)."""
        if self.mode is not Mode.GUIDED or not self.armed:
            return self.refuse("Yaw: only in GUIDED while armed")
        if not all(math.isfinite(v) for v in (angle_deg, rate_dps, direction)):
            return self.refuse("Yaw: invalid parameters")
        est = self.last_est
        current = est.yaw_rad if est is not None else 0.0
        if relative:
            sign = -1.0 if direction < 0 else 1.0
            self.yaw_target_rad = current + sign * math.radians(angle_deg)
        else:
            self.yaw_target_rad = math.radians(angle_deg)
        self.auto_yaw = False  # AutoYaw's FIXED, until a target without a yaw
        return ACCEPTED

    def change_speed(self, speed_type: float, speed_m_s: float) -> Outcome:
        """MAV_CMD_DO_CHANGE_SPEED, as ArduCopter reads it: param1 above 2.9 is the descent
        speed, above 1.9 the climb speed, anything else the horizontal speed (param2, m/s)."""
        if not math.isfinite(speed_type) or not math.isfinite(speed_m_s) or speed_m_s <= 0.0:
            return self.refuse(f"Change speed: {speed_m_s} m/s rejected")
        if speed_type > 2.9:
            kind, top = SpeedType.DESCENT, MAX_VERTICAL_SPEED_M_S
        elif speed_type > 1.9:
            kind, top = SpeedType.CLIMB, MAX_VERTICAL_SPEED_M_S
        else:
            kind, top = SpeedType.GROUND, MAX_GROUND_SPEED_M_S
        if not MIN_SPEED_M_S <= speed_m_s <= top:
            return self.refuse(f"Change speed: {speed_m_s} m/s rejected")
        self.speed_override_m_s[kind] = speed_m_s
        self._limits = None
        return ACCEPTED

    def gcs_heartbeat(self, sysid: int, now_s: float) -> None:
        if sysid == int(self.params["SYSID_MYGCS"]):
            self.last_gcs_heartbeat_s = now_s

    def fence_limits(self) -> FenceLimits:
        p = self.params
        return FenceLimits(
            types=int(p["FENCE_TYPE"]),
            alt_max_m=p["FENCE_ALT_MAX"],
            radius_m=p["FENCE_RADIUS"],
            polygon_ne_m=self.fence_polygon_ne_m,
        )

    # --- the outer loop -------------------------------------------------------------------

    def update(self, now_s: float, est: Estimate, battery: BatteryState) -> None:
        """One outer-loop step (modes, failsafes, reference, position control)."""
        self.last_est = est
        self.battery = battery
        if self._gains_dirty:
            self._rebuild_gains()
        self.motor_comp.gain = self.compensation_gain()
        if not self.armed:
            self.ref = Reference(*est.pos_ned_m)
            self.yaw_target_rad = self.heading_rad = est.yaw_rad
            self.landed = est.on_ground
            self.landed_state = LandedState.ON_GROUND if est.on_ground else LandedState.IN_AIR
            self.att_target = AttitudeTarget(1.0, 0.0, 0.0, 0.0, 0.0)
            return
        error_deg = self.attitude_error_deg(est)  # the thrust axis's, this step
        self._land_detector(now_s, est, error_deg)
        self._crash_check(now_s, est, error_deg)
        if not self.armed:
            return
        self._failsafes(now_s, est)
        if self.landed and self.taking_off:
            self._takeoff_ground_run(now_s, est)
            return
        if self.landed and not self.taking_off:
            # On the ground, motors at idle: nothing to control, nothing to wind up.
            self.ref = Reference(*est.pos_ned_m)
            self.pos_state = PositionState()
            self.rate_state = RateState()
            self.att_target = AttitudeTarget(*_yaw_quat(est.yaw_rad), 0.0)
            return
        before = self.ref
        self._run_mode(now_s, est)
        self.ref = ctl.hold_back_xy(before, self.ref, self.pos_state)
        self._yaw_step(est)
        self._auto_yaw_step(est)
        self._heading_step()
        dt = self.outer_dt_s
        if self.mode is Mode.STABILIZE:
            # No pilot: throttle at zero, wings level.
            self.att_target = AttitudeTarget(*_yaw_quat(self.heading_rad), 0.0)
            return
        limits = self.limits()
        if self.mode is Mode.BRAKE:
            # ModeBrake::init's set_correction_speed_accel_xy: the same speed and deceleration.
            limits = _brake_limits(limits, self.brake_speed_m_s)
        acc, self.pos_state = self.laws.position_control(
            self.ref,
            est.pos_ned_m,
            est.vel_ned_m_s,
            self.pos_state,
            self.pos_gains,
            dt,
            limits,
        )
        if self.mode is Mode.ALT_HOLD:
            acc = (0.0, 0.0, acc[2])
        q, thrust = self.laws.thrust_vector_to_attitude(acc, self.heading_rad, self.af.mass_kg)
        self.att_target = AttitudeTarget(*q, thrust, self.heading_rate_rad_s)

    def compensation_gain(self) -> float:
        """The mixer's gain for voltage and air density, as ArduPilot's Thrust_Linearization
        (update_lift_max_from_batt_voltage, get_compensation_gain) computes it each loop;
        each call advances the voltage's filter by one outer-loop step.

        The pack's resting voltage (its voltage with the sag of the current removed, by the
        internal resistance AP_BattMonitor's estimate converges to), constrained to
        [MOT_BAT_VOLT_MIN, MOT_BAT_VOLT_MAX] and low-passed, over MOT_BAT_VOLT_MAX is v; the
        motors' maximum lift on it is v² of the rated (ArduPilot's lift_max at MOT_THST_EXPO
        1: this mixer outputs thrust, and a rotor's thrust at a command falls as the voltage
        squared, ``sitl.airframe``). The gain is 1 / lift_max / ρ-ratio, the density ratio
        constrained to 0.5..1.25 (and ignored outside 0.3..1.5), so that the thrust the
        motors give is the thrust the controllers asked for. What it leaves (the sag itself,
        ArduPilot's too) the vertical velocity integrator takes up.
        """
        p = self.params
        v_max, v_min = p["MOT_BAT_VOLT_MAX"], p["MOT_BAT_VOLT_MIN"]
        b = self.battery
        resting = b.voltage_v + b.current_a * INTERNAL_RESISTANCE_OHM
        if v_max <= 0.0 or v_min >= v_max or resting < 0.25 * v_min:
            self._batt_voltage_filt = 1.0
            lift_max = 1.0
        else:
            v_min = max(v_min, 0.6 * v_max)
            v = min(max(resting, v_min), v_max) / v_max
            dt = self.outer_dt_s
            rc = 1.0 / (2.0 * math.pi * BATT_VOLT_FILT_HZ)
            self._batt_voltage_filt += (v - self._batt_voltage_filt) * dt / (dt + rc)
            lift_max = self._batt_voltage_filt * self._batt_voltage_filt
        gain = 1.0 / lift_max
        ratio = self.air_density_ratio
        if 0.3 < ratio < 1.5:
            gain /= min(max(ratio, 0.5), 1.25)
        return gain

    def _takeoff_ground_run(self, now_s: float, est: Estimate) -> None:
        """A take-off's time on the ground, as ArduCopter 4.6's: the motors stay stopped for
        ARMING_DELAY_SEC after arming (no interlock) and spool up over MOT_SPOOL_TIME; then
        auto_takeoff_run raises the throttle from zero by 1 / TKOFF_SLEW_TIME a second, wings
        level and the position controller reset, until the vehicle climbs at a tenth of
        WPNAV_SPEED_UP or the throttle reaches TKOFF_THR_MAX. Only then is it no longer
        landed: the climb to the target starts from the state it is in, with the acceleration
        the throttle gives it, as init_z_controller's does.

        (ArduCopter also ends the ramp at half of WPNAV_ACCEL_Z of measured acceleration, a
        fraction of a second earlier; the estimate here has no acceleration.)"""
        p = self.params
        spooled_s = max(self.armed_time_s + ARMING_DELAY_S, self.takeoff_start_s)
        spooled_s += p["MOT_SPOOL_TIME"]
        throttle = min(max(now_s - spooled_s, 0.0) / p["TKOFF_SLEW_TIME"], 1.0)
        thrust_n = throttle * 4.0 * self.af.thrust_max_n
        climb = -est.vel_ned_m_s[2]
        self.ref = Reference(*est.pos_ned_m, 0.0, 0.0, est.vel_ned_m_s[2])
        self.rate_state = RateState()
        self.att_target = AttitudeTarget(*_yaw_quat(self.heading_rad), thrust_n, 0.0)
        self.pos_state = PositionState()
        if now_s < spooled_s:
            return
        limits = self.limits()
        if throttle >= p["TKOFF_THR_MAX"] or climb >= TAKEOFF_CLIMB_FRACTION * limits.speed_up_m_s:
            self.landed = False
            self.landed_state = LandedState.TAKEOFF
            self.ground_since_s = None
            # The climb starts from the acceleration the ramp's thrust gives (down positive),
            # as init_z_controller starts from the measured one: the reference's, which the
            # shaper then brings to the climb's within the jerk limit. (ArduCopter's
            # acceleration loop takes the throttle's excess into its integrator and unwinds it
            # within a fraction of a second; this controller has no acceleration loop, and
            # a velocity integrator holding it unwinds over seconds, overshooting the height.)
            hold = GRAVITY_M_S2 - thrust_n / self.af.mass_kg
            az = limits.accel_z_m_s2
            self.ref = self.ref._replace(ad=min(max(hold, -az), az))

    def _crash_check(self, now_s: float, est: Estimate, error: float) -> None:
        v = est.vel_ned_m_s
        accel = math.dist(v, self._crash_last_vel) / self.outer_dt_s
        self._crash_last_vel = v
        self._crash_accel = 0.95 * self._crash_accel + 0.05 * accel
        if (  # the usual case, flying as asked, first: it is tested 50 times a second
            error <= CRASH_CHECK_ANGLE_DEVIATION_DEG
            or not self.params["FS_CRASH_CHECK"]
            or not self.armed
            or self.landed
            or _lean_deg(est.quat) <= CRASH_CHECK_ANGLE_MIN_DEG
            or math.hypot(*v) >= CRASH_CHECK_SPEED_MAX_M_S
        ):
            self._crash_since_s = None
            return
        if self._crash_since_s is None:
            self._crash_since_s = now_s
        if now_s - self._crash_since_s >= CRASH_CHECK_TRIGGER_S:
            self.say(
                Severity.EMERGENCY,
                f"Crash: Disarming: AngErr={error:.0f}>{CRASH_CHECK_ANGLE_DEVIATION_DEG:.0f}, "
                f"Accel={self._crash_accel:.1f}<{CRASH_CHECK_ACCEL_MAX_M_S2:.1f}",
            )
            self.disarm(now_s, force=True)

    def attitude_error_deg(self, est: Estimate) -> float:
        """The angle between the thrust axis asked for and the actual one (ArduCopter's
        get_att_error_angle_deg)."""
        t = self.att_target
        ax, ay, az = ctl.thrust_axis((t.qw, t.qx, t.qy, t.qz))
        bx, by, bz = ctl.thrust_axis(est.quat)
        return math.degrees(math.acos(max(-1.0, min(1.0, ax * bx + ay * by + az * bz))))

    def _land_detector(self, now_s: float, est: Estimate, error_deg: float) -> None:
        # A vehicle on its side is not landed: its attitude controller is saturated, so the
        # throttle never reaches the minimum ArduCopter's land detector waits for.
        upright = error_deg <= CRASH_CHECK_ANGLE_DEVIATION_DEG
        if est.on_ground and upright and not self.taking_off:
            if self.ground_since_s is None:
                self.ground_since_s = now_s
            if not self.landed and now_s - self.ground_since_s >= LANDED_CONFIRM_S:
                self.landed = True
                self.landed_state = LandedState.ON_GROUND
                if self.mode in {Mode.LAND, Mode.RTL} or (
                    self.auto is not None and self.auto.landing
                ):
                    self.say(Severity.INFO, "Land complete")
                    self.disarm(now_s, reason="landed")
                    return
        else:
            self.ground_since_s = None
            if self.taking_off and self.pos_target is not None:
                if abs(est.pos_ned_m[2] - self.pos_target[2]) < TAKEOFF_DONE_M:
                    self.taking_off = False
                    self.landed_state = LandedState.IN_AIR
            elif not est.on_ground and self.landed_state is LandedState.ON_GROUND:
                self.landed_state = LandedState.IN_AIR
        if (
            self.landed
            and not self.taking_off
            and self.params["DISARM_DELAY"] > 0
            and now_s - max(self.armed_time_s, self.ground_since_s or 0.0)
            >= self.params["DISARM_DELAY"]
        ):
            self.disarm(now_s, reason="landed, no take-off")

    def _run_mode(self, now_s: float, est: Estimate) -> None:
        dt = self.outer_dt_s
        mode = self.mode
        limits = self.limits()
        if mode is Mode.GUIDED:
            self._guided_step(now_s)
            if self.guided is not None and self.guided.kind is TargetKind.POS_VEL_ACCEL:
                # As ArduCopter's pva_control_run: the input runs on with its velocity and
                # acceleration (zeroed at the timeout), the reference chases it.
                self.pva_input = ctl.advance_reference(self.pva_input, dt)
                self.ref = self.laws.shape_to_input(self.ref, self.pva_input, limits, dt)
                return
            if (
                self.guided is not None
                and self.guided.kind is TargetKind.ACCELERATION
                and not self.guided_timed_out
            ):
                self.ref = _integrate_accel(self.ref, self.acc_target, limits, dt)
                return
            self.ref = self.laws.shape_reference(
                self.ref, self.pos_target, self.vel_target, limits, self.pos_gains.pos_xy_p, dt
            )
        elif mode in _HOLDING:
            if mode is Mode.BRAKE:
                limits = _brake_limits(limits, self.brake_speed_m_s)
            self.ref = self.laws.shape_reference(
                self.ref, None, (0.0, 0.0, 0.0), limits, self.pos_gains.pos_xy_p, dt
            )
        elif mode is Mode.RTL:
            self.rtl_step(now_s, est, limits)
        elif mode is Mode.LAND:
            self.land_step(est, limits)
        elif mode is Mode.AUTO and self.auto is not None:
            self.auto.step(self, now_s, est, limits)

    def _guided_step(self, now_s: float) -> None:
        g = self.guided
        if g is None or self.guided_timed_out:
            return
        if g.kind in STREAMED and now_s - self.guided_time_s > self.params["GUID_TIMEOUT"]:
            # ArduCopter zeroes velocity and acceleration targets; a position stays.
            self.guided_timed_out = True
            self.vel_target = (0.0, 0.0, 0.0)
            self.acc_target = (0.0, 0.0, 0.0)
            self.yaw_rate_target_rad_s = 0.0
            self.pos_target = None
            self.pva_input = self.pva_input.at_rest()
            self.say(Severity.WARNING, "Guided: setpoint timeout, braking")

    def rtl_step(self, now_s: float, est: Estimate, limits: ctl.MotionLimits) -> None:
        """RTL as ArduCopter's ModeRTL: an S-curve climb from where the vehicle would stop
        to RTL_ALT (or the current height, if higher) that turns into the S-curve return at
        RTL_SPEED (0: WPNAV_SPEED) as a corner (``climb_start`` sets the return as the next
        destination), RTL_LOIT_TIME above home, then the final descent or the landing."""
        p = self.params
        home = self.home_ned_m
        phase = self.rtl_phase
        if phase is RtlPhase.CLIMB and self.rtl_nav is None:
            start = ctl.stopping_point(self.ref, limits, self.pos_gains.pos_xy_p)
            self.rtl_d = home[2] - max(p["RTL_ALT"] / 100.0, home[2] - est.pos_ned_m[2])
            nav_lim = self.nav_limits(rtl=True)
            self.rtl_nav = scurve.WaypointNav(nav_lim, start)
            self.rtl_nav.set_destination((start[0], start[1], self.rtl_d), nav_lim)
            self.rtl_nav.set_next((home[0], home[1], self.rtl_d))  # climb into the return
        if phase in (RtlPhase.CLIMB, RtlPhase.RETURN):
            nav = self.rtl_nav
            assert nav is not None
            pos, vel, acc = nav.advance(
                self.outer_dt_s, est.pos_ned_m, est.vel_ned_m_s, self.pos_gains.pos_xy_p
            )
            self.ref = Reference(*pos, *vel, *acc)
            if nav.reached and phase is RtlPhase.CLIMB:
                nav.set_destination((home[0], home[1], self.rtl_d), nav.lim)
                self._rtl_next(RtlPhase.RETURN, now_s)
            elif nav.reached:
                self.pos_target = (home[0], home[1], self.rtl_d)
                self._rtl_next(RtlPhase.LOITER, now_s)
            return
        if phase is RtlPhase.LOITER and now_s - self.rtl_phase_time_s >= p["RTL_LOIT_TIME"] / 1000:
            final = p["RTL_ALT_FINAL"] / 100.0
            self._rtl_next(RtlPhase.FINAL if final > 0 else RtlPhase.LAND, now_s)
            if final > 0:
                self.pos_target = (home[0], home[1], home[2] - final)
        if self.rtl_phase is RtlPhase.LAND:
            self.land_step(est, limits)
            return
        self.ref = self.laws.shape_reference(
            self.ref,
            self.pos_target,
            (0.0, 0.0, 0.0),
            limits,
            self.pos_gains.pos_xy_p,
            self.outer_dt_s,
        )

    def _rtl_next(self, phase: RtlPhase, now_s: float) -> None:
        self.rtl_phase = phase
        self.rtl_phase_time_s = now_s
        if phase is RtlPhase.LAND:
            self.pos_target = None
            self.landed_state = LandedState.LANDING

    def height_above_ground_m(self, est: Estimate) -> float:
        """ArduCopter's get_alt_above_ground_cm without a terrain database: the rangefinder's
        tilt-corrected reading while it is in range, else the height above home (it assumes
        the Earth flat: on a slope below home, LAND slows down late)."""
        p = self.params
        reading = self.rangefinder_m()
        if reading is not None and (
            p["RNGFND1_MIN_CM"] / 100.0 <= reading <= p["RNGFND1_MAX_CM"] / 100.0
        ):
            return reading * ctl.thrust_axis(est.quat)[2]
        return self.home_ned_m[2] - est.pos_ned_m[2]

    def land_step(self, est: Estimate, limits: ctl.MotionLimits) -> None:
        p = self.params
        height = self.height_above_ground_m(est)
        fast = p["LAND_SPEED_HIGH"] / 100.0 or p["WPNAV_SPEED_DN"] / 100.0
        speed = fast if height > p["LAND_ALT_LOW"] / 100.0 else p["LAND_SPEED"] / 100.0
        self.landed_state = LandedState.LANDING
        lim = ctl.MotionLimits(
            limits.speed_xy_m_s,
            limits.speed_up_m_s,
            max(speed, 0.1),
            limits.accel_xy_m_s2,
            limits.accel_z_m_s2,
            limits.jerk_xy_m_s3,
            limits.jerk_z_m_s3,
        )
        self.ref = self.laws.shape_reference(
            self.ref, None, (0.0, 0.0, speed), lim, self.pos_gains.pos_xy_p, self.outer_dt_s
        )

    def _auto_yaw_step(self, est: Estimate) -> None:
        """The heading where none is commanded, as ArduCopter's AutoYaw by WP_YAW_BEHAVIOR:
        LOOK_AT_NEXT_WP (1; 2, except in RTL) faces the reference's horizontal velocity once
        it is over 5 % of the speed limit, its turn rate fed forward (AC_PosControl's
        calculate_yaw_and_rate_yaw), else keeps the last heading; LOOK_AHEAD (3) faces the
        vehicle's velocity over 1 m/s (YAW_LOOK_AHEAD_MIN_SPEED); 0 holds. Take-off, LAND,
        and RTL's loiter and descent hold their heading in any case."""
        if not self._auto_yaw_active():
            return
        heading, turn = self._auto_heading(est)
        if heading is None:
            self.yaw_rate_target_rad_s = 0.0
            return
        self.yaw_target_rad, self.yaw_rate_target_rad_s = heading, turn

    def _auto_yaw_active(self) -> bool:
        behaviour = int(self.params["WP_YAW_BEHAVIOR"])
        if not self.auto_yaw or behaviour == 0 or self.taking_off:
            return False
        if self.mode is Mode.GUIDED:
            return True
        if self.mode is Mode.AUTO and self.auto is not None:
            stage = self.auto.stage
            if stage is not Stage.RTL:
                return stage in (Stage.GO, Stage.HOLD) and self.auto.nav is not None  # a leg
        elif self.mode is not Mode.RTL:
            return False
        # RTL, or AUTO's NAV_RETURN_TO_LAUNCH: 2 holds the heading; climb and return only.
        return behaviour != 2 and self.rtl_phase in (RtlPhase.CLIMB, RtlPhase.RETURN)

    def _auto_heading(self, est: Estimate) -> tuple[float | None, float]:
        """The heading AutoYaw asks for (None: keep the last) and its turn rate."""
        if int(self.params["WP_YAW_BEHAVIOR"]) == 3:
            vn, ve = est.vel_ned_m_s[0], est.vel_ned_m_s[1]
            if vn * vn + ve * ve > LOOK_AHEAD_MIN_SPEED_M_S**2:
                return math.atan2(ve, vn), 0.0
            return None, 0.0
        r = self.ref
        speed = math.hypot(r.vn, r.ve)
        if speed <= AUTO_YAW_MIN_SPEED_SHARE * self.limits().speed_xy_m_s:
            return None, 0.0
        # The acceleration across the velocity, over the speed: the path's turn rate.
        forward = (r.an * r.vn + r.ae * r.ve) / speed
        tn, te = r.an - r.vn * forward / speed, r.ae - r.ve * forward / speed
        turn = math.hypot(tn, te) / speed
        return math.atan2(r.ve, r.vn), (-turn if te * r.vn - tn * r.ve < 0.0 else turn)

    def _yaw_step(self, est: Estimate) -> None:
        dt = self.outer_dt_s
        slew = math.radians(self.params["ATC_SLEW_YAW"] / 100.0)
        if self.yaw_rate_target_rad_s and not self.auto_yaw:  # auto yaw: a turn rate, fed forward
            self.yaw_target_rad += max(-slew, min(slew, self.yaw_rate_target_rad_s)) * dt
        self.yaw_target_rad = _wrap_pi(self.yaw_target_rad)

    def _heading_step(self) -> None:
        """The attitude target's heading moves to the commanded one at most at ATC_SLEW_YAW,
        as AC_AttitudeControl's ``input_thrust_vector_heading`` limits it: a commanded heading
        half a turn away (a CONDITION_YAW, a setpoint's yaw, AutoYaw's new direction) is
        turned to, not jumped to, which, the vehicle tilted, would roll it over the shortest
        way to the new attitude."""
        dt = self.outer_dt_s
        step = math.radians(self.params["ATC_SLEW_YAW"] / 100.0) * dt
        error = _wrap_pi(self.yaw_target_rad - self.heading_rad)
        if -step <= error <= step:
            self.heading_rad = self.yaw_target_rad
            self.heading_rate_rad_s = self.yaw_rate_target_rad_s
            return
        self.heading_rad = _wrap_pi(self.heading_rad + (step if error > 0.0 else -step))
        self.heading_rate_rad_s = step / dt if error > 0.0 else -step / dt

    # --- failsafes --------------------------------------------------------------------------

    def _failsafes(self, now_s: float, est: Estimate) -> None:
        p = self.params
        if self.landed:
            return
        # GCS (or companion) heartbeat loss.
        if p["FS_GCS_ENABLE"] and self.last_gcs_heartbeat_s is not None:
            lost = now_s - self.last_gcs_heartbeat_s > p["FS_GCS_TIMEOUT"]
            if lost and not self.gcs_failsafe:
                self.gcs_failsafe = True
                action = Mode.LAND if p["FS_GCS_ENABLE"] >= 4 else Mode.RTL
                self.say(Severity.CRITICAL, f"GCS Failsafe: {action.name}")
                self._failsafe_mode(action, now_s)
            elif not lost and self.gcs_failsafe:
                self.gcs_failsafe = False
                self.say(Severity.INFO, "GCS Failsafe Cleared")
        self._battery_failsafe(now_s)
        # Geofence.
        if p["FENCE_ENABLE"]:
            where = breach(self.fence_limits(), est.pos_ned_m, self.home_ned_m)
            if where and self.fence_breached is None:
                self.fence_breached = where
                fence_action = int(p["FENCE_ACTION"])
                self.say(Severity.CRITICAL, f"Fence Breach: {where}")
                if fence_action in {1, 3}:
                    self._failsafe_mode(Mode.RTL, now_s)
                elif fence_action == 2:
                    self._failsafe_mode(Mode.LAND, now_s)
                elif fence_action == 4:
                    self._failsafe_mode(Mode.BRAKE, now_s)
            elif not where and self.fence_breached is not None:
                self.fence_breached = None
                self.say(Severity.INFO, "Fence breach cleared")

    def _battery_failsafe(self, now_s: float) -> None:
        """ArduPilot's AP_BattMonitor: a voltage below a threshold for BATT_LOW_TIMER seconds,
        or remaining capacity below one (0 disables either), raises the level; it never falls."""
        p = self.params
        volts = self.battery.voltage_v
        remaining_mah = p["BATT_CAPACITY"] - self.battery.consumed_mah
        level = 0
        for lvl, volt_name, mah_name in (
            (2, "BATT_CRT_VOLT", "BATT_CRT_MAH"),
            (1, "BATT_LOW_VOLT", "BATT_LOW_MAH"),
        ):
            low_since = self.battery_low_since_s.get(lvl)
            if 0 < volts < p[volt_name]:
                low_since = now_s if low_since is None else low_since
                self.battery_low_since_s[lvl] = low_since
            else:
                self.battery_low_since_s.pop(lvl, None)
            by_volts = low_since is not None and now_s - low_since >= p["BATT_LOW_TIMER"]
            if by_volts or (p[mah_name] > 0 and remaining_mah < p[mah_name]):
                level = max(level, lvl)
        if level <= self.battery_failsafe:
            return
        self.battery_failsafe = level
        act = p["BATT_FS_CRT_ACT"] if level == 2 else p["BATT_FS_LOW_ACT"]
        name = "critical" if level == 2 else "low"
        self.say(
            Severity.WARNING,
            f"Battery 1 is {name} {volts:.2f}V used {self.battery.consumed_mah:.0f} mAh",
        )
        if act:
            self._failsafe_mode(Mode.LAND if act == 1 else Mode.RTL, now_s)

    def _failsafe_mode(self, mode: Mode, now_s: float) -> None:
        if self.mode is Mode.LAND or (self.mode is Mode.RTL and mode is Mode.RTL):
            return
        self._enter(mode, now_s)

    # --- what telemetry reports ------------------------------------------------------------

    @property
    def target_in_use(self) -> tuple[Reference, int]:
        """(target, type_mask) for POSITION_TARGET_LOCAL_NED: what GUIDED flies to, in NED.

        A position-only target reports its destination; every other kind the reference the
        position controller tracks (the streamed target advanced to now).
        """
        g = self.guided
        # Without a GUIDED message (take-off, hold) the mask says which kind of target it is.
        implicit = 3576 if self.pos_target is not None else 3527
        mask = implicit if g is None else g.type_mask
        if self.pos_target is not None and (g is None or g.kind is TargetKind.POSITION):
            return Reference(*self.pos_target), mask
        return self.ref, mask


def _yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    return math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)


def _lean_deg(q: tuple[float, float, float, float]) -> float:
    return math.degrees(math.acos(max(-1.0, min(1.0, ctl.thrust_axis(q)[2]))))


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


BRAKE_MODE_DECEL_RATE_M_S2 = 7.5
"""ArduCopter's BRAKE_MODE_DECEL_RATE (750 cm/s²): BRAKE's acceleration limit."""
BRAKE_MODE_SPEED_Z_M_S = 2.5
"""ArduCopter's BRAKE_MODE_SPEED_Z (250 cm/s): BRAKE's climb and descent limit."""


def _brake_limits(limits: ctl.MotionLimits, speed_xy_m_s: float) -> ctl.MotionLimits:
    """BRAKE's limits, as ArduCopter 4.6's ModeBrake::init sets them: the speed at entry and
    BRAKE_MODE_DECEL_RATE (``set_max_speed_accel_xy``), BRAKE_MODE_SPEED_Z vertically, the
    jerk left at PSC_JERK_XY / PSC_JERK_Z. The velocity shaper (``shape_vel_accel_xy``) then
    asks for PSC_JERK_XY / BRAKE_MODE_DECEL_RATE of acceleration per m/s of speed: the speed
    decays with a time constant of 1.5 s at the defaults, not as hard as the lean allows."""
    return ctl.MotionLimits(
        max(speed_xy_m_s, MIN_SPEED_M_S),
        BRAKE_MODE_SPEED_Z_M_S,
        BRAKE_MODE_SPEED_Z_M_S,
        BRAKE_MODE_DECEL_RATE_M_S2,
        BRAKE_MODE_DECEL_RATE_M_S2,
        limits.jerk_xy_m_s3,
        limits.jerk_z_m_s3,
    )


def _integrate_accel(
    ref: Reference, acc: tuple[float, float, float], limits: ctl.MotionLimits, dt: float
) -> Reference:
    """An acceleration target: velocity integrates within the speed limits, position follows."""
    an, ae, ad = acc
    vn, ve, vd = ref.vn + an * dt, ref.ve + ae * dt, ref.vd + ad * dt
    sp = math.hypot(vn, ve)
    if sp > limits.speed_xy_m_s:
        k = limits.speed_xy_m_s / sp
        vn, ve = vn * k, ve * k
    vd = min(max(vd, -limits.speed_up_m_s), limits.speed_down_m_s)
    return Reference(ref.pn + vn * dt, ref.pe + ve * dt, ref.pd + vd * dt, vn, ve, vd, an, ae, ad)
