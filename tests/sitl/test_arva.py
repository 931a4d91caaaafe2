"""The ARVA receiver against the physics: dipole field, distance, attitude, pulses, marking."""

import dataclasses
import math
from collections.abc import Sequence

import numpy as np
import pytest

from sitl.arva import (
    ArvaReading,
    ArvaReceiver,
    dipole_field_ned,
    distance_coarse_m,
    distance_fine_m,
    noiseless,
)
from sitl.world import REALISM, ArvaSettings, Transmitter, build_world, load_world_config

KAPPA = 1.542
# (κ / √(1 + 3cos²θ))^(1/3), θ = 0 (on the axis) and 90° (equatorial): −8.3 % and +15.5 %.
LOW = (KAPPA / 2.0) ** (1 / 3)
HIGH = KAPPA ** (1 / 3)
IDENTITY = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
Matrix = Sequence[Sequence[float]] | np.ndarray
DT_S = 0.02  # the simulator's 50 Hz sensor tick


def rotation(roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    """Body (FRD) → NED for aerospace Z-Y-X Euler angles."""
    r, p, y = np.radians([roll_deg, pitch_deg, yaw_deg])
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    return rz @ ry @ rx


def unit(v: Sequence[float] | np.ndarray) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    return a / np.linalg.norm(a)


def random_unit(rng: np.random.Generator) -> np.ndarray:
    return unit(rng.standard_normal(3))


def tx(
    channel: int = 1,
    pos: Sequence[float] = (0.0, 0.0, 0.0),
    moment: Sequence[float] | np.ndarray = (1.0, 0.0, 0.0),
    period: float = 1.0,
    first: float = 0.0,
) -> Transmitter:
    m = unit(moment).tolist()
    n, e, d = (float(v) for v in pos)
    return Transmitter(channel, (n, e, d), (m[0], m[1], m[2]), 0.0, period, first)


def textbook_field(r: np.ndarray, m: np.ndarray) -> np.ndarray:
    """H = (3 r̂ (r̂·m) − m) / (4π r³), the dipole field written the other way."""
    r = np.asarray(r, dtype=float)
    d = np.linalg.norm(r)
    rh = r / d
    return (3 * rh * (rh @ m) - m) / (4 * math.pi * d**3)


def one_reading(
    transmitter: Transmitter,
    pos: Sequence[float],
    R: Matrix = IDENTITY,
    settings: ArvaSettings | None = None,
    seed: int = 0,
) -> ArvaReading:
    """The reading of the transmitter's first pulse (at switch-on), noise-free by default."""
    receiver = ArvaReceiver(
        [transmitter], settings or noiseless(ArvaSettings()), np.random.default_rng(seed)
    )
    (reading,) = receiver.update(transmitter.first_pulse_s, pos, R)
    return reading


# -- the dipole field ----------------------------------------------------------------------------


@pytest.mark.parametrize("r_m", [0.5, 2.0, 10.0, 50.0])
def test_on_axis_field_is_twice_the_moment_over_4_pi_r3_and_along_it(r_m: float) -> None:
    rng = np.random.default_rng(int(r_m * 10))
    for _ in range(10):
        m = random_unit(rng)
        for side in (1.0, -1.0):
            h = np.array(dipole_field_ned(side * r_m * m, m))
            assert np.linalg.norm(h) == pytest.approx(2.0 / (4 * math.pi * r_m**3), rel=1e-12)
            np.testing.assert_allclose(unit(h), m, atol=1e-12)


@pytest.mark.parametrize("r_m", [0.5, 2.0, 10.0, 50.0])
def test_equatorial_field_is_the_moment_over_4_pi_r3_against_it(r_m: float) -> None:
    rng = np.random.default_rng(int(r_m * 10) + 1)
    for _ in range(10):
        m = random_unit(rng)
        perp = unit(np.cross(m, rng.standard_normal(3)))
        h = np.array(dipole_field_ned(r_m * perp, m))
        assert np.linalg.norm(h) == pytest.approx(1.0 / (4 * math.pi * r_m**3), rel=1e-12)
        np.testing.assert_allclose(unit(h), -m, atol=1e-12)


def test_field_falls_off_as_inverse_cube_and_matches_the_textbook_form() -> None:
    rng = np.random.default_rng(7)
    for _ in range(200):
        r = rng.uniform(-40, 40, 3)
        m = random_unit(rng) * rng.uniform(0.5, 2.0)
        h1 = np.array(dipole_field_ned(r, m))
        np.testing.assert_allclose(h1, textbook_field(r, m), rtol=1e-12, atol=0)
        np.testing.assert_allclose(np.array(dipole_field_ned(2 * r, m)), h1 / 8, rtol=1e-12)
        np.testing.assert_allclose(np.array(dipole_field_ned(-r, m)), h1, rtol=1e-12)


def test_field_at_the_transmitter_is_refused() -> None:
    with pytest.raises(ValueError, match="singular"):
        dipole_field_ned((0.0, 0.0, 0.0), (1.0, 0.0, 0.0))


# -- distance estimates --------------------------------------------------------------------------


def test_kappa_is_the_mean_field_factor_over_the_angle_to_the_moment() -> None:
    # κ = mean of √(1 + 3cos²θ) for θ uniform in [0, 90°] (the public ARVA plugin's value).
    # Over directions uniform on the sphere (cos θ uniform) the mean is lower, 1.380.
    theta = np.linspace(0.0, math.pi / 2, 200_001)
    factor = np.sqrt(1 + 3 * np.cos(theta) ** 2)
    assert np.trapezoid(factor, theta) / (math.pi / 2) == pytest.approx(KAPPA, abs=1e-3)
    u = np.linspace(0.0, 1.0, 200_001)
    assert np.trapezoid(np.sqrt(1 + 3 * u**2), u) == pytest.approx(1.380, abs=1e-3)
    assert abs(LOW - (1 - 0.083)) < 1e-3 and abs(HIGH - (1 + 0.155)) < 1e-3


def test_full_field_distance_is_within_minus_8_plus_16_percent_for_any_orientation() -> None:
    rng = np.random.default_rng(1)
    ratios = []
    for _ in range(2000):
        m = random_unit(rng)
        r = random_unit(rng) * rng.uniform(0.3, 50.0)
        R = rotation(*rng.uniform(-180, 180, 3))
        h_body = R.T @ np.array(dipole_field_ned(r, m))
        true_m = float(np.linalg.norm(r))
        fine = distance_fine_m(h_body, KAPPA)
        coarse = distance_coarse_m(h_body, KAPPA)
        ratios.append(fine / true_m)
        assert LOW - 1e-9 <= fine / true_m <= HIGH + 1e-9
        assert coarse >= fine * (1 - 1e-12)  # two antennas see less of the field, never more
    assert min(ratios) < LOW + 0.01 and max(ratios) > HIGH - 0.01  # the bounds are attained
    assert LOW >= 0.915 and HIGH <= 1.16


@pytest.mark.parametrize("angle_deg", [0.0, 30.0, 60.0, 90.0])
def test_full_field_distance_on_axis_and_equator_are_the_bounds(angle_deg: float) -> None:
    m = np.array([0.0, 0.0, 1.0])
    a = math.radians(angle_deg)
    r = 12.0 * np.array([math.sin(a), 0.0, math.cos(a)])
    expected = 12.0 * (KAPPA / math.sqrt(1 + 3 * math.cos(a) ** 2)) ** (1 / 3)
    assert distance_fine_m(dipole_field_ned(r, m), KAPPA) == pytest.approx(expected, rel=1e-12)


def test_coarse_distance_equals_the_full_one_when_the_body_field_is_horizontal() -> None:
    rng = np.random.default_rng(2)
    for _ in range(50):
        m, r = random_unit(rng), random_unit(rng) * rng.uniform(5, 50)
        h = np.array(dipole_field_ned(r, m))
        # an attitude whose body z axis is perpendicular to the field
        z_body = unit(np.cross(h, rng.standard_normal(3)))
        x_body = unit(np.cross(z_body, rng.standard_normal(3)))
        R = np.column_stack([x_body, np.cross(z_body, x_body), z_body])
        h_body = R.T @ h
        assert abs(h_body[2]) < 1e-12 * np.linalg.norm(h)
        assert distance_coarse_m(h_body, KAPPA) == pytest.approx(distance_fine_m(h_body, KAPPA))


def test_vertical_body_field_gives_no_coarse_distance() -> None:
    assert distance_coarse_m((0.0, 0.0, 1e-4), KAPPA) == math.inf


def test_receiver_uses_the_fine_formula_near_and_the_coarse_one_further() -> None:
    m = unit([1.0, 0.5, 0.7])
    R = rotation(10, -5, 40)
    for dist_m, formula in ((3.0, distance_fine_m), (20.0, distance_coarse_m)):
        t = tx(pos=(dist_m * 0.6, dist_m * 0.8, 0.0), moment=m)
        reading = one_reading(t, (0.0, 0.0, 0.0), R)
        h_body = R.T @ np.array(dipole_field_ned(t.pos_ned_m, m))
        assert reading.distance_m == pytest.approx(formula(h_body, KAPPA), rel=1e-12)
        assert reading.distance_m == pytest.approx(dist_m, rel=0.2)


# -- attitude --------------------------------------------------------------------------------------

ATTITUDES = [
    (0, 0, 0),
    (0, 0, 90),
    (0, 0, 180),
    (0, 0, -135),
    (20, -15, 60),
    (-30, 25, -100),
    (5, 40, 170),
]


@pytest.mark.parametrize("attitude", ATTITUDES, ids=str)
@pytest.mark.parametrize("dist_m", [3.0, 25.0])
def test_body_reading_rotated_back_is_the_ned_field_for_any_attitude(
    attitude: tuple[float, float, float], dist_m: float
) -> None:
    m = unit([0.3, -0.8, 0.5])
    pos_t = np.array([0.6, 0.0, 0.8]) * dist_m
    t = tx(pos=tuple(pos_t), moment=m)
    R = rotation(*attitude)
    reading = one_reading(t, (0.0, 0.0, 0.0), R)
    flux_ned = R @ np.array(reading.flux_body)
    h_ned = unit(dipole_field_ned(pos_t, m))
    # the antennas measure the field only up to its sign
    assert abs(float(flux_ned @ h_ned)) == pytest.approx(1.0, abs=1e-12)
    assert np.linalg.norm(reading.flux_body) == pytest.approx(1.0)


def test_yawing_does_not_change_the_field_or_the_distance() -> None:
    m = unit([1.0, 0.2, -0.4])
    t = tx(pos=(20.0, 5.0, 3.0), moment=m)
    distances = set()
    for yaw in range(-180, 180, 15):
        R = rotation(0, 0, yaw)
        reading = one_reading(t, (0.0, 0.0, 0.0), R)
        flux_ned = R @ np.array(reading.flux_body)
        np.testing.assert_allclose(np.abs(flux_ned), np.abs(unit(dipole_field_ned(t.pos_ned_m, m))))
        distances.add(round(reading.distance_m, 9))
    assert len(distances) == 1


# -- following the flux ----------------------------------------------------------------------------


def estimate(r_ned_m: np.ndarray, m: np.ndarray) -> float:
    """Noise-free full-field distance estimate (eq. 7), metres."""
    return distance_fine_m(dipole_field_ned(r_ned_m, m), KAPPA)


def test_following_the_flux_axis_from_within_range_reaches_the_transmitter() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        pos_t = rng.uniform(-5, 5, 3)
        m = random_unit(rng)
        p = pos_t + random_unit(rng) * rng.uniform(3.0, 50.0)
        for _ in range(3000):
            h = dipole_field_ned(pos_t - p, m)
            d_est = estimate(pos_t - p, m)
            if d_est < 0.3:
                break
            q = unit(h) * rng.choice([-1.0, 1.0])  # the axis, sign unknown
            step = min(max(0.02 * d_est, 0.01), 1.0)
            ahead, behind = p + step * q, p - step * q
            p = ahead if estimate(pos_t - ahead, m) < estimate(pos_t - behind, m) else behind
        assert np.linalg.norm(p - pos_t) < 1.0


# -- range, pulses, locking ------------------------------------------------------------------------


def run(
    receiver: ArvaReceiver,
    seconds: float,
    pos: Sequence[float] = (0.0, 0.0, 0.0),
    R: Matrix = IDENTITY,
    start_s: float = 0.0,
) -> list[ArvaReading]:
    """Readings of ``seconds`` of 50 Hz updates at a fixed pose (ticks as integers)."""
    out: list[ArvaReading] = []
    first_tick = round(start_s / DT_S)
    for k in range(first_tick, first_tick + round(seconds / DT_S)):
        out.extend(receiver.update(k * DT_S, pos, R))
    return out


@pytest.mark.parametrize("seed", range(3))
def test_no_signal_beyond_range(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for settings in (noiseless(ArvaSettings()), ArvaSettings()):
        for _ in range(5):
            t = tx(pos=tuple(random_unit(rng) * 60.0), moment=random_unit(rng), period=0.5)
            receiver = ArvaReceiver([t], settings, rng)
            readings = run(receiver, 10.0, R=rotation(*rng.uniform(-30, 30, 3)))
            assert readings
            for r in readings:
                assert (r.distance_m, r.flux_body, r.n_in_range, r.channel) == (
                    -1.0,
                    (0.0, 0.0, 0.0),
                    0,
                    -1,
                )
            times = [r.time_s for r in readings]
            # "no signal" about once a second, not every tick
            assert len(readings) == pytest.approx(10, abs=1)
            assert min(np.diff(times)) >= 1.0 - 1e-9


def test_no_transmitters_gives_periodic_no_signal() -> None:
    readings = run(ArvaReceiver([], ArvaSettings(), np.random.default_rng()), 5.0)
    assert [r.time_s for r in readings] == pytest.approx([0.0, 1.0, 2.0, 3.0, 4.0])
    assert all(r.channel == -1 and r.n_in_range == 0 for r in readings)


@pytest.mark.parametrize("seed", range(4))
def test_readings_come_only_on_the_locked_transmitters_pulses(seed: int) -> None:
    rng = np.random.default_rng(seed)
    period = rng.uniform(0.5, 1.3)
    first = rng.uniform(0, period)
    t = tx(pos=(8.0, 6.0, 2.0), moment=random_unit(rng), period=period, first=first)
    receiver = ArvaReceiver([t], ArvaSettings(), rng)
    seconds = 20.0
    readings = run(receiver, seconds)
    pulses = first + period * np.arange(int((seconds - first) / period) + 1)
    pulses = pulses[pulses <= seconds - DT_S]
    signal = [r for r in readings if r.channel == 1]
    assert len(signal) == len(pulses)
    for r, pulse in zip(signal, pulses, strict=True):
        assert pulse <= r.time_s < pulse + DT_S + 1e-9  # the first tick at or after the pulse
    assert all(r.n_in_range == 1 for r in signal)
    # before the first pulse the receiver says "no signal" once, then keeps quiet
    assert [r.channel for r in readings if r.time_s < first] in ([], [-1])
    assert all(r.channel == 1 for r in readings if r.time_s > first)


def test_world_periods_follow_en_300_718() -> None:
    world = build_world(load_world_config(), np.random.default_rng(8))
    for t in world.transmitters:
        assert 0.5 <= t.period_s <= 1.3


def two_victims(near_m: float = 10.0, far_m: float = 20.0) -> list[Transmitter]:
    # moments along north: the one north is on its axis, the one east on its equator — both
    # fields horizontal for a level receiver at the origin
    return [
        tx(1, pos=(near_m, 0.0, 2.0), moment=(1, 0, 0), period=0.7, first=0.1),
        tx(2, pos=(0.0, far_m, 2.0), moment=(1, 0, 0), period=1.1, first=0.4),
    ]


def test_marking_hands_over_to_the_next_strongest_and_counts_both() -> None:
    receiver = ArvaReceiver(two_victims(), noiseless(ArvaSettings()), np.random.default_rng(0))
    readings = run(receiver, 3.0)
    locked = [r for r in readings if r.channel != -1]
    assert {r.channel for r in locked} == {1}
    assert locked[-1].n_in_range == 2
    assert locked[-1].distance_m == pytest.approx(10.0, rel=0.1)

    assert receiver.mark(1)
    readings = run(receiver, 3.0, start_s=3.0)
    assert {r.channel for r in readings if r.channel != -1} == {2}
    assert all(r.n_in_range == 2 for r in readings)
    assert readings[-1].distance_m == pytest.approx(20.0, rel=0.2)

    assert receiver.mark(2)
    assert receiver.locked_channel == -1
    readings = run(receiver, 3.0, start_s=6.0)
    assert readings[0].time_s == pytest.approx(6.0)  # the loss is announced at once
    assert all((r.channel, r.distance_m, r.n_in_range) == (-1, -1.0, 2) for r in readings)

    receiver.unmark_all()
    readings = run(receiver, 3.0, start_s=9.0)
    assert {r.channel for r in readings if r.channel != -1} == {1}


def test_marking_an_unknown_channel_is_refused() -> None:
    receiver = ArvaReceiver(two_victims(), ArvaSettings(), np.random.default_rng(0))
    assert not receiver.mark(3)
    assert receiver.marked_channels == frozenset()


def test_lock_moves_to_a_much_stronger_transmitter() -> None:
    # channel 2 pulses later but is 27 times stronger: the lock moves to it
    receiver = ArvaReceiver(
        two_victims(near_m=30.0, far_m=10.0), noiseless(ArvaSettings()), np.random.default_rng(0)
    )
    readings = [r for r in run(receiver, 3.0) if r.channel != -1]
    assert readings[0].channel == 1
    assert readings[-1].channel == 2
    assert receiver.locked_channel == 2


def test_lock_does_not_flip_between_two_equally_strong_transmitters() -> None:
    receiver = ArvaReceiver(
        two_victims(near_m=20.0, far_m=20.0 * 2 ** (1 / 3)),
        ArvaSettings(),
        np.random.default_rng(1),
    )
    channels = [r.channel for r in run(receiver, 60.0) if r.channel != -1]
    assert len(channels) > 50
    assert len(set(channels)) == 1


# -- noise and determinism ---------------------------------------------------------------------


SEED_RECEIVER = REALISM["ideal"].arva  # 5 % strength noise and the floor, nothing else


def test_reading_noise_is_realistic() -> None:
    # moment along north, receiver level: a field with horizontal components (coarse phase)
    t = tx(pos=(6.0, 8.0, 0.0), moment=(1.0, 0.0, 0.0), period=0.5)
    receiver = ArvaReceiver([t], SEED_RECEIVER, np.random.default_rng(5))
    readings = run(receiver, 200.0)
    distances = np.array([r.distance_m for r in readings])
    flux = np.array([r.flux_body for r in readings])
    assert len(readings) == 400
    # 5 % on the field is 5 % / 3 on the distance (d ∝ |H|^(-1/3)); the floor is 0.2 % at 10 m
    assert distances.std() / distances.mean() == pytest.approx(0.05 / 3, rel=0.2)
    truth = unit(dipole_field_ned(t.pos_ned_m, t.moment_ned))
    cosines = flux @ truth
    assert np.degrees(np.arccos(np.minimum(np.abs(cosines), 1.0))).max() < 1.0
    assert 0.4 < np.mean(cosines > 0) < 0.6  # the sign is a fair coin


def _angles_deg(readings: list[ArvaReading], truth: np.ndarray) -> np.ndarray:
    flux = np.array([r.flux_body for r in readings])
    return np.degrees(np.arccos(np.minimum(np.abs(flux @ truth), 1.0)))


def test_antenna_noise_makes_the_direction_noisy() -> None:
    t = tx(pos=(6.0, 8.0, 0.0), moment=(1.0, 0.0, 0.0), period=0.5)
    settings = dataclasses.replace(noiseless(ArvaSettings()), antenna_noise=0.03)
    readings = run(ArvaReceiver([t], settings, np.random.default_rng(5)), 200.0)
    angles = _angles_deg(readings, unit(dipole_field_ned(t.pos_ned_m, t.moment_ned)))
    # 3 % of the strength on each antenna: 3 % of a radian on each of two axes (2.4 deg rms).
    assert 1.5 < float(np.sqrt(np.mean(angles**2))) < 3.5


def test_misalignment_and_gain_are_fixed_per_unit() -> None:
    t = tx(pos=(6.0, 8.0, 0.0), moment=(1.0, 0.0, 0.0), period=0.5)
    settings = dataclasses.replace(noiseless(ArvaSettings()), misalignment_deg=1.0, gain_error=0.02)
    truth = unit(dipole_field_ned(t.pos_ned_m, t.moment_ned))
    biases = []
    for seed in range(20):
        angles = _angles_deg(
            run(ArvaReceiver([t], settings, np.random.default_rng(seed)), 5.0), truth
        )
        assert np.ptp(angles) < 1e-9  # the same error on every reading of one unit
        biases.append(float(angles[0]))
    assert 0.3 < float(np.median(biases)) < 4.0  # and a different one on each unit


def test_moment_spread_changes_distance_per_transmitter() -> None:
    transmitters = [tx(c, pos=(3.0 * c, 0.0, 0.0)) for c in range(1, 201)]
    settings = dataclasses.replace(noiseless(ArvaSettings()), moment_spread=0.1)
    receiver = ArvaReceiver(transmitters, settings, np.random.default_rng(3))
    scale = np.array(receiver.moment_scale)
    assert scale.std() == pytest.approx(0.1, rel=0.2)
    assert scale.mean() == pytest.approx(1.0, abs=0.03)
    # A stronger transmitter reads closer: d ∝ (κ / |H|)^(1/3), |H| ∝ scale.
    one = ArvaReceiver(transmitters[:1], settings, np.random.default_rng(3))
    nominal = ArvaReceiver(transmitters[:1], noiseless(ArvaSettings()), np.random.default_rng(3))
    d = run(one, 3.0)[0].distance_m
    d0 = run(nominal, 3.0)[0].distance_m
    assert d == pytest.approx(d0 / one.moment_scale[0] ** (1.0 / 3.0), rel=1e-9)


def test_motor_current_raises_the_noise_floor() -> None:
    t = tx(pos=(30.0, 0.0, 0.0), moment=(1.0, 0.0, 0.0), period=0.5)
    settings = dataclasses.replace(
        noiseless(ArvaSettings()), noise_floor_range_m=80.0, current_noise_a=40.0
    )

    def spread(current_a: float) -> float:
        receiver = ArvaReceiver([t], settings, np.random.default_rng(7))
        readings = [
            r
            for k in range(1, 801)
            for r in receiver.update(0.25 * k, (0.0, 0.0, 0.0), np.eye(3), current_a)
        ]
        return float(np.std([r.distance_m for r in readings if r.has_signal]))

    # The floor's amplitude is 1 + I / current_noise_a (40 A): twice at 40 A.
    assert spread(40.0) / spread(0.0) == pytest.approx(2.0, rel=0.15)


def test_noiseless_settings() -> None:
    s = noiseless(ArvaSettings(range_m=40.0))
    assert (s.relative_noise, s.noise_floor_range_m, s.range_m) == (0.0, math.inf, 40.0)


def mission_readings(world_seed: int, receiver_seed: int) -> list[ArvaReading]:
    world = build_world(load_world_config(), np.random.default_rng(world_seed))
    receiver = ArvaReceiver(world.transmitters, world.arva, np.random.default_rng(receiver_seed))
    out = []
    for k in range(50 * 120):  # fly east along the middle of the area at 5 m/s, 10 m up
        s = k * DT_S
        out.extend(receiver.update(s, (95.0, -150.0 + 2.5 * s, -10.0), rotation(0, 5, 90 + s)))
    return out


def test_same_seed_same_readings_other_seed_other_readings() -> None:
    a = mission_readings(1, 10)
    assert a == mission_readings(1, 10)
    assert any(r.channel != -1 for r in a)
    b = mission_readings(1, 11)
    assert [r.distance_m for r in a] != [r.distance_m for r in b]


def test_time_must_not_go_backwards() -> None:
    receiver = ArvaReceiver(two_victims(), ArvaSettings(), np.random.default_rng())
    receiver.update(1.0, (0.0, 0.0, 0.0), IDENTITY)
    with pytest.raises(ValueError, match="backwards"):
        receiver.update(0.5, (0.0, 0.0, 0.0), IDENTITY)


def test_duplicate_channels_are_refused() -> None:
    with pytest.raises(ValueError, match="unique"):
        ArvaReceiver([tx(1), tx(1, pos=(1.0, 0.0, 0.0))], ArvaSettings(), np.random.default_rng())
