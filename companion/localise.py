"""Where is the victim? Estimators from ARVA readings.

Two estimators over the readings of one transmitter (channel):

- :func:`baseline_estimate`, the original work's eq. (11): p̂ = p_r + q_flux·d from the
  closest reading, the flux sign chosen pointing into the snow. Kept as the baseline to beat:
  right above a horizontal transmitter the field is horizontal and this misses by metres.
- :func:`fit_dipole`, a least-squares fit of the dipole model itself (position and moment
  direction) to every reading near the transmitter: each reading's distance (the receiver's
  own coarse/fine formula, so its biases cancel) and its flux axis (sign-invariant). It uses
  the whole approach and fine search, and reports its uncertainty from the fit's covariance.

The model mirrors the receiver's physics (eq. 3–7) independently of the simulator: the
companion knows the transceiver standard, not the simulator.
"""

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import least_squares

from companion.vehicle import ArvaReading, Quat, Vec3

KAPPA_EQ = 1.542
FINE_RANGE_M = 5.0
FOUR_PI = 4.0 * math.pi
# Assumed measurement noise: 5 % field strength → 1.7 % in distance (d ∝ |H|^-1/3), a few
# degrees of flux direction near the transmitter growing with the noise floor's share (80 m).
SIGMA_LOG_DISTANCE = 0.03
SIGMA_DIRECTION_RAD = 0.03
NOISE_FLOOR_RANGE_M = 80.0
FIT_MAX_DISTANCE_M = 20.0
MIN_UNCERTAINTY_M = 0.05


@dataclass(frozen=True)
class VictimEstimate:
    """A transmitter's estimated position (local NED) with its 1-σ uncertainty radius."""

    pos_ned_m: Vec3
    uncertainty_m: float
    moment_ned: Vec3 | None
    method: str
    n_readings: int


def _rotation_matrix(q: Quat) -> np.ndarray:
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def dipole_field(r: np.ndarray, m: np.ndarray) -> np.ndarray:
    """H = (3 (m·r̂) r̂ − m) / (4π r³) for rows of r (N×3) from the transmitter; m unit."""
    dist = np.linalg.norm(r, axis=1, keepdims=True)
    rhat = r / dist
    return (3.0 * (rhat @ m)[:, None] * rhat - m) / (FOUR_PI * dist**3)


def baseline_estimate(readings: Sequence[ArvaReading]) -> VictimEstimate:
    """Eq. (11) at the closest reading: receiver position + flux axis × distance."""
    best = min(readings, key=lambda r: r.distance_m)
    q = np.array(best.flux_ned)
    if q[2] < 0:  # the transmitter is buried: point the axis down, into the snow
        q = -q
    p = np.array(best.pos_ned_m) + q * best.distance_m
    return VictimEstimate(tuple(float(v) for v in p), best.distance_m, None, "eq11", 1)  # type: ignore[arg-type]


def full_field_distance(r: ArvaReading, fine_range_m: float = FINE_RANGE_M) -> float:
    """The reading's distance as the full field would give it (eq. 7 rather than eq. 6).

    In the coarse phase the receiver estimates the distance from its two horizontal antennas
    only, which overstates it when the field is steep (above an upright transmitter, up to
    "no signal" at 30 m). The flux axis in body axes says how steep: |H_xy| = |H|·√(fx²+fy²),
    so the full-field distance is d·(fx²+fy²)^(1/6).
    """
    if r.distance_m < fine_range_m:
        return r.distance_m
    fx, fy, _ = r.flux_body
    return r.distance_m * max(fx * fx + fy * fy, 1e-9) ** (1.0 / 6.0)


def _moment(theta: float, phi: float) -> np.ndarray:
    st = math.sin(theta)
    return np.array([st * math.cos(phi), st * math.sin(phi), math.cos(theta)])


class _Problem:
    """Residuals of the dipole model for one set of readings."""

    def __init__(
        self, readings: Sequence[ArvaReading], kappa_eq: float, fine_range_m: float
    ) -> None:
        self.pos = np.array([r.pos_ned_m for r in readings])
        self.rot_t = np.array([_rotation_matrix(r.attitude).T for r in readings])  # NED → body
        self.flux = np.array([r.flux_body for r in readings])
        self.dist = np.array([r.distance_m for r in readings])
        self.fine = self.dist < fine_range_m
        self.kappa = kappa_eq
        # Direction noise grows as the noise floor's share of the field: (d / 80 m)³.
        self.sigma_dir = SIGMA_DIRECTION_RAD + (self.dist / NOISE_FLOOR_RANGE_M) ** 3

    def predict(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p_t = x[:3]
        m = _moment(x[3], x[4])
        h_ned = dipole_field(self.pos - p_t, m)
        h_body = np.einsum("nij,nj->ni", self.rot_t, h_ned)
        full = np.linalg.norm(h_body, axis=1)
        horiz = np.linalg.norm(h_body[:, :2], axis=1)
        strength = np.where(self.fine, full, np.maximum(horiz, 1e-12))
        d_pred = np.cbrt(self.kappa / (FOUR_PI * strength))
        u_pred = h_body / np.maximum(full, 1e-15)[:, None]
        return d_pred, u_pred

    def residuals(self, x: np.ndarray) -> np.ndarray:
        d_pred, u_pred = self.predict(x)
        r_d = np.log(self.dist / d_pred) / SIGMA_LOG_DISTANCE
        sign = np.where(np.sum(self.flux * u_pred, axis=1) >= 0.0, 1.0, -1.0)
        r_u = (self.flux * sign[:, None] - u_pred) / self.sigma_dir[:, None]
        return np.concatenate([r_d, r_u.ravel()])


def fit_dipole(
    readings: Sequence[ArvaReading],
    *,
    kappa_eq: float = KAPPA_EQ,
    fine_range_m: float = FINE_RANGE_M,
    max_distance_m: float = FIT_MAX_DISTANCE_M,
    min_readings: int = 6,
    warm_start: VictimEstimate | None = None,
) -> VictimEstimate:
    """Least-squares dipole position and moment from one transmitter's readings.

    Falls back to the baseline when too few readings are near enough to constrain the five
    unknowns (each reading gives a distance and a direction: three equations).
    """
    near = [r for r in readings if r.has_signal and r.distance_m <= max_distance_m]
    if len(near) < min_readings:
        return baseline_estimate([r for r in readings if r.has_signal])
    problem = _Problem(near, kappa_eq, fine_range_m)
    base = np.array(baseline_estimate(near).pos_ned_m)
    closest = min(near, key=lambda r: r.distance_m)
    below = np.array(closest.pos_ned_m) + np.array([0.0, 0.0, closest.distance_m])
    # Several starts (eq. 11's point, the point below the closest reading; three moment axes):
    # the sign-free direction residual has local minima. A previous solution seeds one more.
    starts = [
        np.array([*p0, theta + 0.1, phi + 0.1])
        for p0 in (base, below)
        for theta, phi in ((0.0, 0.0), (math.pi / 2, 0.0), (math.pi / 2, math.pi / 2))
    ]
    if warm_start is not None and warm_start.moment_ned is not None:
        mx, my, mz = warm_start.moment_ned
        theta, phi = math.acos(max(-1.0, min(1.0, mz))), math.atan2(my, mx)
        starts = [np.array([*warm_start.pos_ned_m, theta, phi])]
    solutions = [
        least_squares(problem.residuals, x0, method="lm", x_scale=[1, 1, 1, 0.5, 0.5])
        for x0 in starts
    ]
    best = min(solutions, key=lambda sol: sol.cost)
    n_res, n_par = best.fun.size, best.x.size
    dof = max(n_res - n_par, 1)
    s2 = max(2.0 * best.cost / dof, 1.0)
    try:
        cov = np.linalg.inv(best.jac.T @ best.jac) * s2
        sigma = math.sqrt(max(float(np.trace(cov[:3, :3])), 0.0))
    except np.linalg.LinAlgError:
        sigma = float(closest.distance_m)
    p = best.x[:3]
    m = _moment(best.x[3], best.x[4])
    return VictimEstimate(
        (float(p[0]), float(p[1]), float(p[2])),
        max(sigma, MIN_UNCERTAINTY_M),
        (float(m[0]), float(m[1]), float(m[2])),
        "dipole-fit",
        len(near),
    )


def locate(
    readings: Sequence[ArvaReading], gps_h_acc_m: float, gps_v_acc_m: float
) -> tuple[VictimEstimate, VictimEstimate]:
    """A victim from its transmitter's readings: the dipole fit, and eq. (11) for comparison.

    The fit is relative to the vehicle's own position estimate, so its uncertainty adds the
    GNSS's (1-σ horizontal per axis, vertical) in quadrature.
    """
    fit = fit_dipole(readings)
    gnss = 2.0 * gps_h_acc_m**2 + gps_v_acc_m**2
    estimate = replace(fit, uncertainty_m=math.sqrt(fit.uncertainty_m**2 + gnss))
    return estimate, baseline_estimate([r for r in readings if r.has_signal])
