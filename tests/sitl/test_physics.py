"""The rigid-body step on its own: hover, free fall, rotation, torque signs, ground contact.

These drive ``sitl.physics.make_step`` directly with motor commands, without the autopilot, so
a failure here is the physics' and nothing else's.
"""

import dataclasses
import math

import numpy as np
import pytest

from sitl.airframe import GRAVITY_M_S2, Airframe, air_density_kg_m3
from sitl.autopilot import control as ctl
from sitl.autopilot.core import Autopilot
from sitl.autopilot.params import ParamStore
from sitl.physics import RigidBodyState, make_step, specific_force_ned

RATE_HZ = 400
DT_S = 1.0 / RATE_HZ
NO_WIND = (0.0, 0.0, 0.0)
FAR_BELOW = 1e9
"""A ground so far down that the vehicle never reaches it."""
AF = Airframe()


def run(step, state: RigidBodyState, cmd, seconds: float, ground: float = FAR_BELOW):
    """Step ``seconds`` with constant motor commands; returns the state after each tick."""
    states = []
    for _ in range(round(seconds * RATE_HZ)):
        state = step(state, cmd, NO_WIND, ground)
        states.append(state)
    return states


def spun_up(state: RigidBodyState, fraction: float) -> RigidBodyState:
    """The same state with every rotor already at the speed that gives ``fraction`` thrust."""
    w = math.sqrt(fraction)
    return state._replace(rotor1=w, rotor2=w, rotor3=w, rotor4=w)


def with_rates(state: RigidBodyState, p: float, q: float, r: float) -> RigidBodyState:
    return state._replace(rate_p_rad_s=p, rate_q_rad_s=q, rate_r_rad_s=r)


def quat_angle(a, b) -> float:
    """Angle of the rotation between two unit quaternions, rad (atan2: exact near zero)."""
    aw, ax, ay, az = a
    w, x, y, z = quat_mul((aw, -ax, -ay, -az), b)
    return 2.0 * math.atan2(math.sqrt(x * x + y * y + z * z), abs(w))


def quat_mul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def axis_angle(axis, angle: float):
    s = math.sin(0.5 * angle)
    return (math.cos(0.5 * angle), axis[0] * s, axis[1] * s, axis[2] * s)


# --- hover ------------------------------------------------------------------------------------


@pytest.mark.parametrize("home_alt_m", [0.0, 2600.0])
@pytest.mark.parametrize("yaw_deg", [0.0, 45.0, -120.0])
@pytest.mark.parametrize("mass_kg", [1.5, 2.0, 3.0])
def test_hover_thrust_holds_position_and_attitude(
    yaw_deg: float, mass_kg: float, home_alt_m: float
) -> None:
    af = dataclasses.replace(AF, mass_kg=mass_kg)
    step = make_step(af, DT_S, home_alt_m)
    h = af.hover_fraction_at(home_alt_m + 20.0, af.voltage_max_v)
    start = spun_up(RigidBodyState.at_rest((5.0, -3.0, -20.0), math.radians(yaw_deg)), h)
    states = run(step, start, (h, h, h, h), 10.0)
    end = states[-1]
    assert math.dist(end.pos_ned_m, start.pos_ned_m) < 1e-6
    assert max(abs(v) for v in end.vel_ned_m_s) < 1e-6
    assert quat_angle(end.quat, start.quat) < 1e-9
    assert max(abs(r) for r in end.rates_body_rad_s) < 1e-9
    # What an accelerometer reads in a hover: exactly one g, upward.
    fn, fe, fd = specific_force_ned(end, NO_WIND, af, home_alt_m=home_alt_m)
    assert (fn, fe) == pytest.approx((0.0, 0.0), abs=1e-9)
    assert fd == pytest.approx(-GRAVITY_M_S2, rel=1e-9)


@pytest.mark.parametrize("delta", [-0.05, 0.05])
def test_collective_above_hover_climbs_and_below_sinks(delta: float) -> None:
    step = make_step(AF, DT_S)
    h = AF.hover_fraction_at(50.0, AF.voltage_max_v)
    start = spun_up(RigidBodyState.at_rest((0.0, 0.0, -50.0)), h)
    end = run(step, start, (h + delta,) * 4, 2.0)[-1]
    climbed_m = start.pos_d_m - end.pos_d_m
    assert math.copysign(1.0, climbed_m) == math.copysign(1.0, delta)
    assert abs(climbed_m) > 1.0
    assert abs(end.pos_n_m) < 1e-9 and abs(end.pos_e_m) < 1e-9


# --- free fall --------------------------------------------------------------------------------


@pytest.mark.parametrize("height_m", [5.0, 20.0, 80.0])
def test_free_fall_follows_half_g_t_squared_until_the_ground(height_m: float) -> None:
    af = dataclasses.replace(AF, drag_area_m2=0.0, momentum_drag_coef=0.0)
    step = make_step(af, DT_S)
    ground = 0.0
    state = RigidBodyState.at_rest((0.0, 0.0, ground - height_m))
    t_impact = math.sqrt(2.0 * height_m / GRAVITY_M_S2)
    states = run(step, state, (0.0,) * 4, t_impact + 1.0, ground)
    for k, s in enumerate(states, start=1):
        t = k * DT_S
        if t < t_impact - 2 * DT_S:
            fallen = s.pos_d_m - (ground - height_m)
            # Semi-implicit Euler is ahead of the exact ½gt² by ½g·t·dt (under 2 cm here).
            lead = 0.5 * GRAVITY_M_S2 * t * DT_S
            assert fallen == pytest.approx(0.5 * GRAVITY_M_S2 * t * t, abs=lead + 1e-9)
            assert s.vel_d_m_s == pytest.approx(GRAVITY_M_S2 * t, abs=1e-9)
    touchdown = next(k for k, s in enumerate(states, start=1) if s.pos_d_m >= ground)
    assert touchdown * DT_S == pytest.approx(t_impact, abs=2 * DT_S)
    for s in states[touchdown - 1 :]:
        assert s.pos_d_m == ground
        assert s.vel_ned_m_s == (0.0, 0.0, 0.0)


def test_free_fall_with_drag_tends_to_terminal_speed() -> None:
    """Quadratic drag: v_t = √(2 m g / (ρ CdA)) at sea level, 16.8 m/s (more in
    ``test_air``); rotors stopped, no momentum drag."""
    step = make_step(AF, DT_S)
    state = RigidBodyState.at_rest((0.0, 0.0, 0.0))
    end = run(step, state, (0.0,) * 4, 20.0)[-1]
    rho = air_density_kg_m3(-end.pos_d_m)  # below sea level by now: denser
    terminal = math.sqrt(2.0 * AF.mass_kg * GRAVITY_M_S2 / (rho * AF.drag_area_m2))
    assert end.vel_d_m_s == pytest.approx(terminal, rel=1e-3)


# --- attitude kinematics ----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("axis", "rate_rad_s"),
    [((1, 0, 0), 1.0), ((0, 1, 0), -2.0), ((0, 0, 1), 3.0), ((1, 0, 0), 6.0)],
)
@pytest.mark.parametrize("seconds", [0.25, 1.0, 2.5])
def test_constant_body_rate_rotates_by_rate_times_time(
    axis: tuple[int, int, int], rate_rad_s: float, seconds: float
) -> None:
    step = make_step(AF, DT_S)
    q0 = ctl.quat_from_euler(0.2, -0.1, 0.7)
    start = RigidBodyState.at_rest((0.0, 0.0, -100.0))._replace(
        qw=q0[0], qx=q0[1], qy=q0[2], qz=q0[3]
    )
    start = with_rates(start, *(rate_rad_s * a for a in axis))
    states = run(step, start, (0.0,) * 4, seconds)
    end = states[-1]
    # A body rate composes on the right: q(t) = q0 ⊗ exp(ω t / 2).
    expected = quat_mul(q0, axis_angle(axis, rate_rad_s * seconds))
    assert quat_angle(end.quat, expected) < 1e-9
    assert end.rates_body_rad_s == pytest.approx(start.rates_body_rad_s, abs=1e-12)
    assert max(abs(math.sqrt(sum(c * c for c in s.quat)) - 1.0) for s in states) < 1e-12


def test_quaternion_stays_unit_while_tumbling() -> None:
    rng = np.random.default_rng(7)
    step = make_step(AF, DT_S)
    state = with_rates(RigidBodyState.at_rest((0.0, 0.0, -1e5)), 3.0, -5.0, 2.0)
    for _ in range(20):
        cmd = tuple(float(u) for u in rng.uniform(0.0, 1.0, 4))
        for s in run(step, state, cmd, 0.5):
            assert abs(math.sqrt(sum(c * c for c in s.quat)) - 1.0) < 1e-12
        state = s


# --- torque signs -----------------------------------------------------------------------------

# Motors: 1 front-right (CCW), 2 rear-left (CCW), 3 front-left (CW), 4 rear-right (CW).
LEFT = (0.0, 1.0, 1.0, 0.0)
FRONT = (1.0, 0.0, 1.0, 0.0)
CCW = (1.0, 1.0, 0.0, 0.0)


@pytest.mark.parametrize(
    ("more_thrust", "sign", "axis"),
    [
        (LEFT, +1, 0),  # left side pushes up: roll right (positive roll, about forward)
        (tuple(1 - x for x in LEFT), -1, 0),
        (FRONT, +1, 1),  # nose pushes up: pitch up (positive pitch, about right)
        (tuple(1 - x for x in FRONT), -1, 1),
        (CCW, +1, 2),  # counter-clockwise rotors react clockwise: yaw right
        (tuple(1 - x for x in CCW), -1, 2),
    ],
)
def test_differential_thrust_rotates_the_right_way(
    more_thrust: tuple[float, ...], sign: int, axis: int
) -> None:
    step = make_step(AF, DT_S)
    h = AF.hover_thrust_fraction
    cmd = tuple(h + 0.05 * (2 * m - 1) for m in more_thrust)
    state = spun_up(RigidBodyState.at_rest((0.0, 0.0, -50.0)), h)
    end = run(step, state, cmd, 0.2)[-1]
    rates = end.rates_body_rad_s
    assert math.copysign(1.0, rates[axis]) == sign and abs(rates[axis]) > 0.05
    others = [abs(r) for i, r in enumerate(rates) if i != axis]
    assert max(others) < 1e-6 * abs(rates[axis]) + 1e-9


@pytest.mark.parametrize(
    ("euler_deg", "axis", "sign"),
    [
        ((10.0, 0.0, 0.0), 0, +1),
        ((-10.0, 0.0, 0.0), 0, -1),
        ((0.0, 10.0, 0.0), 1, +1),
        ((0.0, -10.0, 0.0), 1, -1),
        ((0.0, 0.0, 20.0), 2, +1),
        ((0.0, 0.0, -20.0), 2, -1),
    ],
)
def test_mixer_turns_toward_the_commanded_attitude(
    euler_deg: tuple[float, float, float], axis: int, sign: int
) -> None:
    """The inner loop's mixer output, fed to the physics, starts rotating toward the target."""
    # The product's inner loop with its default gains.
    inner = Autopilot(ParamStore(), AF, physics_dt_s=DT_S, outer_dt_s=0.02).inner
    step = make_step(AF, DT_S)
    h = AF.hover_thrust_fraction
    state = spun_up(RigidBodyState.at_rest((0.0, 0.0, -50.0)), h)
    target = ctl.AttitudeTarget(*ctl.quat_from_euler(*map(math.radians, euler_deg)), AF.weight_n)
    rs = ctl.RateState()
    for _ in range(40):
        cmd, rs = inner(state, target, rs, True)
        state = step(state, cmd, NO_WIND, FAR_BELOW)
    angles = ctl.euler_from_quat(state.quat)
    assert math.copysign(1.0, angles[axis]) == sign and abs(angles[axis]) > math.radians(0.5)
    assert math.copysign(1.0, state.rates_body_rad_s[axis]) == sign
    # Disarmed, the mixer outputs nothing at all.
    assert inner(state, target, rs, False)[0] == (0.0, 0.0, 0.0, 0.0)


# --- ground contact ---------------------------------------------------------------------------


@pytest.mark.parametrize("ground_down_m", [0.0, -37.5, 12.0])
@pytest.mark.parametrize("thrust_fraction", [0.0, 0.1, 0.4])
def test_resting_on_the_ground_never_sinks(ground_down_m: float, thrust_fraction: float) -> None:
    """Motors off, at idle or below hover: the vehicle sits on the terrain, level and still."""
    step = make_step(AF, DT_S)
    assert thrust_fraction < AF.hover_thrust_fraction
    start = spun_up(RigidBodyState.at_rest((3.0, 4.0, ground_down_m), 1.0), thrust_fraction)
    for s in run(step, start, (thrust_fraction,) * 4, 5.0, ground_down_m):
        assert s.pos_d_m == ground_down_m
        assert s.pos_ned_m[:2] == (3.0, 4.0)
        assert s.vel_ned_m_s == (0.0, 0.0, 0.0)
    assert quat_angle(s.quat, start.quat) < 1e-12


@pytest.mark.parametrize("drop_m", [0.5, 3.0, 10.0])
def test_a_dropped_vehicle_stops_on_the_ground(drop_m: float) -> None:
    step = make_step(AF, DT_S)
    tilted = ctl.quat_from_euler(0.1, -0.05, 0.3)
    start = RigidBodyState.at_rest((0.0, 0.0, -drop_m))._replace(
        qw=tilted[0], qx=tilted[1], qy=tilted[2], qz=tilted[3], vel_n_m_s=1.0
    )
    states = run(step, start, (0.0,) * 4, 3.0, 0.0)
    assert max(s.pos_d_m for s in states) == 0.0
    end = states[-1]
    assert end.vel_ned_m_s == (0.0, 0.0, 0.0)
    roll, pitch, yaw = ctl.euler_from_quat(end.quat)
    assert (roll, pitch) == pytest.approx((0.0, 0.0), abs=1e-12)
    assert yaw == pytest.approx(0.3, abs=0.01)


def test_lifting_off_the_ground_with_thrust_above_weight() -> None:
    step = make_step(AF, DT_S)
    h = AF.hover_thrust_fraction
    start = RigidBodyState.at_rest((0.0, 0.0, 0.0))
    end = run(step, start, (1.2 * h,) * 4, 2.0, 0.0)[-1]
    assert end.pos_d_m < -0.5
    assert end.vel_d_m_s < 0.0
