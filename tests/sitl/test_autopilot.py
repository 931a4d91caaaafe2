"""The autopilot through the Vehicle (no MAVLink): arming, modes, GUIDED, landing, failsafes.

Everything is on the simulation clock: the vehicle is ticked, never waited for.
"""

import math
from collections.abc import Callable

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from avalanche import Geodetic, TerrainPlane
from sitl.autopilot import auto, guided
from sitl.autopilot.auto import MissionItem
from sitl.autopilot.modes import CommandResult, LandedState, Mode, Severity
from sitl.autopilot.params import PARAMS, ParamError, ParamStore, ParamType
from sitl.telemetry import Telemetry
from sitl.vehicle import GPS_FIX_AFTER_S, Vehicle

HOME_ALT_M = 2600.0


def vehicle(seed: int = 1, ground_slope: tuple[float, float] = (0.0, 0.0), **params: float):
    store = ParamStore()
    for name, value in params.items():
        store.set(name, value)
    return Vehicle(
        terrain=TerrainPlane(HOME_ALT_M, *ground_slope),
        home_alt_m=HOME_ALT_M,
        rng=np.random.default_rng(seed),
        params=store,
    )


def texts(v: Vehicle) -> list[str]:
    return [t for _, t in v.autopilot.messages]


def run_until(v: Vehicle, cond: Callable[[Vehicle], bool], timeout_s: float) -> float:
    """Tick until ``cond`` holds; the sim time it took (fails after ``timeout_s`` sim s)."""
    t0 = v.time_s
    while not cond(v):
        assert v.time_s - t0 < timeout_s, f"not within {timeout_s} sim s"
        v.tick()
    return v.time_s - t0


def height(v: Vehicle) -> float:
    s = v.state
    return v.ground_down_m(s.pos_n_m, s.pos_e_m) - s.pos_d_m


def speed(v: Vehicle) -> float:
    return math.hypot(*v.state.vel_ned_m_s)


def ready(v: Vehicle) -> Vehicle:
    v.run_for(GPS_FIX_AFTER_S + 0.1)
    return v


def airborne(v: Vehicle, alt_m: float = 10.0) -> Vehicle:
    """Fix, GUIDED, arm, take off to ``alt_m`` and settle there."""
    ready(v)
    ap = v.autopilot
    assert ap.set_mode(Mode.GUIDED, v.time_s).ok
    assert ap.arm(v.time_s).ok
    assert ap.takeoff(alt_m, v.time_s).ok
    run_until(v, lambda v: abs(height(v) - alt_m) < 0.05 and speed(v) < 0.05, 30.0)
    return v


def send(v: Vehicle, mask: int, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0)):
    est = v.estimate
    target = guided.decode_local(
        type_mask=mask,
        frame=guided.Frame.LOCAL_NED,
        pos=pos,
        vel=vel,
        acc=acc,
        yaw=0.0,
        yaw_rate=0.0,
        current_pos_ned_m=est.pos_ned_m,
        current_yaw_rad=est.yaw_rad,
    )
    return v.autopilot.set_guided_target(target, v.time_s)


def stream(v: Vehicle, seconds: float, mask: int, **target) -> None:
    """A companion streaming the same setpoint at 50 Hz for ``seconds``."""
    for k in range(v.clock.ticks(seconds)):
        if k % 8 == 0:
            send(v, mask, **target)
        v.tick()


def landed_disarmed(v: Vehicle) -> bool:
    return not v.autopilot.armed


# --- arming -----------------------------------------------------------------------------------


def test_arming_before_gps_fix_names_the_check() -> None:
    v = vehicle()
    v.run_for(GPS_FIX_AFTER_S - 0.5)
    out = v.autopilot.arm(v.time_s)
    assert out.result is CommandResult.DENIED
    assert out.text is not None and out.text.startswith("PreArm: GPS")
    assert (Severity.CRITICAL, out.text) in v.autopilot.messages
    assert not v.autopilot.armed
    # Once the fix is there, the same request succeeds.
    v.run_for(1.0)
    assert v.autopilot.arm(v.time_s).ok
    assert "Arming motors" in texts(v)


@pytest.mark.parametrize("mode", [Mode.LAND, Mode.RTL])
def test_arming_in_land_or_rtl_is_refused(mode: Mode) -> None:
    v = ready(vehicle())
    ap = v.autopilot
    assert ap.set_mode(mode, v.time_s).ok
    out = ap.arm(v.time_s)
    assert (out.result, out.text) == (CommandResult.DENIED, "Arm: Mode not armable")
    assert "Arm: Mode not armable" in texts(v)
    # Even a forced arm: the mode cannot fly from the ground.
    assert not ap.arm(v.time_s, force=True).ok


@pytest.mark.parametrize("low_volt", [16.9, 17.0, 25.0])
def test_arming_with_a_low_battery_names_the_check(low_volt: float) -> None:
    v = ready(vehicle(BATT_LOW_VOLT=low_volt))
    out = v.autopilot.arm(v.time_s)
    assert out.result is CommandResult.DENIED
    assert out.text == "PreArm: Battery 1 below minimum arming voltage (16.8 V)"
    # A forced arm (MAVLink param2 = 2989) skips the checks, as ArduCopter's.
    assert v.autopilot.arm(v.time_s, force=True).ok


def test_arming_outside_the_polygon_fence_is_refused() -> None:
    v = ready(vehicle(FENCE_ENABLE=1))
    v.autopilot.fence_polygon_ne_m = ((50.0, 50.0), (50.0, 100.0), (100.0, 100.0), (100.0, 50.0))
    out = v.autopilot.arm(v.time_s)
    assert out.text == "PreArm: Vehicle outside polygon fence"
    v.autopilot.fence_polygon_ne_m = ((-50.0, -50.0), (-50.0, 50.0), (50.0, 50.0), (50.0, -50.0))
    assert v.autopilot.arm(v.time_s).ok


def test_arming_check_zero_skips_the_checks() -> None:
    v = vehicle(ARMING_CHECK=0)
    v.run_for(0.5)
    assert v.autopilot.arm(v.time_s).ok


def _prearm_bits(v: Vehicle) -> tuple[bool, bool, bool]:
    """SYS_STATUS's pre-arm bit: present, enabled, healthy."""
    msg = Telemetry(v, Geodetic(47.0, 11.0, HOME_ALT_M), 0).sys_status()
    bit = mavlink.MAV_SYS_STATUS_PREARM_CHECK
    return tuple(  # type: ignore[return-value]
        bool(mask & bit)
        for mask in (
            msg.onboard_control_sensors_present,
            msg.onboard_control_sensors_enabled,
            msg.onboard_control_sensors_health,
        )
    )


def test_sys_status_says_when_the_pre_arm_checks_pass() -> None:
    """As ArduCopter 4.6.3 (seen on its SITL: present and enabled from boot, healthy once its
    checks pass): MAVSDK's is_armable and QGroundControl's Ready To Fly read this bit, and
    the SITL had never set it, so a ground station saw a vehicle that would never arm."""
    v = vehicle()
    v.run_for(GPS_FIX_AFTER_S - 0.5)
    assert _prearm_bits(v) == (True, True, False)  # no 3D fix yet
    v.run_for(1.0)
    assert _prearm_bits(v) == (True, True, True)
    assert v.autopilot.arm(v.time_s).ok
    assert _prearm_bits(v) == (True, True, True)
    unchecked = vehicle(ARMING_CHECK=0)
    unchecked.run_for(0.5)
    assert _prearm_bits(unchecked) == (True, False, False)  # no verdict to give


@pytest.mark.parametrize("slope", [(0.0, 0.0), (0.3, -0.2)])
def test_arming_sets_home_where_the_vehicle_stands(slope: tuple[float, float]) -> None:
    v = ready(vehicle(ground_slope=slope))
    assert v.autopilot.arm(v.time_s).ok
    assert v.autopilot.home_ned_m == pytest.approx(v.state.pos_ned_m, abs=1e-9)


# --- modes and take-off -----------------------------------------------------------------------


def test_takeoff_only_when_armed_in_guided() -> None:
    v = ready(vehicle())
    ap = v.autopilot
    # GUIDED, disarmed.
    assert ap.set_mode(Mode.GUIDED, v.time_s).ok
    out = ap.takeoff(10.0, v.time_s)
    assert (out.result, out.text) == (CommandResult.DENIED, "Takeoff: vehicle not armed")
    # Armed, but not in GUIDED.
    assert ap.set_mode(Mode.STABILIZE, v.time_s).ok
    assert ap.arm(v.time_s).ok
    out = ap.takeoff(10.0, v.time_s)
    assert (out.result, out.text) == (CommandResult.DENIED, "Takeoff: only in GUIDED")
    v.run_for(2.0)
    assert height(v) == 0.0
    # Armed in GUIDED: up it goes.
    assert ap.set_mode(Mode.GUIDED, v.time_s).ok
    assert ap.takeoff(10.0, v.time_s).ok
    # On the ground through the spool-up and the throttle ramp, as ArduCopter reports it.
    assert ap.landed_state is LandedState.ON_GROUND
    run_until(v, lambda v: ap.landed_state is LandedState.TAKEOFF, 5.0)
    t = run_until(v, lambda v: abs(height(v) - 10.0) < 0.5, 20.0)
    assert t < 10.0
    run_until(v, lambda v: ap.landed_state is LandedState.IN_AIR, 5.0)
    out = ap.takeoff(20.0, v.time_s)
    assert out.text == "Takeoff: already flying"


@pytest.mark.parametrize("alt_m", [math.nan, math.inf, 0.0, 0.2, -5.0, 5000.0])
def test_takeoff_to_an_absurd_altitude_is_refused(alt_m: float) -> None:
    v = ready(vehicle())
    ap = v.autopilot
    assert ap.set_mode(Mode.GUIDED, v.time_s).ok
    assert ap.arm(v.time_s).ok
    out = ap.takeoff(alt_m, v.time_s)
    assert out.result is CommandResult.DENIED
    assert out.text is not None and "rejected" in out.text


@pytest.mark.parametrize("alt_m", [2.0, 10.0, 25.0])
def test_takeoff_reaches_the_altitude_and_holds(alt_m: float) -> None:
    v = airborne(vehicle(), alt_m)
    s0 = v.state
    v.run_for(5.0)
    assert abs(height(v) - alt_m) < 0.05
    assert math.dist(v.state.pos_ned_m[:2], s0.pos_ned_m[:2]) < 0.02
    assert v.autopilot.landed_state is LandedState.IN_AIR


@pytest.mark.parametrize(
    ("mode", "result", "reason"),
    [
        (99, CommandResult.UNSUPPORTED, "Mode change failed: unknown mode 99"),
        (-1, CommandResult.UNSUPPORTED, "Mode change failed: unknown mode -1"),
        (Mode.CIRCLE, CommandResult.DENIED, "Mode change failed: CIRCLE not available"),
        (Mode.ACRO, CommandResult.DENIED, "Mode change failed: ACRO not available"),
    ],
)
def test_unknown_or_unimplemented_mode_is_refused(
    mode: int, result: CommandResult, reason: str
) -> None:
    v = ready(vehicle())
    out = v.autopilot.set_mode(mode, v.time_s)
    assert (out.result, out.text) == (result, reason)
    assert reason in texts(v)
    assert v.autopilot.mode is Mode.STABILIZE


@pytest.mark.parametrize("mode", [Mode.GUIDED, Mode.LOITER, Mode.RTL, Mode.BRAKE])
def test_position_modes_need_a_gps_fix(mode: Mode) -> None:
    v = vehicle()
    v.run_for(0.5)
    out = v.autopilot.set_mode(mode, v.time_s)
    assert out.text == f"Mode change failed: {mode.name} requires position"
    v.run_for(GPS_FIX_AFTER_S)
    assert v.autopilot.set_mode(mode, v.time_s).ok


def test_disarm_in_flight_is_refused_unless_forced() -> None:
    v = airborne(vehicle())
    out = v.autopilot.disarm(v.time_s)
    assert out.text == "Disarm: vehicle is flying"
    assert v.autopilot.armed
    assert v.autopilot.disarm(v.time_s, force=True).ok
    v.run_for(0.2)
    out = v.autopilot.arm(v.time_s)  # falling
    assert out.text == "PreArm: Vehicle is not on the ground"
    run_until(v, lambda v: height(v) == 0.0, 5.0)  # it falls


def test_setpoints_are_ignored_outside_guided() -> None:
    v = airborne(vehicle())
    assert v.autopilot.set_mode(Mode.LOITER, v.time_s).ok
    assert not send(v, 3576, pos=(20.0, 0.0, -10.0))
    v.run_for(10.0)
    assert math.hypot(v.state.pos_n_m, v.state.pos_e_m) < 0.05


# --- GUIDED timeouts --------------------------------------------------------------------------


@pytest.mark.parametrize("timeout_s", [1.0, 3.0])
@pytest.mark.parametrize(
    ("mask", "target"),
    [
        (3527, {"vel": (3.0, 0.0, 0.0)}),
        (3527, {"vel": (0.0, -2.0, -0.5)}),
        (3135, {"acc": (0.5, 0.0, 0.0)}),
    ],
)
def test_guid_timeout_brakes_and_holds_when_a_stream_stops(
    timeout_s: float, mask: int, target: dict
) -> None:
    v = airborne(vehicle(GUID_TIMEOUT=timeout_s))
    stream(v, 4.0, mask, **target)
    moving = speed(v)
    assert moving > 1.0
    # The last setpoint holds until the timeout...
    v.run_for(timeout_s - 0.1)
    assert speed(v) >= 0.9 * moving
    assert "Guided: setpoint timeout, braking" not in texts(v)
    # ...then the vehicle brakes, announces it, stops and holds where it stopped.
    v.run_for(0.2)
    assert "Guided: setpoint timeout, braking" in texts(v)
    run_until(v, lambda v: speed(v) < 0.1, 5.0)
    stopped = v.state.pos_ned_m
    v.run_for(5.0)
    assert math.dist(v.state.pos_ned_m, stopped) < 0.15
    assert speed(v) < 0.05


def test_position_and_velocity_target_times_out_into_a_hold() -> None:
    """As ArduCopter: the position target runs on with the last velocity until the timeout,
    then stays where it got to; the vehicle brakes, comes back to it and holds there."""
    v = airborne(vehicle())
    # A companion's trajectory stream: position moving east at 2 m/s, then silence.
    t0 = v.time_s
    last_e = 0.0
    for k in range(v.clock.ticks(5.0)):
        if k % 8 == 0:
            last_e = 2.0 * (v.time_s - t0)
            send(v, 3520, pos=(0.0, last_e, -10.0), vel=(0.0, 2.0, 0.0))
        v.tick()
    assert v.state.vel_e_m_s == pytest.approx(2.0, abs=0.05)
    v.run_for(2.9)
    assert v.state.vel_e_m_s == pytest.approx(2.0, abs=0.05)
    v.run_for(0.2)
    assert "Guided: setpoint timeout, braking" in texts(v)
    hold = (0.0, last_e + 2.0 * 3.0, -10.0)  # where the target had run on to
    v.run_for(10.0)
    assert math.dist(v.state.pos_ned_m, hold) < 0.2
    held = v.state.pos_ned_m
    v.run_for(5.0)
    assert math.dist(v.state.pos_ned_m, held) < 0.02
    assert speed(v) < 0.02


@pytest.mark.parametrize("wpnav_cm_s", [1000, 500])
def test_one_setpoint_99999_m_away_is_flown_to_at_wpnav_speed_not_away(wpnav_cm_s: int) -> None:
    """The fly-away of the old controller (41.6 m/s after 20 s, still accelerating): now, as
    ArduCopter 4.6.3 (measured: top 10.17 m/s at WPNAV_SPEED 1000 on the same command), the
    reference chases the far target at WPNAV_SPEED and the vehicle follows it. Measured here:
    10.26 and 5.11 m/s at the top. The overshoot is the velocity integrator's, which builds up
    the cruise's drag (4.7 m/s² at 10 m/s, ArduPilot's SITL frame's) while the vehicle lags the
    reference, and unwinds as it catches up; with the old linear drag it was under 1.5 %."""
    v = airborne(vehicle(WPNAV_SPEED=wpnav_cm_s))
    assert send(v, 3072, pos=(99_999.0, 0.0, -10.0))
    limit = wpnav_cm_s / 100.0
    speeds = []
    for _ in range(v.clock.ticks(60.0)):
        v.tick()
        speeds.append(math.hypot(v.state.vel_n_m_s, v.state.vel_e_m_s))
    top = max(speeds)
    assert limit * 0.99 <= top <= limit * 1.03  # within 3 % (ArduCopter's own: 1.7 %)
    assert speeds[-1] == pytest.approx(limit, rel=0.01)  # still on its way, at the limit
    assert abs(v.state.pos_d_m + 10.0) < 0.1  # at the height it was told


@pytest.mark.parametrize("goal", [(20.0, 0.0, -10.0), (-15.0, 25.0, -18.0)])
def test_a_position_target_has_no_timeout(goal: tuple[float, float, float]) -> None:
    v = airborne(vehicle())
    assert send(v, 3576, pos=goal)
    v.run_for(40.0)
    assert math.dist(v.state.pos_ned_m, goal) < 0.05
    assert speed(v) < 0.02
    assert "Guided: setpoint timeout, braking" not in texts(v)


def test_wpnav_speed_limits_the_flight_to_a_position() -> None:
    v = airborne(vehicle(WPNAV_SPEED=400))
    send(v, 3576, pos=(60.0, 0.0, -10.0))
    top = 0.0
    for _ in range(v.clock.ticks(25.0)):
        v.tick()
        top = max(top, math.hypot(v.state.vel_n_m_s, v.state.vel_e_m_s))
    assert 3.8 < top < 4.1
    assert math.dist(v.state.pos_ned_m, (60.0, 0.0, -10.0)) < 0.1


@pytest.mark.parametrize(
    ("speed_type", "goal", "axis", "expected"),
    [
        (0.0, (40.0, 0.0, -10.0), "horizontal", 2.0),  # 0 (airspeed) and 1: the ground speed
        (1.0, (40.0, 0.0, -10.0), "horizontal", 2.0),
        (2.0, (0.0, 0.0, -20.0), "up", 1.0),
        (3.0, (0.0, 0.0, -4.0), "down", 0.5),
    ],
)
def test_do_change_speed_sets_the_speed_its_type_names(
    speed_type: float, goal: tuple[float, float, float], axis: str, expected: float
) -> None:
    """As ArduCopter: param1 above 2.9 the descent speed, above 1.9 the climb speed, else the
    horizontal speed."""
    v = airborne(vehicle())
    assert v.autopilot.change_speed(speed_type, expected).ok
    send(v, 3576, pos=goal)
    top = {"horizontal": 0.0, "up": 0.0, "down": 0.0}
    for _ in range(v.clock.ticks(40.0)):
        v.tick()
        vn, ve, vd = v.state.vel_ned_m_s
        top = {
            "horizontal": max(top["horizontal"], math.hypot(vn, ve)),
            "up": max(top["up"], -vd),
            "down": max(top["down"], vd),
        }
    assert expected * 0.9 < top[axis] < expected * 1.05
    assert math.dist(v.state.pos_ned_m, goal) < 0.2


@pytest.mark.parametrize(
    ("speed_type", "speed"),
    [(0.0, 0.0), (1.0, -2.0), (2.0, math.nan), (math.nan, 3.0), (3.0, 50.0), (0.0, 99.0)],
)
def test_do_change_speed_refuses_what_is_not_a_speed(speed_type: float, speed: float) -> None:
    v = airborne(vehicle())
    out = v.autopilot.change_speed(speed_type, speed)
    assert not out.ok
    assert out.text is not None and "Change speed" in out.text


# --- landing ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("alt_m", "slope"), [(3.0, (0.0, 0.0)), (15.0, (0.0, 0.0)), (8.0, (0.2, 0.1))]
)
def test_land_ends_disarmed_on_the_ground(alt_m: float, slope: tuple[float, float]) -> None:
    v = airborne(vehicle(ground_slope=slope), alt_m)
    ap = v.autopilot
    start = v.state.pos_ned_m
    assert ap.set_mode(Mode.LAND, v.time_s).ok
    descent = []
    for _ in range(v.clock.ticks(2.0)):
        v.tick()
    assert ap.landed_state is LandedState.LANDING
    while ap.armed:
        assert v.time_s < 120.0
        v.tick()
        descent.append((height(v), v.state.vel_d_m_s))
    assert height(v) == pytest.approx(0.0, abs=1e-9)
    assert ap.landed_state is LandedState.ON_GROUND
    assert texts(v)[-2:] == ["Land complete", "Disarming motors: landed"]
    (hit,) = [t for t in texts(v) if t.startswith("SIM Hit ground at ")]
    assert 0.3 < float(hit.split()[-2]) < 0.6  # LAND_SPEED: no crash
    assert not v.wrecked
    assert math.dist(v.state.pos_ned_m[:2], start[:2]) < 0.1
    # Above LAND_ALT_LOW (10 m) at WPNAV_SPEED_DN, below at LAND_SPEED.
    high = [vd for h, vd in descent if h > 11.0]
    low = [vd for h, vd in descent if 0.5 < h < 9.0]
    if high:
        assert max(high) == pytest.approx(1.5, abs=0.05)
    assert np.median(low) == pytest.approx(0.5, abs=0.03)


@pytest.mark.parametrize(("rangefinder", "fast_m_s"), [(False, 1.5), (True, 0.5)])
def test_land_slows_by_the_rangefinder_else_by_the_height_above_home(
    rangefinder: bool, fast_m_s: float
) -> None:
    """Uphill of home, 15 m above home is 7 m above the snow. Without a rangefinder (and no
    terrain database) ArduCopter takes the Earth as flat: above LAND_ALT_LOW (10 m) above
    home it descends at WPNAV_SPEED_DN, down to 2 m above the snow. A rangefinder in range
    says 7 m: LAND_SPEED from the start."""
    params = {"RNGFND1_TYPE": 100, "RNGFND1_MAX_CM": 4000} if rangefinder else {}
    v = airborne(vehicle(ground_slope=(0.2, 0.0), **params), 15.0)
    assert send(v, 3576, pos=(40.0, 0.0, -15.0))
    run_until(v, lambda v: abs(v.state.pos_n_m - 40.0) < 0.1 and speed(v) < 0.05, 60.0)
    assert height(v) == pytest.approx(7.0, abs=0.1)
    assert v.autopilot.set_mode(Mode.LAND, v.time_s).ok
    descent = []
    while v.autopilot.armed:
        assert v.time_s < 200.0
        v.tick()
        descent.append((height(v), v.state.vel_d_m_s))
    assert np.median([vd for h, vd in descent if 3.0 < h < 5.0]) == pytest.approx(
        fast_m_s, abs=0.05
    )
    assert not v.wrecked


def test_the_rangefinder_reads_along_the_body_to_the_snow() -> None:
    v = airborne(vehicle(ground_slope=(0.2, 0.0), RNGFND1_TYPE=100), 5.0)
    # Level over a 0.2 slope, the beam (straight down) meets the snow at the height itself.
    assert v.rangefinder_m() == pytest.approx(height(v), abs=1e-9)
    v.params.set("RNGFND1_TYPE", 0)
    assert v.rangefinder_m() is None


# --- crashes ----------------------------------------------------------------------------------


def test_a_fall_onto_the_snow_is_a_crash_and_the_autopilot_disarms() -> None:
    """STABILIZE with no pilot is throttle at zero: from 10 m it falls at about 13 m/s. The
    wreck lies on its side; ArduCopter's crash check disarms 2 s later, with its message."""
    v = airborne(vehicle())
    ap = v.autopilot
    assert ap.set_mode(Mode.STABILIZE, v.time_s).ok
    run_until(v, lambda v: v.wrecked, 5.0)
    (hit,) = [t for t in texts(v) if t.startswith("SIM Hit ground at ")]
    assert float(hit.split()[-2]) > 8.0
    impact_s = v.time_s
    run_until(v, lambda v: not ap.armed, 5.0)
    assert 2.0 <= v.time_s - impact_s <= 2.2
    crash = [t for t in texts(v) if t.startswith("Crash: Disarming: AngErr=")]
    assert crash and ">30, Accel=" in crash[0]
    assert (Severity.EMERGENCY, crash[0]) in ap.messages
    # Never "landed": on its side it is not, and a wreck does not get up again.
    assert "Land complete" not in texts(v)
    v.run_for(0.1)
    assert ap.landed_state is LandedState.ON_GROUND
    before = v.state
    assert ap.set_mode(Mode.GUIDED, v.time_s).ok
    out = ap.arm(v.time_s)
    assert (out.result, out.text) == (CommandResult.DENIED, "Arm: Leaning")
    v.run_for(3.0)
    assert v.state.pos_ned_m == before.pos_ned_m


@pytest.mark.parametrize("speed_m_s", [2.0, 5.0])
def test_flying_into_the_snow_wrecks_the_vehicle_above_the_impact_limit(speed_m_s: float) -> None:
    v = airborne(vehicle(WPNAV_SPEED_DN=500), 20.0)
    while height(v) > 1e-9:
        assert v.time_s < 200.0
        stream(v, 0.16, 3527, vel=(0.0, 0.0, speed_m_s))
    stream(v, 3.0, 3527, vel=(0.0, 0.0, speed_m_s))
    assert v.wrecked is (speed_m_s > 3.0)
    assert v.autopilot.armed is (speed_m_s <= 3.0)


@pytest.mark.parametrize(
    ("rtl_alt_cm", "start_alt_m", "start_ne"),
    [(1500, 10.0, (40.0, 30.0)), (2500, 10.0, (-30.0, 10.0)), (1500, 22.0, (25.0, -25.0))],
)
def test_rtl_climbs_returns_home_and_lands(
    rtl_alt_cm: int, start_alt_m: float, start_ne: tuple[float, float]
) -> None:
    v = airborne(vehicle(RTL_ALT=rtl_alt_cm), start_alt_m)
    ap = v.autopilot
    send(v, 3576, pos=(*start_ne, -start_alt_m))
    run_until(v, lambda v: math.dist(v.state.pos_ned_m[:2], start_ne) < 0.1 and speed(v) < 0.1, 30)
    assert ap.set_mode(Mode.RTL, v.time_s).ok
    return_alt = max(rtl_alt_cm / 100.0, start_alt_m)
    far = math.hypot(*start_ne)
    track = []
    while ap.armed:
        assert v.time_s < 200.0
        v.tick()
        track.append((math.hypot(v.state.pos_n_m, v.state.pos_e_m), height(v)))
    dist = np.array([d for d, _ in track])
    alt = np.array([h for _, h in track])
    # It climbs (never descends) before it comes home: at RTL_ALT once it has moved 2 m.
    homing = np.argmax(dist < far - 2.0)
    assert alt[homing] > return_alt - 1.0
    assert np.all(np.diff(alt[:homing]) > -0.01)
    assert alt.max() < return_alt + 0.3
    # The return is flown at that altitude once past the corner the climb turns into
    # (ArduCopter's climb_start: the return is the climb's next waypoint, within
    # WPNAV_RADIUS), then it lands at home and disarms.
    cruise = alt[np.argmax(dist < far - 5.0) : np.argmax(dist < 2.0)]
    assert np.all(np.abs(cruise - return_alt) < 0.5)
    assert dist[-1] < 0.5
    assert height(v) == pytest.approx(0.0, abs=1e-9)
    assert texts(v)[-2:] == ["Land complete", "Disarming motors: landed"]


# --- auto-disarm ------------------------------------------------------------------------------


@pytest.mark.parametrize("delay_s", [3, 10])
def test_disarm_delay_disarms_a_vehicle_that_never_took_off(delay_s: int) -> None:
    v = ready(vehicle(DISARM_DELAY=delay_s))
    assert v.autopilot.set_mode(Mode.GUIDED, v.time_s).ok
    assert v.autopilot.arm(v.time_s).ok
    v.run_for(delay_s - 0.1)
    assert v.autopilot.armed
    v.run_for(0.2)
    assert not v.autopilot.armed
    assert "Disarming motors: landed, no take-off" in texts(v)


def test_disarm_delay_zero_keeps_it_armed() -> None:
    v = ready(vehicle(DISARM_DELAY=0))
    assert v.autopilot.arm(v.time_s).ok
    v.run_for(30.0)
    assert v.autopilot.armed


def test_disarm_delay_does_not_cut_a_flight() -> None:
    v = airborne(vehicle(DISARM_DELAY=3))
    v.run_for(20.0)
    assert v.autopilot.armed and height(v) > 9.0


# --- failsafes --------------------------------------------------------------------------------


def fly_with_gcs(v: Vehicle, seconds: float, sysid: int = 255, period_s: float = 1.0) -> None:
    """Fly while a ground station's heartbeats arrive every ``period_s``."""
    next_beat = v.time_s
    for _ in range(v.clock.ticks(seconds)):
        if v.time_s >= next_beat:
            v.autopilot.gcs_heartbeat(sysid, v.time_s)
            next_beat += period_s
        v.tick()


@pytest.mark.parametrize(
    ("enable", "timeout_s", "action"),
    [(1, 5.0, Mode.RTL), (1, 10.0, Mode.RTL), (5, 5.0, Mode.LAND)],
)
def test_gcs_failsafe_after_heartbeats_stop(enable: int, timeout_s: float, action: Mode) -> None:
    v = airborne(vehicle(FS_GCS_ENABLE=enable, FS_GCS_TIMEOUT=timeout_s))
    fly_with_gcs(v, 20.0)
    assert v.autopilot.mode is Mode.GUIDED  # heartbeats every second: no failsafe
    last = v.autopilot.last_gcs_heartbeat_s
    assert last is not None
    t = run_until(v, lambda v: v.autopilot.mode is not Mode.GUIDED, 2 * timeout_s)
    assert v.time_s - last == pytest.approx(timeout_s, abs=0.05)
    assert t <= timeout_s
    assert v.autopilot.mode is action
    assert f"GCS Failsafe: {action.name}" in texts(v)
    run_until(v, landed_disarmed, 60.0)
    assert math.hypot(v.state.pos_n_m, v.state.pos_e_m) < 0.5


def test_gcs_failsafe_off_or_other_systems_do_not_trigger_it() -> None:
    v = airborne(vehicle(FS_GCS_ENABLE=0))
    fly_with_gcs(v, 3.0)
    v.run_for(20.0)
    assert v.autopilot.mode is Mode.GUIDED
    # Enabled, but the only heartbeats come from another system (a companion, sysid 1):
    # the failsafe is armed only by SYSID_MYGCS's heartbeats.
    v = airborne(vehicle(FS_GCS_ENABLE=1))
    fly_with_gcs(v, 20.0, sysid=1)
    assert v.autopilot.mode is Mode.GUIDED


@pytest.mark.parametrize(
    ("param", "action_param", "action", "text"),
    [
        ("BATT_LOW_MAH", {"BATT_FS_LOW_ACT": 2}, Mode.RTL, "Battery 1 is low"),
        ("BATT_LOW_MAH", {"BATT_FS_LOW_ACT": 1}, Mode.LAND, "Battery 1 is low"),
        ("BATT_CRT_MAH", {"BATT_FS_CRT_ACT": 1}, Mode.LAND, "Battery 1 is critical"),
        ("BATT_CRT_MAH", {"BATT_FS_CRT_ACT": 2}, Mode.RTL, "Battery 1 is critical"),
    ],
)
def test_low_battery_failsafe(param: str, action_param: dict, action: Mode, text: str) -> None:
    """The failsafe fires when the remaining charge crosses the threshold, then lands."""
    v = airborne(vehicle(**action_param))
    cap = v.params["BATT_CAPACITY"]
    remaining = cap - v.battery.consumed_mah
    v.params.set(param, math.floor(remaining) - 5.0)  # 5 mAh more: about 1 s of hover
    draw_a = v.battery.current_a
    t = run_until(v, lambda v: v.autopilot.mode is not Mode.GUIDED, 10.0)
    expected = (remaining - math.floor(remaining) + 5.0) / draw_a * 3.6
    assert t == pytest.approx(expected, abs=0.15)  # battery sampled at 10 Hz
    assert v.autopilot.mode is action
    assert any(m.startswith(text) for m in texts(v))
    run_until(v, landed_disarmed, 120.0)


def test_low_battery_voltage_failsafe_waits_for_the_timer() -> None:
    """As ArduPilot's AP_BattMonitor: the voltage must stay low for BATT_LOW_TIMER seconds."""
    v = airborne(vehicle(BATT_FS_LOW_ACT=2))
    v.params.set("BATT_LOW_VOLT", round(v.battery.voltage_v - 0.001, 3))
    start = v.time_s
    run_until(v, lambda v: v.autopilot.mode is Mode.RTL, 30.0)
    # The voltage goes below within a second (it sags as charge is drawn), then 10 s more.
    assert 10.0 <= v.time_s - start <= 12.0
    assert any(m.startswith("Battery 1 is low") and "mAh" in m for m in texts(v))


def test_a_voltage_dip_shorter_than_the_timer_is_not_a_failsafe() -> None:
    v = airborne(vehicle(BATT_FS_LOW_ACT=2, BATT_LOW_TIMER=10))
    v.params.set("BATT_LOW_VOLT", round(v.battery.voltage_v - 0.005, 3))
    v.run_for(8.0)
    v.params.set("BATT_LOW_VOLT", 0.0)  # the voltage "recovers": the timer starts over
    v.run_for(1.0)
    v.params.set("BATT_LOW_VOLT", round(v.battery.voltage_v - 0.005, 3))
    v.run_for(8.0)
    assert v.autopilot.mode is Mode.GUIDED
    assert not any(m.startswith("Battery 1 is") for m in texts(v))


def test_low_battery_with_arducopters_defaults_only_warns() -> None:
    """BATT_FS_LOW_ACT and BATT_FS_CRT_ACT are 0 by default in ArduCopter 4.6.3: a warning,
    no mode change (the companion, which watches the battery, brings the vehicle home)."""
    v = airborne(vehicle(BATT_LOW_MAH=9990.0, BATT_CRT_MAH=9980.0))
    v.run_for(5.0)
    assert v.autopilot.mode is Mode.GUIDED
    assert any(t.startswith("Battery 1 is low") for t in texts(v))
    assert any(t.startswith("Battery 1 is critical") for t in texts(v))


@pytest.mark.parametrize(
    ("action", "mode", "stop_within_m"),
    [(1, Mode.RTL, 7.5), (2, Mode.LAND, 7.5), (3, Mode.RTL, 7.5), (4, Mode.BRAKE, 10.0)],
)
def test_circle_fence_breach_triggers_the_action(
    action: int, mode: Mode, stop_within_m: float
) -> None:
    """Flying out at 5 m/s: RTL and LAND stop within WPNAV_ACCEL's braking distance (measured
    6.8 m), BRAKE within its own: 9.0 m for its reference from 5 m/s (ArduCopter's speed
    decay with a 1.5 s time constant, ``test_brake_decays_with_the_shapers_time_constant``).
    The breach is seen on the estimate, once an outer loop (20 ms, 0.1 m at 5 m/s), which
    lags the truth by about a centimetre."""
    v = airborne(vehicle(FENCE_ENABLE=1, FENCE_RADIUS=30.0, FENCE_ACTION=action, WPNAV_SPEED=500))
    send(v, 3576, pos=(50.0, 0.0, -10.0))
    run_until(v, lambda v: v.autopilot.mode is not Mode.GUIDED, 30.0)
    assert v.autopilot.mode is mode
    assert "Fence Breach: circle" in texts(v)
    assert v.state.pos_n_m == pytest.approx(30.0, abs=0.12)
    furthest = 0.0
    for _ in range(v.clock.ticks(10.0)):
        v.tick()
        furthest = max(furthest, v.state.pos_n_m)
    assert furthest < 30.0 + stop_within_m
    if mode is Mode.BRAKE:
        assert speed(v) < 0.05 and v.autopilot.armed
    else:
        run_until(v, landed_disarmed, 120.0)
        assert v.state.pos_n_m < (0.5 if mode is Mode.RTL else furthest)


def test_fence_action_zero_only_reports() -> None:
    v = airborne(vehicle(FENCE_ENABLE=1, FENCE_RADIUS=30.0, FENCE_ACTION=0))
    send(v, 3576, pos=(40.0, 0.0, -10.0))
    v.run_for(15.0)
    assert v.autopilot.mode is Mode.GUIDED
    assert "Fence Breach: circle" in texts(v)
    assert v.autopilot.fence_breached == "circle"
    send(v, 3576, pos=(0.0, 0.0, -10.0))
    v.run_for(15.0)
    assert "Fence breach cleared" in texts(v) and v.autopilot.fence_breached is None


def test_altitude_fence_breach_returns_home() -> None:
    v = airborne(vehicle(FENCE_ENABLE=1, FENCE_ALT_MAX=12.0, RTL_ALT=1000), 8.0)
    send(v, 3576, pos=(10.0, 0.0, -20.0))
    run_until(v, lambda v: v.autopilot.mode is Mode.RTL, 20.0)
    assert "Fence Breach: altitude" in texts(v)
    assert height(v) == pytest.approx(12.0, abs=0.2)
    run_until(v, landed_disarmed, 120.0)
    assert math.hypot(v.state.pos_n_m, v.state.pos_e_m) < 0.5


def test_polygon_fence_breach() -> None:
    v = vehicle(FENCE_ENABLE=1, FENCE_TYPE=4, FENCE_ACTION=2)
    v.autopilot.fence_polygon_ne_m = ((-20.0, -20.0), (-20.0, 20.0), (20.0, 20.0), (20.0, -20.0))
    airborne(v)
    send(v, 3576, pos=(0.0, 0.0, -10.0))
    v.run_for(2.0)
    assert v.autopilot.mode is Mode.GUIDED  # inside: nothing happens
    send(v, 3576, pos=(0.0, 40.0, -10.0))
    run_until(v, lambda v: v.autopilot.mode is Mode.LAND, 20.0)
    assert "Fence Breach: polygon" in texts(v)
    assert v.state.pos_e_m == pytest.approx(20.0, abs=0.5)


# --- parameters -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "value", "reason"),
    [
        ("NO_SUCH_PARAM", 1.0, "unknown parameter NO_SUCH_PARAM"),
        ("", 1.0, "unknown parameter"),
        ("ANGLE_MAX", 9000.0, "ANGLE_MAX: 9000 outside [1000, 8000]"),
        ("GUID_TIMEOUT", -1.0, "GUID_TIMEOUT: -1 outside"),
        ("FS_GCS_TIMEOUT", 1.0, "FS_GCS_TIMEOUT: 1 outside"),
        ("WPNAV_SPEED", math.nan, "WPNAV_SPEED: nan is not a number"),
        ("RTL_ALT", math.inf, "RTL_ALT: inf is not a number"),
    ],
)
def test_param_set_refuses_with_the_reason(name: str, value: float, reason: str) -> None:
    store = ParamStore()
    before = {n: store[n] for n in store}
    with pytest.raises(ParamError, match=reason.replace("[", r"\[")):
        store.set(name, value)
    assert {n: store[n] for n in store} == before


def test_param_defaults_are_in_range_and_integers_integral() -> None:
    store = ParamStore()
    assert len(store) == len(PARAMS) == len(set(store))
    for i, name in enumerate(store):
        spec = store.spec(name)
        assert store.index(name) == i and store.name_at(i) == name
        assert spec.low <= store[name] <= spec.high
        assert len(name) <= 16  # MAVLink param_id
        if spec.ptype is not ParamType.REAL32:
            assert store[name] == int(store[name])
    assert store.name_at(len(store)) is None and store.name_at(-1) is None


def test_param_set_rounds_integers_and_notifies() -> None:
    store = ParamStore()
    seen: list[tuple[str, float]] = []
    store.on_change(lambda n, v: seen.append((n, v)))
    assert store.set("DISARM_DELAY", 3.4) == 3.0
    assert store.set("GUID_TIMEOUT", 1.25) == 1.25
    assert seen == [("DISARM_DELAY", 3.0), ("GUID_TIMEOUT", 1.25)]
    assert store["DISARM_DELAY"] == 3.0


def test_gain_change_in_flight_takes_effect() -> None:
    """Lowering ANGLE_MAX in flight caps the lean of the next manoeuvre."""
    v = airborne(vehicle())
    v.params.set("ANGLE_MAX", 1000)
    send(v, 3527, vel=(10.0, 0.0, 0.0))
    tilt = 0.0
    for _ in range(v.clock.ticks(3.0)):
        v.tick()
        s = v.state
        tilt = max(tilt, math.acos(1.0 - 2.0 * (s.qx * s.qx + s.qy * s.qy)))
    assert math.degrees(tilt) < 10.5


# --- AUTO ------------------------------------------------------------------------------------


def _item(seq: int, command: int, ne=None, alt=None, p1: float = 0.0, p2: float = 0.0):
    return MissionItem(seq, command, (p1, p2, 0.0, 0.0), ne, alt)


def _mission():
    return [
        _item(0, auto.NAV_WAYPOINT, (0.0, 0.0), 0.0),  # home
        _item(1, auto.NAV_TAKEOFF, alt=10.0),
        _item(2, auto.DO_CHANGE_SPEED, p1=1.0, p2=4.0),
        _item(3, auto.NAV_WAYPOINT, (30.0, 0.0), 10.0),
        _item(4, auto.NAV_WAYPOINT, (30.0, 30.0), 15.0, p1=3.0),
        _item(5, auto.NAV_RETURN_TO_LAUNCH),
    ]


def test_auto_flies_the_uploaded_mission_and_lands_at_home() -> None:
    v = ready(vehicle())
    ap = v.autopilot
    ap.set_mission(_mission(), HOME_ALT_M)
    assert ap.set_mode(Mode.GUIDED, v.time_s).ok and ap.arm(v.time_s).ok
    assert ap.set_mode(Mode.AUTO, v.time_s).ok
    reached: list[int] = []
    top = top_rtl = 0.0
    passed_first = passed_second = False
    for _ in range(v.clock.ticks(120.0)):
        v.tick()
        assert ap.auto is not None
        reached += [seq for kind, seq in ap.auto.events if kind == "reached"]
        ap.auto.events.clear()
        n, e, d = v.state.pos_ned_m
        passed_first |= math.dist((n, e, d), (30.0, 0.0, -10.0)) < 2.0
        passed_second |= math.dist((n, e, d), (30.0, 30.0, -15.0)) < 2.0
        hspeed = math.hypot(v.state.vel_n_m_s, v.state.vel_e_m_s)
        if ap.auto.current_seq < 5:
            top = max(top, hspeed)
        else:
            top_rtl = max(top_rtl, hspeed)
        if not ap.armed:
            break
    assert passed_first and passed_second
    assert reached == [1, 3, 4]  # navigation items, as ArduPilot (not DO_CHANGE_SPEED)
    assert top < 4.0 * 1.05  # DO_CHANGE_SPEED 4 m/s, not WPNAV_SPEED's 10
    assert top_rtl > 5.0  # RTL at RTL_SPEED or WPNAV_SPEED, whatever the mission set before
    assert not ap.armed and math.hypot(*v.state.pos_ned_m[:2]) < 1.0  # landed home, disarmed
    assert "Land complete" in texts(v)


def test_do_change_speed_sets_the_leg_it_follows_and_the_next_ones() -> None:
    """AP_Mission runs the DO commands after a navigation command as that command starts: a
    DO_CHANGE_SPEED after a waypoint flown through (no hold) sets the speed of the leg to it
    and of the legs after it, not one leg late."""
    v = airborne(vehicle())
    ap = v.autopilot
    mission = [
        _item(0, auto.NAV_WAYPOINT, (0.0, 0.0), 0.0),
        _item(1, auto.NAV_WAYPOINT, (20.0, 0.0), 10.0),  # flown through
        _item(2, auto.DO_CHANGE_SPEED, p1=1.0, p2=3.0),
        _item(3, auto.NAV_WAYPOINT, (80.0, 0.0), 10.0),
        _item(4, auto.NAV_WAYPOINT, (80.0, 10.0), 10.0, p1=1.0),
    ]
    ap.set_mission(mission, HOME_ALT_M)
    assert ap.set_mode(Mode.AUTO, v.time_s).ok
    top: dict[int, float] = {}
    for _ in range(v.clock.ticks(90.0)):
        v.tick()
        assert ap.auto is not None
        seq = ap.auto.current_seq
        top[seq] = max(top.get(seq, 0.0), math.hypot(v.state.vel_n_m_s, v.state.vel_e_m_s))
    assert "Mission complete" in texts(v)
    assert top[1] < 3.0 * 1.05 and 2.5 < top[3] < 3.0 * 1.05  # not WPNAV_SPEED's 10 m/s


def test_auto_refuses_what_arducopter_refuses() -> None:
    v = ready(vehicle())
    ap = v.autopilot
    assert not ap.set_mode(Mode.AUTO, v.time_s).ok  # no mission
    assert "Auto: Missing mission" in texts(v)
    ap.set_mission([_item(0, auto.NAV_WAYPOINT), _item(1, auto.NAV_WAYPOINT, (5.0, 0.0), 10.0)], 0)
    assert ap.set_mode(Mode.GUIDED, v.time_s).ok and ap.arm(v.time_s).ok
    assert not ap.set_mode(Mode.AUTO, v.time_s).ok  # armed on the ground: no take-off first
    assert "Auto: Missing Takeoff Cmd" in texts(v)
    assert ap.disarm(v.time_s).ok
    assert ap.set_mode(Mode.AUTO, v.time_s).ok  # disarmed, it may be selected...
    assert not ap.arm(v.time_s).ok  # ...but not armed in
    assert "Arm: Mode not armable" in texts(v)


def test_auto_holds_at_the_end_of_a_mission_that_does_not_land() -> None:
    v = airborne(vehicle())
    ap = v.autopilot
    ap.set_mission([_item(0, auto.NAV_WAYPOINT), _item(1, auto.NAV_WAYPOINT, (10.0, 5.0), 12.0)], 0)
    assert ap.set_mode(Mode.AUTO, v.time_s).ok
    v.run_for(25.0)
    assert "Mission complete" in texts(v)
    assert math.dist(v.state.pos_ned_m, (10.0, 5.0, -12.0)) < 0.3 and speed(v) < 0.05
    assert ap.armed and ap.mode is Mode.AUTO
