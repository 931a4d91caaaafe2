"""The flight controller: its pure functions, and step responses measured on a flying Vehicle.

The step-response bounds are what a drone developer would accept from a 2 kg search copter
on ArduCopter's default tuning, chosen from measurements (seed 1, no wind, default
parameters, home at 2600 m) with a margin of 20–40 %. Measured with the drag of ArduPilot's own
SITL frame (``sitl.airframe``: 4.9 m/s² at 10 m/s, four times the linear drag these were first
measured with):

=================================  =========  ============  ==============
step                               90 % rise  settle         overshoot
=================================  =========  ============  ==============
roll/pitch 5°, 10°, 20°            0.38 s     0.46 s (5 %)   0
yaw 10°, 30°                       0.74 s     0.95 s (5 %)   0
yaw rate 0.3–0.8 rad/s (GUIDED)    0.14 s     0.76 s (5 %)   26 %
altitude +5 m / −5 m               3.9 s      5.0/5.3 s      2 cm
altitude +20 m                     8.7 s      10.8 s         6 cm
horizontal 10 m                    3.5 s      7.8 s          31 cm
horizontal 30 m                    5.8 s      11.8 s         75 cm
velocity 1 m/s                     1.0 s      1.0 s          2 cm/s
velocity 3 m/s                     1.4 s      1.7 s          6 cm/s
velocity 5 m/s                     2.1 s      5.9 s          11 cm/s
climb/descent 1 m/s                1.0 s      1.0 s          0.6 cm/s
=================================  =========  ============  ==============

Position settle: within 0.1 m; velocity settle: within 0.1 m/s. The horizontal and vertical
steps are dominated by the reference shaping (WPNAV_ACCEL 2.5 m/s², PSC_JERK_XY 5 m/s³,
WPNAV_ACCEL_Z 1 m/s²), as on ArduCopter, not by the loops. What the drag adds is the time the
horizontal velocity integrator (PSC_VELXY_I 1/s, no drag feed-forward, as ArduCopter's) takes
to build up the cruise's drag and to unwind it: the vehicle lags the reference while it
accelerates, and passes the goal by what the integrator still holds when it brakes.
"""

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest

from avalanche import TerrainPlane
from sitl.airframe import GRAVITY_M_S2
from sitl.autopilot import control as ctl
from sitl.autopilot import guided
from sitl.autopilot.modes import Mode
from sitl.physics import RigidBodyState, make_step
from sitl.vehicle import NoiseModel, Vehicle

HOVER_ALT_M = 10.0


# --- helpers ----------------------------------------------------------------------------------


def flying(seed: int = 1, noise: NoiseModel | None = None) -> Vehicle:
    """A vehicle hovering, settled, at 10 m above home in GUIDED."""
    v = Vehicle(
        terrain=TerrainPlane.flat(2600.0),
        home_alt_m=2600.0,
        rng=np.random.default_rng(seed),
        noise=noise,
    )
    v.run_for(2.5)  # GPS fix
    ap = v.autopilot
    assert ap.set_mode(Mode.GUIDED, v.time_s).ok
    assert ap.arm(v.time_s).ok
    assert ap.takeoff(HOVER_ALT_M, v.time_s).ok
    v.run_for(17.0)  # the take-off's ground run (about 3.4 s), the climb
    # The climb's last centimetres settle slowly (the vertical integrator takes the take-off's
    # thrust over); gusts keep moving it: until it is at the hover height, or 15 s more.
    for _ in range(v.clock.ticks(15.0)):
        if abs(-v.state.pos_d_m - HOVER_ALT_M) < 0.01:
            break
        v.tick()
    # Within the position band (in gusts the height moves by some centimetres).
    assert abs(-v.state.pos_d_m - HOVER_ALT_M) < 0.1
    return v


def send(v: Vehicle, mask: int, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), yaw_rate=0.0) -> None:
    est = v.estimate
    target = guided.decode_local(
        type_mask=mask,
        frame=guided.Frame.LOCAL_NED,
        pos=pos,
        vel=vel,
        acc=(0.0, 0.0, 0.0),
        yaw=0.0,
        yaw_rate=yaw_rate,
        current_pos_ned_m=est.pos_ned_m,
        current_yaw_rad=est.yaw_rad,
    )
    assert v.autopilot.set_guided_target(target, v.time_s)


@dataclass(frozen=True)
class StepResponse:
    rise_s: float
    """Time to 90 % of the step."""
    settle_s: float
    """Time after which the signal stays inside the band around the goal."""
    overshoot: float
    """Largest excursion past the goal, in the signal's unit (0 if none)."""
    final_error: float


def response(t: np.ndarray, x: np.ndarray, start: float, goal: float, band: float) -> StepResponse:
    span = goal - start
    progress = (x - start) / span
    outside = np.nonzero(np.abs(x - goal) > band)[0]
    settle = float(t[outside[-1] + 1]) if len(outside) else 0.0
    assert len(outside) == 0 or outside[-1] + 1 < len(t), "never settled"
    return StepResponse(
        rise_s=float(t[np.argmax(progress >= 0.9)]),
        settle_s=settle,
        overshoot=max(0.0, float(progress.max()) - 1.0) * abs(span),
        final_error=float(x[-1] - goal),
    )


def record(
    v: Vehicle,
    seconds: float,
    signal: Callable[[RigidBodyState], float],
    every_frame: Callable[[Vehicle], None] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Fly ``seconds``; ``every_frame`` runs every 20 ms (a companion's 50 Hz stream)."""
    t0 = v.time_s
    t, x = [], []
    for k in range(v.clock.ticks(seconds)):
        if every_frame is not None and k % 8 == 0:
            every_frame(v)
        v.tick()
        t.append(v.time_s - t0)
        x.append(signal(v.state))
    return np.array(t), np.array(x)


# --- pure functions ---------------------------------------------------------------------------


@pytest.mark.parametrize("p", [0.5, 1.0, 2.0])
@pytest.mark.parametrize("accel_max", [1.0, 2.5])
def test_sqrt_controller_is_linear_near_zero_and_brakes_within_the_limit(
    p: float, accel_max: float
) -> None:
    errors = np.linspace(-100.0, 100.0, 4001)
    v = np.array([ctl.sqrt_controller(float(e), p, accel_max) for e in errors])
    assert np.all(np.sign(v) == np.sign(errors))
    assert np.all(np.diff(v) >= 0.0)  # monotonic
    assert np.max(np.abs(np.diff(v))) < 0.1 * p  # continuous on a 5 cm grid
    small = np.abs(errors) <= accel_max / p**2
    assert v[small] == pytest.approx(p * errors[small])
    # Far away, the speed is one the vehicle can stop from within the remaining distance.
    far = ~small
    assert np.all(v[far] ** 2 / (2.0 * accel_max) <= np.abs(errors[far]) + 1e-9)


@pytest.mark.parametrize("yaw_deg", [0.0, 60.0, -150.0])
@pytest.mark.parametrize("mass_kg", [1.0, 2.0])
def test_zero_acceleration_is_a_level_hover(yaw_deg: float, mass_kg: float) -> None:
    q, thrust = ctl.thrust_vector_to_attitude((0.0, 0.0, 0.0), math.radians(yaw_deg), mass_kg)
    roll, pitch, yaw = ctl.euler_from_quat(q)
    assert (roll, pitch) == pytest.approx((0.0, 0.0), abs=1e-12)
    assert yaw == pytest.approx(math.radians(yaw_deg))
    assert thrust == pytest.approx(mass_kg * GRAVITY_M_S2)


@pytest.mark.parametrize(
    ("accel_ned", "roll_sign", "pitch_sign"),
    [
        ((3.0, 0.0, 0.0), 0, -1),  # accelerate north facing north: nose down
        ((-3.0, 0.0, 0.0), 0, +1),
        ((0.0, 3.0, 0.0), +1, 0),  # accelerate east facing north: roll right
        ((0.0, -3.0, 0.0), -1, 0),
    ],
)
def test_horizontal_acceleration_tilts_the_right_way(
    accel_ned: tuple[float, float, float], roll_sign: int, pitch_sign: int
) -> None:
    q, thrust = ctl.thrust_vector_to_attitude(accel_ned, 0.0, 2.0)
    roll, pitch, _ = ctl.euler_from_quat(q)
    tilt = math.atan2(3.0, GRAVITY_M_S2)
    assert roll == pytest.approx(roll_sign * tilt, abs=1e-9)
    assert pitch == pytest.approx(pitch_sign * tilt, abs=1e-9)
    assert thrust == pytest.approx(2.0 * math.hypot(3.0, GRAVITY_M_S2))


def test_euler_quaternion_round_trip() -> None:
    rng = np.random.default_rng(3)
    for roll, pitch, yaw in rng.uniform(-1.0, 1.0, (200, 3)) * (3.0, 1.5, 3.1):
        q = ctl.quat_from_euler(roll, pitch, yaw)
        assert math.fsum(c * c for c in q) == pytest.approx(1.0)
        assert ctl.euler_from_quat(q) == pytest.approx((roll, pitch, yaw), abs=1e-9)


LIMITS = ctl.MotionLimits(
    speed_xy_m_s=10.0,
    speed_up_m_s=2.5,
    speed_down_m_s=1.5,
    accel_xy_m_s2=2.5,
    accel_z_m_s2=1.0,
    jerk_xy_m_s3=5.0,
    jerk_z_m_s3=5.0,
)


@pytest.mark.parametrize(
    ("target", "vel"),
    [
        ((100.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
        ((30.0, -40.0, -20.0), (0.0, 0.0, 0.0)),
        (None, (6.0, 8.0, 1.0)),
    ],
)
def test_shaped_reference_respects_speed_accel_and_jerk(target, vel) -> None:
    dt = 0.02
    ref = ctl.Reference(0.0, 0.0, 0.0)
    prev = ref
    for _ in range(round(60.0 / dt)):
        ref = ctl.shape_reference(ref, target, vel, LIMITS, 1.0, dt)
        assert math.hypot(ref.vn, ref.ve) <= LIMITS.speed_xy_m_s + 1e-9
        assert -LIMITS.speed_up_m_s - 1e-9 <= ref.vd <= LIMITS.speed_down_m_s + 1e-9
        assert math.hypot(ref.an, ref.ae) <= LIMITS.accel_xy_m_s2 * math.sqrt(2) + 1e-9
        assert abs(ref.ad) <= LIMITS.accel_z_m_s2 + 1e-9
        jerk = max(abs(ref.an - prev.an), abs(ref.ae - prev.ae)) / dt
        assert jerk <= LIMITS.jerk_xy_m_s3 + 1e-6
        prev = ref
    if target is not None:
        assert ref.pos_ned_m == pytest.approx(target, abs=0.05)
        assert ref.vel_ned_m_s == pytest.approx((0.0, 0.0, 0.0), abs=0.05)
    else:
        assert (ref.vn, ref.ve) == pytest.approx(vel[:2], abs=1e-6)
        assert ref.vd == pytest.approx(vel[2], abs=1e-6)


@pytest.mark.parametrize(
    "far", [(99_999.0, 0.0, 0.0), (-3_000.0, 4_000.0, 0.0), (0.0, 0.0, -2_000.0)]
)
def test_a_far_pva_input_is_chased_within_the_limits_never_jumped_to(far) -> None:
    """ArduCopter's input_pos_vel_accel: the reference moves toward a far input within
    WPNAV_SPEED, WPNAV_ACCEL and PSC_JERK (the vertical ones up and down), no jump."""
    dt = 0.01
    ref = prev = ctl.Reference(0.0, 0.0, 0.0)
    target = ctl.Reference(*far)
    top = 0.0
    for _ in range(round(60.0 / dt)):
        ref = ctl.shape_to_input(ref, target, LIMITS, dt)
        speed = math.hypot(ref.vn, ref.ve)
        top = max(top, speed, -ref.vd)
        assert speed <= LIMITS.speed_xy_m_s + 1e-9
        assert -LIMITS.speed_up_m_s - 1e-9 <= ref.vd <= LIMITS.speed_down_m_s + 1e-9
        assert math.hypot(ref.an, ref.ae) <= LIMITS.accel_xy_m_s2 + 1e-9
        assert abs(ref.ad) <= LIMITS.accel_z_m_s2 + 1e-9
        assert math.hypot(ref.an - prev.an, ref.ae - prev.ae) <= LIMITS.jerk_xy_m_s3 * dt + 1e-9
        assert abs(ref.ad - prev.ad) <= LIMITS.jerk_z_m_s3 * dt + 1e-9
        assert math.dist(ref.pos_ned_m, prev.pos_ned_m) <= LIMITS.speed_xy_m_s * dt + 1e-9
        prev = ref
    limit = LIMITS.speed_up_m_s if far[2] else LIMITS.speed_xy_m_s
    assert top == pytest.approx(limit, rel=1e-6)  # it does fly there, at the limit


def test_an_input_moving_as_the_reference_does_is_followed_exactly() -> None:
    dt = 0.01
    ref = target = ctl.Reference(5.0, -2.0, -10.0, 3.0, 1.0, -0.5, 0.2, -0.1, 0.05)
    for _ in range(300):
        target = ctl.advance_reference(target, dt)
        ref = ctl.shape_to_input(ref, target, LIMITS, dt)
    assert ref == pytest.approx(target, abs=1e-9)


@pytest.mark.parametrize("angle_max_deg", [20.0, 30.0, 45.0])
def test_position_control_never_asks_for_more_than_the_lean_angle(angle_max_deg: float) -> None:
    gains = ctl.PositionGains(1.0, 2.0, 1.0, 0.25, 10.0, 1.0, 5.0, 1.0, math.radians(angle_max_deg))
    ref = ctl.Reference(1000.0, -1000.0, 0.0, 10.0, -10.0, 0.0)
    acc, _ = ctl.position_control(
        ref, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), ctl.PositionState(), gains, 0.02
    )
    q, _ = ctl.thrust_vector_to_attitude(acc, 0.0, 2.0)
    roll, pitch, _ = ctl.euler_from_quat(q)
    _, x, y, _ = q
    tilt = math.acos(1.0 - 2.0 * (x * x + y * y))
    assert tilt == pytest.approx(math.radians(angle_max_deg), abs=1e-6)
    assert pitch < 0.0 and roll < 0.0  # north-west: nose down, roll left


# --- step responses on the flying vehicle -----------------------------------------------------


@pytest.mark.parametrize(
    ("axis", "deg", "settle_max_s", "rise_max_s"),
    [
        (0, 5.0, 0.6, 0.5),
        (0, 10.0, 0.6, 0.5),
        (0, 20.0, 0.6, 0.5),
        (1, 10.0, 0.6, 0.5),
        (1, -20.0, 0.6, 0.5),
        (2, 10.0, 1.2, 1.0),
        (2, -30.0, 1.2, 1.0),
    ],
)
def test_attitude_step(axis: int, deg: float, settle_max_s: float, rise_max_s: float) -> None:
    """An attitude command held for 2 s on the inner loop (attitude → rate → mixer → physics).

    Roll and pitch follow ArduCopter's shaped target (ATC_INPUT_TC 0.15 s, its rate fed
    forward): a 0.3 s rise and about 5 % of overshoot (6 % allowed), where the angle loop
    alone rose in 0.4 s without; yaw is not shaped."""
    v = flying()
    ap = v.autopilot
    euler = [0.0, 0.0, 0.0]
    euler[axis] = math.radians(deg)
    thrust = v.airframe.weight_n / (math.cos(euler[0]) * math.cos(euler[1]))
    target = ctl.AttitudeTarget(*ctl.quat_from_euler(*euler), thrust)
    # The vehicle's own physics (its altitude, its pack), without its outer loop.
    step = make_step(v.airframe, v.clock.dt_s, v.home_alt_m)
    volts = v.battery.voltage_v
    s, rs = v.state, ap.rate_state
    t, x = [], []
    for k in range(800):
        cmd, rs = ap.inner(s, target, rs, True)
        s = step(s, cmd, (0.0, 0.0, 0.0), v.ground_down_m(s.pos_n_m, s.pos_e_m), volts)
        t.append((k + 1) * v.clock.dt_s)
        x.append(math.degrees(ctl.euler_from_quat(s.quat)[axis]))
    r = response(np.array(t), np.array(x), 0.0, deg, 0.05 * abs(deg))
    assert r.rise_s <= rise_max_s
    assert r.settle_s <= settle_max_s
    assert r.overshoot <= 0.06 * abs(deg)
    assert abs(r.final_error) <= 0.01 * abs(deg)


@pytest.mark.parametrize("rate_rad_s", [0.3, 0.5, -0.8])
def test_yaw_rate_step_in_guided(rate_rad_s: float) -> None:
    v = flying()
    mask = 3527 & ~guided.YAW_RATE_IGNORE
    t, r = record(
        v,
        4.0,
        lambda s: s.rate_r_rad_s,
        lambda v: send(v, mask, vel=(0.0, 0.0, 0.0), yaw_rate=rate_rad_s),
    )
    resp = response(t, r, 0.0, rate_rad_s, 0.05 * abs(rate_rad_s))
    assert resp.rise_s <= 0.25
    assert resp.settle_s <= 1.0
    # The yaw target integrates the rate while the heading still lags: some overshoot, as
    # ArduCopter without input shaping; a third of the step at most.
    assert resp.overshoot <= 0.35 * abs(rate_rad_s)
    assert math.dist(v.state.pos_ned_m, (0.0, 0.0, -HOVER_ALT_M)) < 0.1  # yawing in place


@pytest.mark.parametrize(
    ("alt_m", "settle_max_s", "overshoot_max_m"),
    [(15.0, 6.5, 0.1), (5.0, 6.5, 0.1), (30.0, 13.0, 0.15)],
)
def test_altitude_step(alt_m: float, settle_max_s: float, overshoot_max_m: float) -> None:
    v = flying()
    send(v, 3576, pos=(0.0, 0.0, -alt_m))
    t, h = record(v, 20.0, lambda s: -s.pos_d_m)
    r = response(t, h, HOVER_ALT_M, alt_m, 0.1)
    assert r.settle_s <= settle_max_s
    assert r.overshoot <= overshoot_max_m
    assert abs(r.final_error) < 0.02


@pytest.mark.parametrize(
    ("goal_ne", "settle_max_s", "overshoot_max_m"),
    [
        ((10.0, 0.0), 9.5, 0.4),
        ((0.0, -10.0), 9.5, 0.4),
        ((30.0, 0.0), 14.5, 0.9),
        ((0.0, 30.0), 14.5, 0.9),
    ],
)
def test_horizontal_position_step(
    goal_ne: tuple[float, float], settle_max_s: float, overshoot_max_m: float
) -> None:
    v = flying()
    axis = 0 if goal_ne[0] else 1
    other = 1 - axis
    send(v, 3576, pos=(*goal_ne, -HOVER_ALT_M))
    t, x = record(v, 20.0, lambda s: s.pos_ned_m[axis])
    r = response(t, x, 0.0, goal_ne[axis], 0.1)
    assert r.settle_s <= settle_max_s
    assert r.overshoot <= overshoot_max_m
    assert abs(r.final_error) < 0.02
    # A straight line: no sideways or vertical excursion worth the name.
    assert abs(v.state.pos_ned_m[other]) < 0.02
    assert abs(-v.state.pos_d_m - HOVER_ALT_M) < 0.05


@pytest.mark.parametrize(
    ("vel_ned", "settle_max_s"),
    [
        ((1.0, 0.0, 0.0), 1.5),
        ((3.0, 0.0, 0.0), 4.5),
        ((0.0, -3.0, 0.0), 4.5),
        ((0.0, 5.0, 0.0), 7.0),
        ((0.0, 0.0, -1.0), 1.5),
        ((0.0, 0.0, 1.0), 1.5),
    ],
)
def test_velocity_step(vel_ned: tuple[float, float, float], settle_max_s: float) -> None:
    v = flying()
    axis = next(i for i, c in enumerate(vel_ned) if c)
    t, x = record(v, 10.0, lambda s: s.vel_ned_m_s[axis], lambda v: send(v, 3527, vel=vel_ned))
    r = response(t, x, 0.0, vel_ned[axis], 0.1)
    assert r.settle_s <= settle_max_s
    assert r.overshoot <= 0.15
    assert abs(r.final_error) < 0.03


@pytest.mark.parametrize(
    ("wind_m_s", "gust_m_s", "seed", "max_error_m", "rms_error_m"),
    [(5.0, 0.0, 1, 0.05, 0.01), (8.0, 1.5, 1, 1.6, 0.55), (8.0, 1.5, 2, 1.6, 0.55)],
)
def test_position_hold_in_wind(
    wind_m_s: float, gust_m_s: float, seed: int, max_error_m: float, rms_error_m: float
) -> None:
    """Measured: 13 mm at most (5 mm RMS) in a steady 5 m/s wind; in 8 m/s with 1.5 m/s gusts
    0.65 m and 1.31 m at most, 0.38 m and 0.43 m RMS (seeds 1, 2). A gust's force is the
    drag's slope times the gust, 2·½ρ·CdA·v plus the momentum drag: 0.66 m/s² per m/s at
    8 m/s, five times the linear drag's 0.125, which held within 17 cm."""
    v = flying(seed, NoiseModel(wind_speed_m_s=wind_m_s, wind_from_deg=45.0, gust_m_s=gust_m_s))
    _, err = record(v, 30.0, lambda s: math.dist(s.pos_ned_m, (0.0, 0.0, -HOVER_ALT_M)))
    assert err.max() < max_error_m
    assert math.sqrt(float(np.mean(err**2))) < rms_error_m
