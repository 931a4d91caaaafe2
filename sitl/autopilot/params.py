"""The vehicle's tunables as named parameters, with ArduCopter's names, units and types.

Where a name is ArduCopter's, its unit is ArduCopter's too (WPNAV_SPEED in cm/s, ANGLE_MAX in
centidegrees) so that ground stations show the values they expect; controller gains are in
this airframe's own normalisation (documented per parameter).
"""

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from enum import IntEnum


class ParamType(IntEnum):
    """MAV_PARAM_TYPE values."""

    INT8 = 2
    INT16 = 4
    INT32 = 6
    REAL32 = 9


@dataclass(frozen=True)
class ParamSpec:
    """One parameter's definition."""

    name: str
    default: float
    ptype: ParamType
    low: float
    high: float
    doc: str


R, I8, I16, I32 = ParamType.REAL32, ParamType.INT8, ParamType.INT16, ParamType.INT32

PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("SYSID_THISMAV", 1, I16, 1, 255, "MAVLink system id of this vehicle"),
    ParamSpec("SYSID_MYGCS", 255, I16, 1, 255, "system id whose heartbeats feed the GCS failsafe"),
    ParamSpec("FRAME_CLASS", 1, I8, 1, 1, "frame class: 1 = quad"),
    ParamSpec("FRAME_TYPE", 1, I8, 1, 1, "frame type: 1 = X"),
    ParamSpec("ARMING_CHECK", 1, I32, 0, 1, "1: run the pre-arm checks; 0: skip them"),
    ParamSpec("DISARM_DELAY", 10, I8, 0, 127, "s landed and idle after arming before auto-disarm"),
    ParamSpec("MOT_SPIN_ARM", 0.10, R, 0.0, 0.2, "thrust fraction of armed, idle motors"),
    # Voltage compensation of the thrust (0 disables it, ArduCopter's default); ArduPilot's
    # SITL copter.parm enables it for its pack, and these are its recommendation for ours,
    # 4.2 and 3.3 V a cell of the 4S pack.
    ParamSpec("MOT_BAT_VOLT_MAX", 16.8, R, 0.0, 53.0, "V, voltage compensation's full pack"),
    ParamSpec("MOT_BAT_VOLT_MIN", 13.2, R, 0.0, 42.0, "V, voltage compensation's lowest"),
    ParamSpec("MOT_SPOOL_TIME", 0.5, R, 0.05, 2.0, "s, motors' spool-up from stopped to flying"),
    ParamSpec("TKOFF_SLEW_TIME", 2.0, R, 0.25, 5.0, "s, take-off throttle ramp from 0 to 1"),
    ParamSpec("TKOFF_THR_MAX", 0.9, R, 0.0, 1.0, "take-off throttle that ends the ramp anyway"),
    ParamSpec("ANGLE_MAX", 3000, I16, 1000, 8000, "cdeg, maximum lean angle"),
    ParamSpec("ATC_RAT_RLL_P", 0.135, R, 0.0, 1.0, "roll rate P: mixer units per rad/s"),
    ParamSpec("ATC_RAT_RLL_I", 0.135, R, 0.0, 2.0, "roll rate I: mixer units per rad"),
    ParamSpec("ATC_RAT_RLL_D", 0.0036, R, 0.0, 0.05, "roll rate D: mixer units per rad/s²"),
    ParamSpec("ATC_RAT_RLL_IMAX", 0.5, R, 0.0, 1.0, "roll rate integrator limit, mixer units"),
    ParamSpec("ATC_RAT_PIT_P", 0.135, R, 0.0, 1.0, "pitch rate P: mixer units per rad/s"),
    ParamSpec("ATC_RAT_PIT_I", 0.135, R, 0.0, 2.0, "pitch rate I: mixer units per rad"),
    ParamSpec("ATC_RAT_PIT_D", 0.0036, R, 0.0, 0.05, "pitch rate D: mixer units per rad/s²"),
    ParamSpec("ATC_RAT_PIT_IMAX", 0.5, R, 0.0, 1.0, "pitch rate integrator limit, mixer units"),
    ParamSpec("ATC_RAT_YAW_P", 1.2, R, 0.0, 5.0, "yaw rate P: mixer units per rad/s"),
    ParamSpec("ATC_RAT_YAW_I", 0.5, R, 0.0, 5.0, "yaw rate I: mixer units per rad"),
    ParamSpec("ATC_RAT_YAW_IMAX", 0.5, R, 0.0, 1.0, "yaw rate integrator limit, mixer units"),
    ParamSpec("ATC_ANG_RLL_P", 4.5, R, 0.0, 12.0, "roll angle P: rad/s per rad"),
    ParamSpec("ATC_ANG_PIT_P", 4.5, R, 0.0, 12.0, "pitch angle P: rad/s per rad"),
    ParamSpec("ATC_ANG_YAW_P", 2.5, R, 0.0, 12.0, "yaw angle P: rad/s per rad"),
    ParamSpec("ATC_SLEW_YAW", 6000, R, 500, 18000, "cdeg/s, fastest commanded yaw rate"),
    ParamSpec("ATC_RATE_FF_ENAB", 1, I8, 0, 1, "shape the attitude target, feed its rate forward"),
    ParamSpec("ATC_INPUT_TC", 0.15, R, 0.0, 1.0, "s, time constant of the shaped attitude target"),
    ParamSpec("ATC_ACCEL_R_MAX", 110000, R, 0, 180000, "cdeg/s², shaped roll acceleration"),
    ParamSpec("ATC_ACCEL_P_MAX", 110000, R, 0, 180000, "cdeg/s², shaped pitch acceleration"),
    ParamSpec("PSC_POSXY_P", 1.0, R, 0.0, 5.0, "horizontal position P: m/s per m"),
    ParamSpec("PSC_VELXY_P", 2.0, R, 0.0, 10.0, "horizontal velocity P: m/s² per m/s"),
    ParamSpec("PSC_VELXY_I", 1.0, R, 0.0, 10.0, "horizontal velocity I: m/s² per m"),
    ParamSpec("PSC_VELXY_D", 0.5, R, 0.0, 2.0, "horizontal velocity D: m/s² per m/s²"),
    ParamSpec("PSC_VELXY_FLTE", 5.0, R, 0.0, 100.0, "Hz, velocity error filter (0: none)"),
    ParamSpec("PSC_VELXY_FLTD", 5.0, R, 0.0, 100.0, "Hz, velocity error derivative filter"),
    ParamSpec("PSC_VELXY_IMAX", 1000, R, 0, 4500, "cm/s², horizontal velocity integrator limit"),
    ParamSpec("PSC_POSZ_P", 1.0, R, 0.0, 5.0, "vertical position P: m/s per m"),
    ParamSpec("PSC_VELZ_P", 5.0, R, 0.0, 15.0, "vertical velocity P: m/s² per m/s"),
    ParamSpec("PSC_VELZ_I", 1.0, R, 0.0, 10.0, "vertical velocity I: m/s² per m"),
    ParamSpec("PSC_JERK_XY", 5.0, R, 1.0, 20.0, "m/s³, jerk limit of shaped horizontal targets"),
    ParamSpec("PSC_JERK_Z", 5.0, R, 1.0, 50.0, "m/s³, jerk limit of shaped vertical targets"),
    ParamSpec("WPNAV_SPEED", 1000, R, 20, 2000, "cm/s, horizontal speed to position targets"),
    ParamSpec("WPNAV_SPEED_UP", 250, R, 10, 1000, "cm/s, climb speed"),
    ParamSpec("WPNAV_SPEED_DN", 150, R, 10, 500, "cm/s, descent speed"),
    ParamSpec("WPNAV_ACCEL", 250, R, 50, 500, "cm/s², horizontal acceleration"),
    ParamSpec("WPNAV_ACCEL_Z", 100, R, 50, 500, "cm/s², vertical acceleration"),
    ParamSpec("WPNAV_JERK", 1.0, R, 1.0, 20.0, "m/s³, jerk of the S-curve legs between waypoints"),
    ParamSpec("WPNAV_RADIUS", 200, R, 5, 1000, "cm, how close a waypoint (or its corner) is met"),
    ParamSpec(
        "WP_YAW_BEHAVIOR",
        2,
        I8,
        0,
        3,
        "heading when none is commanded: 0 hold, 1 face the travel, 2 so but not in RTL, "
        "3 face the velocity",
    ),
    ParamSpec("LAND_SPEED", 50, I16, 30, 200, "cm/s, final descent speed"),
    ParamSpec(
        "LAND_SPEED_HIGH", 0, I16, 0, 500, "cm/s, descent speed above 10 m (0: WPNAV_SPEED_DN)"
    ),
    ParamSpec("LAND_ALT_LOW", 1000, I16, 100, 10000, "cm, height where LAND slows down"),
    ParamSpec("RTL_ALT", 1500, I32, 200, 300000, "cm, return altitude above home"),
    ParamSpec("RTL_ALT_FINAL", 0, I32, 0, 1000, "cm, final altitude (0: land)"),
    ParamSpec("RTL_SPEED", 0, I16, 0, 2000, "cm/s, return speed (0: WPNAV_SPEED)"),
    ParamSpec("RTL_LOIT_TIME", 5000, I32, 0, 60000, "ms hovering above home before descending"),
    ParamSpec(
        "GUID_TIMEOUT", 3.0, R, 0.1, 5.0, "s without a velocity/accel setpoint before braking"
    ),
    ParamSpec("FS_GCS_ENABLE", 0, I8, 0, 5, "GCS failsafe: 0 off, 1 RTL, 5 LAND"),
    ParamSpec(
        "FS_GCS_TIMEOUT", 5.0, R, 2.0, 120.0, "s without a GCS heartbeat before the failsafe"
    ),
    ParamSpec("BATT_CAPACITY", 10000, I32, 100, 100000, "mAh, battery capacity"),
    # A 4S pack's thresholds (ArduCopter's 10.5 V default is a 3S pack's). The actions, the
    # capacity thresholds and the timer are ArduCopter 4.6.3's defaults: it warns and does
    # nothing else until the user sets an action (docs/arducopter-4.6.3-probe.md).
    ParamSpec("BATT_LOW_VOLT", 14.0, R, 0.0, 30.0, "V, low-battery failsafe voltage"),
    ParamSpec("BATT_CRT_VOLT", 13.4, R, 0.0, 30.0, "V, critical-battery failsafe voltage"),
    ParamSpec("BATT_LOW_TIMER", 10, I8, 0, 120, "s a low voltage must last before the failsafe"),
    ParamSpec("BATT_LOW_MAH", 0, R, 0, 100000, "mAh remaining for the low failsafe (0: off)"),
    ParamSpec("BATT_CRT_MAH", 0, R, 0, 100000, "mAh remaining for the critical failsafe (0: off)"),
    ParamSpec("BATT_FS_LOW_ACT", 0, I8, 0, 2, "low-battery action: 0 none, 1 LAND, 2 RTL"),
    ParamSpec("BATT_FS_CRT_ACT", 0, I8, 0, 2, "critical-battery action: 0 none, 1 LAND, 2 RTL"),
    ParamSpec("FS_CRASH_CHECK", 1, I8, 0, 1, "crash check: 0 off, 1 disarm on a crash"),
    ParamSpec(
        "RNGFND1_TYPE", 0, I8, 0, 100, "downward rangefinder: 0 none, else simulated (SITL 100)"
    ),
    ParamSpec("RNGFND1_MIN_CM", 20, I16, 0, 10000, "cm, the rangefinder's shortest reading"),
    ParamSpec("RNGFND1_MAX_CM", 700, I16, 50, 10000, "cm, the rangefinder's longest reading"),
    ParamSpec("RNGFND1_ORIENT", 25, I8, 25, 25, "rangefinder orientation: 25 = down"),
    ParamSpec("FENCE_ENABLE", 0, I8, 0, 1, "geofence on"),
    ParamSpec("FENCE_TYPE", 7, I8, 0, 7, "bitmask: 1 max altitude, 2 circle, 4 polygon"),
    ParamSpec("FENCE_ACTION", 1, I8, 0, 4, "breach: 0 report, 1 RTL, 2 LAND, 3 RTL, 4 BRAKE"),
    ParamSpec("FENCE_ALT_MAX", 100.0, R, 10.0, 1000.0, "m above home, altitude fence"),
    ParamSpec("FENCE_RADIUS", 150.0, R, 30.0, 10000.0, "m from home, circular fence"),
    ParamSpec("FENCE_MARGIN", 2.0, R, 1.0, 10.0, "m, distance kept from the fence"),
    ParamSpec("SIM_WIND_SPD", 0.0, R, 0.0, 30.0, "m/s, simulated mean wind"),
    ParamSpec("SIM_WIND_DIR", 0.0, R, 0.0, 360.0, "deg, direction the simulated wind blows from"),
    ParamSpec("SIM_WIND_TURB", 0.0, R, 0.0, 10.0, "m/s, simulated gust strength (1-sigma)"),
)


class ParamError(ValueError):
    """A parameter set was refused; the message says why."""


class ParamStore:
    """The vehicle's parameter values, in the definition order (that is the MAVLink index)."""

    def __init__(self, specs: tuple[ParamSpec, ...] = PARAMS) -> None:
        self._specs = {s.name: s for s in specs}
        self._order = [s.name for s in specs]
        self._values = {s.name: float(s.default) for s in specs}
        self._listeners: list[Callable[[str, float], None]] = []

    def __len__(self) -> int:
        return len(self._order)

    def __iter__(self) -> Iterator[str]:
        return iter(self._order)

    def __contains__(self, name: object) -> bool:
        return name in self._values

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def spec(self, name: str) -> ParamSpec:
        return self._specs[name]

    def index(self, name: str) -> int:
        return self._order.index(name)

    def name_at(self, index: int) -> str | None:
        return self._order[index] if 0 <= index < len(self._order) else None

    def on_change(self, listener: Callable[[str, float], None]) -> None:
        self._listeners.append(listener)

    def set(self, name: str, value: float) -> float:
        """Set a value (integers rounded to their type); raises ParamError with the reason."""
        spec = self._specs.get(name)
        if spec is None:
            raise ParamError(f"unknown parameter {name}")
        if not math.isfinite(value):
            raise ParamError(f"{name}: {value} is not a number")
        if spec.ptype is not ParamType.REAL32:
            value = float(round(value))
        if not spec.low <= value <= spec.high:
            raise ParamError(f"{name}: {value:g} outside [{spec.low:g}, {spec.high:g}]")
        self._values[name] = value
        for listener in self._listeners:
            listener(name, value)
        return value
