"""Is the stated uncertainty honest? The ± of simulated victims against their true positions.

Each victim is a scene of :mod:`tests.companion.test_localise` in the ``realistic`` world: the
simulator's receiver (with its per-antenna noise, transmitter spread, gain and alignment
errors) measures at the true pose, and the readings carry the position and attitude the
simulator's estimator gives the vehicle (GNSS wander, barometric drift, compass bias, tilt).
The companion knows none of it: it fits its own dipole model and adds the accuracies the
vehicle states (GPS_RAW_INT h_acc) or its configuration gives (navigation.height_sigma_m).

A stated 1-σ must hold 68 % ± 5 % of the errors on each axis, and the stated 95 % horizontal
radius at least 93 % of them (issue 8). ±5 % is three binomial standard deviations only from
about 800 victims on, and the share the stated σ holds in this world is about 71.5 % (the
README's calibration section says why), 1.5 points inside the band: ``make calibration`` runs
2,000 (``CALIBRATION_VICTIMS``, about five minutes), where one binomial standard deviation is
1 point. ``make test`` runs 240, and holds them to three standard deviations of 240 (±9 %): a
σ stated 25 % too small or too large fails either.
"""

import math
import os

import numpy as np

from companion.localise import locate
from sitl.estimator import NavErrors
from sitl.world import REALISM
from tests.companion.scripted import search_config
from tests.companion.test_localise import scene

VICTIMS = int(os.environ.get("CALIBRATION_VICTIMS", "240"))
ONE_SIGMA = 0.6827
BAND = max(0.05, 3.0 * math.sqrt(ONE_SIGMA * (1.0 - ONE_SIGMA) / VICTIMS))
"""68 % ± 5 %, or ± three binomial standard deviations where fewer victims cannot tell 5 %."""


def victims() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per victim: the error (NED), the stated 1-σ per axis, the stated 95 % radius."""
    world = REALISM["realistic"]
    nav = NavErrors.of(world.gps, world.estimator)
    height_sigma = search_config().height_sigma_m  # the companion's default
    err, sigma, radius = [], [], []
    for seed in range(VICTIMS):
        s = scene(1000 + seed, world.arva, nav)
        estimate, _ = locate(s.readings, world.gps.horizontal_m, height_sigma)
        err.append(np.array(estimate.pos_ned_m) - s.truth_ned_m)
        sigma.append(estimate.sigma_ned_m)
        radius.append(estimate.uncertainty_m)
    return np.array(err), np.array(sigma), np.array(radius)


def test_the_stated_uncertainty_holds_as_often_as_it_says() -> None:
    # One test, so that one worker computes the victims (each takes about 0.4 s).
    err, sigma, radius = victims()
    inside = np.mean(np.abs(err) <= sigma, axis=0)
    horizontal = np.hypot(err[:, 0], err[:, 1])
    in_radius = float(np.mean(horizontal <= radius))
    figures = f"{VICTIMS} victims: 1-σ holds {inside.round(3).tolist()} (N, E, D), r95 {in_radius}"
    # The stated 1-σ holds 68 % on each axis,
    assert np.all(np.abs(inside - ONE_SIGMA) <= BAND), figures
    # the stated 95 % radius at least 93 %, and it is not an empty promise (under 99 %),
    assert 0.93 - (BAND - 0.05) <= in_radius < 0.99, figures
    # and the radius is the Gaussian 95 % of the stated σ's: GNSS-dominated, close to circular,
    # where r95 = σ·√(−2 ln 0.05) = 2.448 σ.
    circular = np.sqrt(0.5 * (sigma[:, 0] ** 2 + sigma[:, 1] ** 2)) * math.sqrt(
        -2.0 * math.log(0.05)
    )
    np.testing.assert_allclose(radius, circular, rtol=0.05)
