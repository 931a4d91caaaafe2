"""Where is the victim? The estimators against readings synthesised by the simulator's receiver.

The readings come from ``sitl.arva.ArvaReceiver`` (the dipole field, the coarse and fine
distance formulas, pulses, noise and the random sign of the flux axis), taken along the flight
a rescuer's drone makes: an approach from 25 m at 2–3 m above the snow, then a ±3 m cross over
the spot where the approach ended, with the body yawing and rocking a little. The companion's
estimators must find the transmitter from them without knowing anything of the simulator.
"""

import dataclasses
import itertools
import math
from dataclasses import dataclass

import numpy as np
import pytest

from companion.localise import (
    FINE_RANGE_M,
    KAPPA_EQ,
    VictimEstimate,
    _Problem,
    baseline_estimate,
    fit_dipole,
    full_field_distance,
)
from companion.vehicle import ArvaReading, quat_from_euler, rotate
from sitl.arva import (
    ArvaReceiver,
    dipole_field_ned,
    distance_coarse_m,
    distance_fine_m,
    noiseless,
)
from sitl.estimator import Estimator, NavErrors
from sitl.physics import RigidBodyState
from sitl.world import REALISM, ArvaSettings, Transmitter
from tests.companion.scripted import rotation

PAPER_MEAN_L1_M = 0.653
"""The original survey's mean L1 localisation error (10 runs × 4 victims)."""
SEEDS = range(20)
SENSOR_DT_S = 0.02
NAV_STEP_TICKS = 10  # 5 Hz, a GNSS fix rate


@dataclass(frozen=True)
class Scene:
    """One buried transmitter and the readings of one search flight over it."""

    truth_ned_m: np.ndarray
    moment_ned: np.ndarray
    readings: list[ArvaReading]


def unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.standard_normal(3)
    return v / np.linalg.norm(v)


def legs(points: list[np.ndarray], speed_m_s: float) -> list[np.ndarray]:
    """Positions every sensor tick along straight legs through ``points`` at ``speed_m_s``."""
    out = []
    for a, b in itertools.pairwise(points):
        n = max(1, round(np.linalg.norm(b - a) / speed_m_s / SENSOR_DT_S))
        out += [a + (b - a) * i / n for i in range(n)]
    return out


def scene(seed: int, settings: ArvaSettings, nav: NavErrors | None = None) -> Scene:
    """A transmitter at a random depth (0.5–2 m) and orientation; the flight over it.

    With ``nav``, the readings carry the position and attitude the vehicle's estimator would
    give (the simulator's :class:`~sitl.estimator.Estimator`, its own generator), while the
    receiver measures at the true pose; without, they carry the truth.
    """
    rng = np.random.default_rng(seed)
    estimator = None
    if nav is not None:
        gps_rng, nav_rng = np.random.default_rng([seed, 1]).spawn(2)
        estimator = Estimator(nav, gps_rng, nav_rng)
    depth = rng.uniform(0.5, 2.0)
    moment = unit(rng)
    truth = np.array([rng.uniform(-5.0, 5.0), rng.uniform(-5.0, 5.0), depth])  # flat snow at d=0
    period = rng.uniform(0.5, 1.3)  # EN 300 718: 0.9 ± 0.4 s
    transmitter = Transmitter(
        1, tuple(truth.tolist()), tuple(moment.tolist()), depth, period, rng.uniform(0, period)
    )
    receiver = ArvaReceiver([transmitter], settings, rng)
    height = rng.uniform(2.0, 3.0)
    heading = rng.uniform(-math.pi, math.pi)
    start = truth[:2] - 25.0 * np.array([math.cos(heading), math.sin(heading)])
    centre = truth[:2] + rng.uniform(-1.0, 1.0, 2)  # where the approach ends: near, not on it
    approach = legs([start, centre], 1.5)
    cross = legs(
        [centre + np.array(p) for p in ((0, 0), (3, 0), (-3, 0), (0, 0), (0, 3), (0, -3), (0, 0))],
        0.5,
    )
    readings = []
    for k, ne in enumerate(approach + cross):
        t = k * SENSOR_DT_S
        roll, pitch = rng.normal(0.0, 0.05, 2)
        yaw = heading + 0.6 * math.sin(0.3 * t)
        pos = (float(ne[0]), float(ne[1]), -height)
        if estimator is not None and k % NAV_STEP_TICKS == 0:
            # the same processes, stepped less often (faster)
            estimator.step(NAV_STEP_TICKS * SENSOR_DT_S, t, pos)
        for r in receiver.update(t, pos, rotation(roll, pitch, yaw)):
            if not r.has_signal:
                continue
            q = quat_from_euler(roll, pitch, yaw)
            reported_pos, reported_q = pos, q
            if estimator is not None:
                state = RigidBodyState(*pos, 0.0, 0.0, 0.0, *q, *(0.0,) * 7)
                reported_pos, reported_q = estimator.position(state), estimator.attitude(state)
            readings.append(
                ArvaReading(
                    t,
                    r.distance_m,
                    r.flux_body,
                    rotate(reported_q, r.flux_body),
                    r.n_in_range,
                    r.channel,
                    reported_pos,
                    reported_q,
                )
            )
    return Scene(truth, moment, readings)


def l1(estimate: VictimEstimate, truth: np.ndarray) -> float:
    return float(np.sum(np.abs(np.array(estimate.pos_ned_m) - truth)))


NOISELESS = noiseless(ArvaSettings())
SEED = REALISM["ideal"].arva  # the seed's: 5 % strength noise, a noise floor at the 80 m field
REALISTIC = ArvaSettings()  # and per-antenna noise, moment spread, gain and alignment errors
HARSH = REALISM["harsh"].arva


@pytest.mark.parametrize(
    ("settings", "mean_m", "worst_m"),
    [
        (NOISELESS, 0.01, 0.02),
        (SEED, 0.1, PAPER_MEAN_L1_M / 2),
        (REALISTIC, 0.15, PAPER_MEAN_L1_M / 2),
        (HARSH, 0.4, PAPER_MEAN_L1_M * 1.5),
    ],
    ids=["noise-free", "seed", "realistic", "harsh"],
)
def test_the_dipole_fit_finds_the_transmitter_and_beats_eq11(
    settings: ArvaSettings, mean_m: float, worst_m: float
) -> None:
    fit, base = [], []
    for seed in SEEDS:
        s = scene(seed, settings)
        estimate = fit_dipole(s.readings)
        assert estimate.method == "dipole-fit"
        fit.append(l1(estimate, s.truth_ned_m))
        base.append(l1(baseline_estimate(s.readings), s.truth_ned_m))
    assert np.mean(fit) < mean_m, fit
    assert max(fit) < worst_m, fit
    # The seed's eq. (11) misses by metres right above a horizontal transmitter: on average
    # the fit is far better, and it is better in (nearly) every single case.
    assert np.mean(fit) < 0.25 * np.mean(base), (fit, base)
    assert sum(f < b for f, b in zip(fit, base, strict=True)) >= len(fit) - 1


@pytest.mark.parametrize("drift", [0.0, 0.02])
def test_the_residuals_of_many_points_at_once_are_each_points_to_the_bit(drift: float) -> None:
    """The fit's Jacobian is taken in one batch (least_squares' workers): every row must be
    the residuals of its own point, bit for bit, or a fit would depend on how it was taken."""
    s = scene(4, REALISTIC)
    near = [r for r in s.readings if r.has_signal][:60]
    problem = _Problem(near, KAPPA_EQ, FINE_RANGE_M, drift)
    rng = np.random.default_rng(3)
    unknowns = 9 if drift else 7
    base = np.concatenate([s.truth_ned_m, [1.0, 0.5, 0.1, 0.02, 0.01, -0.01][: unknowns - 3]])
    points = [base + rng.normal(0.0, 2.0, unknowns) * rng.random() for _ in range(40)]
    points.append(base + np.array([0.0] * (unknowns - 1) + [1e-8]))  # a finite-difference step
    together = problem.map_residuals(problem.residuals, iter(points))
    for x, row in zip(points, together, strict=True):
        one = problem.residuals(x)
        assert row.shape == one.shape
        assert row.tobytes() == one.tobytes()


@pytest.mark.parametrize("seed", [3, 7])
def test_the_fit_recovers_the_moment_axis_noise_free(seed: int) -> None:
    s = scene(seed, NOISELESS)
    estimate = fit_dipole(s.readings)
    assert estimate.moment_ned is not None
    # The moment is an axis, like the flux: its sign is not observable.
    assert abs(float(np.dot(estimate.moment_ned, s.moment_ned))) > 0.999


@pytest.mark.parametrize("seed", [0, 5, 9])
def test_the_fit_does_not_depend_on_the_flux_signs(seed: int) -> None:
    """A 457 kHz field is measured up to its sign: flipping any flux axis changes nothing."""
    s = scene(seed, REALISTIC)
    flips = np.random.default_rng(100 + seed).random(len(s.readings)) < 0.5
    flipped = [
        dataclasses.replace(
            r,
            flux_body=tuple(-c for c in r.flux_body),  # type: ignore[arg-type]
            flux_ned=tuple(-c for c in r.flux_ned),  # type: ignore[arg-type]
        )
        if flip
        else r
        for r, flip in zip(s.readings, flips, strict=True)
    ]
    a, b = fit_dipole(s.readings), fit_dipole(flipped)
    np.testing.assert_allclose(a.pos_ned_m, b.pos_ned_m, atol=1e-6)
    assert a.uncertainty_m == pytest.approx(b.uncertainty_m, rel=1e-6)
    np.testing.assert_allclose(
        baseline_estimate(s.readings).pos_ned_m, baseline_estimate(flipped).pos_ned_m, atol=1e-9
    )


@pytest.mark.parametrize("seed", range(6))
def test_full_field_distance_turns_a_coarse_reading_into_the_full_field_value(seed: int) -> None:
    rng = np.random.default_rng(seed)
    moment = unit(rng)
    for _ in range(20):
        r_ned = unit(rng) * rng.uniform(6.0, 40.0)  # receiver → transmitter
        roll, pitch, yaw = rng.normal(0.0, 0.1), rng.normal(0.0, 0.1), rng.uniform(-3, 3)
        R = np.array(rotation(roll, pitch, yaw))
        h_body = R.T @ np.array(dipole_field_ned(r_ned, moment))
        coarse = distance_coarse_m(h_body, KAPPA_EQ)
        fine = distance_fine_m(h_body, KAPPA_EQ)
        if coarse < FINE_RANGE_M or coarse > 50.0:
            continue  # only coarse-phase readings are corrected
        flux = h_body / np.linalg.norm(h_body) * rng.choice([-1.0, 1.0])
        q = quat_from_euler(roll, pitch, yaw)
        fb = (float(flux[0]), float(flux[1]), float(flux[2]))
        reading = ArvaReading(0.0, coarse, fb, rotate(q, fb), 1, 1, (0.0, 0.0, -10.0), q)
        assert coarse >= fine
        assert full_field_distance(reading) == pytest.approx(fine, rel=1e-9)


def test_full_field_distance_leaves_fine_readings_alone() -> None:
    q = quat_from_euler(0.0, 0.0, 0.0)
    steep = ArvaReading(0.0, 3.2, (0.0, 0.0, 1.0), (0.0, 0.0, 1.0), 1, 1, (0.0, 0.0, -2.0), q)
    assert full_field_distance(steep) == 3.2


def test_uncertainty_grows_with_the_noise() -> None:
    # Four scenes a level: the noisy fits try every start (about 3 s each), and four already
    # put the mean's growth (0.14 m to 0.34 m) far beyond the scenes' own spread.
    levels = (0.0, 0.2, 0.5, 1.0)
    mean_uncertainty = []
    for noise in levels:
        settings = dataclasses.replace(REALISTIC, relative_noise=noise)
        mean_uncertainty.append(
            np.mean([fit_dipole(scene(seed, settings).readings).uncertainty_m for seed in range(4)])
        )
    assert all(a <= b for a, b in itertools.pairwise(mean_uncertainty)), mean_uncertainty
    assert mean_uncertainty[-1] > 2.0 * mean_uncertainty[0], mean_uncertainty


@pytest.mark.parametrize("n", [1, 3, 5])
def test_too_few_readings_fall_back_to_eq11(n: int) -> None:
    s = scene(4, REALISTIC)
    near = sorted(s.readings, key=lambda r: r.distance_m)[:n]
    estimate = fit_dipole(near)
    assert estimate.method == "eq11"
    assert estimate.pos_ned_m == baseline_estimate(near).pos_ned_m


def test_readings_beyond_the_fit_range_do_not_count() -> None:
    s = scene(2, REALISTIC)
    far = [r for r in s.readings if r.distance_m > 20.0]
    assert len(far) >= 6
    assert fit_dipole(far).method == "eq11"


@pytest.mark.parametrize("seed", [1, 8])
def test_eq11_points_into_the_snow(seed: int) -> None:
    s = scene(seed, REALISTIC)
    estimate = baseline_estimate(s.readings)
    closest = min(s.readings, key=lambda r: r.distance_m)
    assert estimate.pos_ned_m[2] >= closest.pos_ned_m[2]
    assert math.dist(estimate.pos_ned_m, closest.pos_ned_m) == pytest.approx(closest.distance_m)
