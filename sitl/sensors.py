"""What the autopilot's sensors and estimator make of the true state: GPS error, wind.

Each model is a pure update of its state with an injected random generator, stepped by the
simulator at its own rate on the simulation clock.
"""

import math
from typing import NamedTuple

import numpy as np


class GaussMarkov3(NamedTuple):
    """A first-order Gauss–Markov error per axis (slowly wandering bias), metres or m/s."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0


def gauss_markov_step(
    state: GaussMarkov3,
    sigma: tuple[float, float, float],
    tau_s: float,
    dt_s: float,
    rng: np.random.Generator,
) -> GaussMarkov3:
    """Advance the process: stationary standard deviation ``sigma``, correlation ``tau_s``."""
    if tau_s <= 0.0:
        return GaussMarkov3()
    phi = math.exp(-dt_s / tau_s)
    k = math.sqrt(1.0 - phi * phi)
    w = rng.standard_normal(3)
    return GaussMarkov3(
        phi * state.x + k * sigma[0] * float(w[0]),
        phi * state.y + k * sigma[1] * float(w[1]),
        phi * state.z + k * sigma[2] * float(w[2]),
    )


def mean_wind_ned(speed_m_s: float, from_deg: float) -> tuple[float, float, float]:
    """The air's velocity (NED, m/s) for a wind of ``speed_m_s`` blowing from ``from_deg``."""
    a = math.radians(from_deg)
    return -speed_m_s * math.cos(a), -speed_m_s * math.sin(a), 0.0
