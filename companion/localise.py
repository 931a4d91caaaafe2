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

import inspect
import math
from collections.abc import Callable, Iterable, Sequence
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
SIGMA_HEADING_RAD = math.radians(5.0)
"""What the companion assumes of the vehicle's heading: a compass bias within about ±5°,
fitted with this prior (it turns every flux direction the vehicle reports by as much)."""
SIGMA_LOG_MOMENT = 0.3
"""What the companion assumes of a transmitter's strength: within about ±30 % of the nominal
1 A·m² (its moment is fitted, with this prior, not taken as nominal)."""


N_START_READINGS = 4
"""The fit starts from eq. 11's point of this many of the closest readings."""
GOOD_FIT_CHI2 = 5.0
"""A fit whose reduced χ² is below this explains the readings: no further start is tried (the
local minima of the sign-free residual lie at tens to hundreds)."""
P_RADIUS = 0.95
"""The probability the stated horizontal radius (``uncertainty_m``) holds."""
GNSS_ERROR_TIME_S = 60.0
"""What the companion assumes of its GNSS error's correlation time: an uncorrected receiver's
error (multipath, ionosphere, satellite geometry) wanders over a minute or more. Within the
minute or two one victim's readings span it is not a constant offset but drifts, which bends
the geometry the fit sees: the fit takes the drift's rate as two unknowns, with the prior
:func:`drift_rate_sigma` gives."""


@dataclass(frozen=True)
class VictimEstimate:
    """A transmitter's estimated position (local NED) and how sure it is.

    Attributes:
        pos_ned_m: the estimate, local NED metres.
        uncertainty_m: the horizontal radius about it that holds the transmitter with
            :data:`P_RADIUS` (95 %) probability, metres: where to probe.
        moment_ned: the fitted moment's axis (unit; its sign is not observable), or None.
        method: ``dipole-fit`` or ``eq11``.
        n_readings: readings the estimate used.
        sigma_ned_m: 1-σ per axis (north, east, down), metres.
        moment_scale: the fitted moment over the nominal 1 A·m².
    """

    pos_ned_m: Vec3
    uncertainty_m: float
    moment_ned: Vec3 | None
    method: str
    n_readings: int
    sigma_ned_m: Vec3 = (math.nan, math.nan, math.nan)
    moment_scale: float = 1.0

    @property
    def sigma_radius_m(self) -> float:
        """The 1-σ radius in three dimensions, √(σ_N² + σ_E² + σ_D²), metres."""
        return math.sqrt(sum(s * s for s in self.sigma_ned_m))


def horizontal_radius_m(cov_ne_m2: np.ndarray, p: float = P_RADIUS) -> float:
    """The radius of the circle about the mean that holds probability ``p`` of a 2-D Gaussian
    of covariance ``cov_ne_m2`` (2×2), metres.

    In polar coordinates the probability within r is (1/2π√det) ∫ (1 − e^(−r² c(θ)/2)) / c(θ)
    dθ with c(θ) = uᵀΣ⁻¹u along u = (cos θ, sin θ): integrated on a fixed grid, solved for r
    by bisection. A circular Gaussian of σ per axis gives σ·√(−2 ln(1 − p)) (2.448 σ at 95 %).
    """
    cov = np.asarray(cov_ne_m2, dtype=float)
    det = float(np.linalg.det(cov))
    if not det > 0.0:
        return math.sqrt(max(float(np.trace(cov)), 0.0)) * math.sqrt(-2.0 * math.log(1.0 - p))
    theta = (np.arange(720) + 0.5) * (2.0 * math.pi / 720)
    u = np.stack([np.cos(theta), np.sin(theta)])
    c = np.einsum("in,ij,jn->n", u, np.linalg.inv(cov), u)

    def prob(r: float) -> float:
        return float(np.mean((1.0 - np.exp(-0.5 * r * r * c)) / c)) / math.sqrt(det)

    lo, hi = 0.0, 10.0 * math.sqrt(float(np.trace(cov)))
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if prob(mid) < p else (lo, mid)
    return hi


def _rotation_matrix(q: Quat) -> np.ndarray:
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _row_norms(a: np.ndarray, keepdims: bool = False) -> np.ndarray:
    """``np.linalg.norm(a, axis=1)``, computed as numpy computes it (the same ufuncs, so the
    same doubles) without its argument handling: the fits call it thousands of times."""
    squares = a * a
    sums = (
        np.add.reduce(squares, axis=1, keepdims=True)
        if keepdims
        else np.add.reduce(squares, axis=1)
    )
    return np.sqrt(sums)


def dipole_field(r: np.ndarray, m: np.ndarray) -> np.ndarray:
    """H = (3 (m·r̂) r̂ − m) / (4π r³) for rows of r (N×3) from the transmitter; m unit."""
    dist = _row_norms(r, keepdims=True)
    rhat = r / dist
    return (3.0 * (rhat @ m)[:, None] * rhat - m) / (FOUR_PI * dist**3)


def _eq11_point(r: ArvaReading) -> np.ndarray:
    """Eq. (11) for one reading: receiver position + flux axis × distance, NED metres."""
    q = np.array(r.flux_ned)
    if q[2] < 0:  # the transmitter is buried: point the axis down, into the snow
        q = -q
    return np.array(r.pos_ned_m) + q * r.distance_m


def baseline_estimate(readings: Sequence[ArvaReading]) -> VictimEstimate:
    """Eq. (11) at the closest reading: receiver position + flux axis × distance."""
    best = min(readings, key=lambda r: r.distance_m)
    p = _eq11_point(best)
    d = best.distance_m  # as far off as the reading's distance, in any direction
    return VictimEstimate(
        (float(p[0]), float(p[1]), float(p[2])),
        horizontal_radius_m(np.eye(2) * d * d),
        None,
        "eq11",
        1,
        (d, d, d),
    )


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


def drift_rate_sigma(horizontal_sigma_m: float, span_s: float) -> float:
    """The prior 1 σ of the GNSS error's mean rate over ``span_s``, m/s per horizontal axis.

    A first-order Gauss–Markov error of σ over τ (:data:`GNSS_ERROR_TIME_S`) has, over a window
    T ≪ τ, a least-squares slope of variance ≈ 1.2 σ² / (T τ); the window is taken as at least
    τ / 10, so that a few readings in a short time are not given a drift they cannot show.
    """
    span = max(span_s, 0.1 * GNSS_ERROR_TIME_S)
    return horizontal_sigma_m * math.sqrt(1.2 / (span * GNSS_ERROR_TIME_S))


def _moment(theta: float, phi: float) -> np.ndarray:
    st = math.sin(theta)
    return np.array([st * math.cos(phi), st * math.sin(phi), math.cos(theta)])


class _Problem:
    """Residuals of the dipole model for one set of readings."""

    def __init__(
        self,
        readings: Sequence[ArvaReading],
        kappa_eq: float,
        fine_range_m: float,
        drift_sigma_m_s: float = 0.0,
    ) -> None:
        self.pos = np.array([r.pos_ned_m for r in readings])
        times = np.array([r.time_s for r in readings])
        self.dt = times - times.mean()
        self.drift_sigma = drift_sigma_m_s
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
        pos = self.pos
        if self.drift_sigma > 0.0:
            # The reported positions drift by x[7:9] m/s (north, east) about their mean.
            drift = np.empty_like(pos)
            drift[:, 0], drift[:, 1], drift[:, 2] = x[7] * self.dt, x[8] * self.dt, 0.0 * self.dt
            pos = pos - drift
        h_ned = dipole_field(pos - p_t, m)
        # The vehicle's heading is off by x[6] (a compass bias, the same for every reading of
        # one approach): the field it measured is the true one turned by that much.
        c, s = math.cos(x[6]), math.sin(x[6])
        turned = np.empty_like(h_ned)
        turned[:, 0] = c * h_ned[:, 0] - s * h_ned[:, 1]
        turned[:, 1] = s * h_ned[:, 0] + c * h_ned[:, 1]
        turned[:, 2] = h_ned[:, 2]
        h_body = np.einsum("nij,nj->ni", self.rot_t, turned)
        full = _row_norms(h_body)
        horiz = _row_norms(h_body[:, :2])
        strength = np.where(self.fine, full, np.maximum(horiz, 1e-12))
        d_pred = np.cbrt(self.kappa * math.exp(x[5]) / (FOUR_PI * strength))
        u_pred = h_body / np.maximum(full, 1e-15)[:, None]
        return d_pred, u_pred

    def predict_many(self, xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`predict` for each row of ``xs`` (B × unknowns) at once, to the bit.

        Every operation is either elementwise (the same IEEE operation on the same operands,
        broadcast over the rows) or, where numpy might take another route for a stacked
        operand (the matrix products), made row by row exactly as :meth:`predict` makes it.
        """
        rows = range(xs.shape[0])
        m = np.array([_moment(x[3], x[4]) for x in xs])
        pos = self.pos[None]
        if self.drift_sigma > 0.0:
            drift = np.empty((xs.shape[0], *self.pos.shape))
            drift[..., 0] = xs[:, 7:8] * self.dt
            drift[..., 1] = xs[:, 8:9] * self.dt
            drift[..., 2] = 0.0 * self.dt
            pos = pos - drift
        r = pos - xs[:, None, :3]
        dist = np.sqrt(np.add.reduce(r * r, axis=2, keepdims=True))
        rhat = r / dist
        along = np.array([rhat[b] @ m[b] for b in rows])
        h_ned = (3.0 * along[:, :, None] * rhat - m[:, None, :]) / (FOUR_PI * dist**3)
        c = np.array([math.cos(v) for v in xs[:, 6].tolist()])[:, None]
        s = np.array([math.sin(v) for v in xs[:, 6].tolist()])[:, None]
        turned = np.empty_like(h_ned)
        turned[..., 0] = c * h_ned[..., 0] - s * h_ned[..., 1]
        turned[..., 1] = s * h_ned[..., 0] + c * h_ned[..., 1]
        turned[..., 2] = h_ned[..., 2]
        h_body = np.array([np.einsum("nij,nj->ni", self.rot_t, turned[b]) for b in rows])
        full: np.ndarray = np.sqrt(np.add.reduce(h_body * h_body, axis=2))
        flat = h_body[..., :2]
        horiz: np.ndarray = np.sqrt(np.add.reduce(flat * flat, axis=2))
        strength = np.where(self.fine, full, np.maximum(horiz, 1e-12))
        scale = np.array([self.kappa * math.exp(v) for v in xs[:, 5].tolist()])[:, None]
        d_pred = np.cbrt(scale / (FOUR_PI * strength))
        u_pred = h_body / np.maximum(full, 1e-15)[..., None]
        return d_pred, u_pred

    def residuals_many(self, xs: np.ndarray) -> np.ndarray:
        """:meth:`residuals` for each row of ``xs``, as the rows of the result."""
        d_pred, u_pred = self.predict_many(xs)
        r_d = np.log(self.dist / d_pred) / SIGMA_LOG_DISTANCE
        sign = np.where(np.add.reduce(self.flux * u_pred, axis=2) >= 0.0, 1.0, -1.0)
        r_u = (self.flux * sign[..., None] - u_pred) / self.sigma_dir[:, None]
        prior = [xs[:, 5] / SIGMA_LOG_MOMENT, xs[:, 6] / SIGMA_HEADING_RAD]
        if self.drift_sigma > 0.0:
            prior += [xs[:, 7] / self.drift_sigma, xs[:, 8] / self.drift_sigma]
        return np.concatenate([r_d, r_u.reshape(xs.shape[0], -1), np.stack(prior, axis=1)], axis=1)

    def map_residuals(
        self, fun: Callable[[np.ndarray], np.ndarray], points: Iterable[np.ndarray]
    ) -> list[np.ndarray]:
        """least_squares' ``workers``: the finite-difference Jacobian's points (one per
        unknown) evaluated together, ``fun`` (the same residuals) left uncalled."""
        return list(self.residuals_many(np.array(list(points), dtype=float)))

    def residuals(self, x: np.ndarray) -> np.ndarray:
        d_pred, u_pred = self.predict(x)
        r_d = np.log(self.dist / d_pred) / SIGMA_LOG_DISTANCE
        sign = np.where(np.add.reduce(self.flux * u_pred, axis=1) >= 0.0, 1.0, -1.0)
        r_u = (self.flux * sign[:, None] - u_pred) / self.sigma_dir[:, None]
        prior = [x[5] / SIGMA_LOG_MOMENT, x[6] / SIGMA_HEADING_RAD]
        if self.drift_sigma > 0.0:
            prior += [x[7] / self.drift_sigma, x[8] / self.drift_sigma]
        return np.concatenate([r_d, r_u.ravel(), prior])


_LSQ_TAKES_WORKERS = "workers" in inspect.signature(least_squares).parameters


def _batched(problem: _Problem) -> dict[str, object]:
    """Where SciPy's least_squares evaluates its finite differences through ``workers``
    (1.16 on), let it evaluate them in one batch; older SciPys do them one by one."""
    return {"workers": problem.map_residuals} if _LSQ_TAKES_WORKERS else {}


def fit_dipole(
    readings: Sequence[ArvaReading],
    *,
    kappa_eq: float = KAPPA_EQ,
    fine_range_m: float = FINE_RANGE_M,
    max_distance_m: float = FIT_MAX_DISTANCE_M,
    min_readings: int = 6,
    warm_start: VictimEstimate | None = None,
) -> VictimEstimate:
    """Least-squares dipole position, moment axis and strength from one transmitter's readings,
    relative to the positions the readings carry (its uncertainty is the fit's alone).

    Falls back to the baseline when too few readings are near enough to constrain the six
    unknowns (each reading gives a distance and a direction: three equations).
    """
    estimate, _ = _fit(readings, kappa_eq, fine_range_m, max_distance_m, min_readings, warm_start)
    return estimate


def _fit(
    readings: Sequence[ArvaReading],
    kappa_eq: float = KAPPA_EQ,
    fine_range_m: float = FINE_RANGE_M,
    max_distance_m: float = FIT_MAX_DISTANCE_M,
    min_readings: int = 6,
    warm_start: VictimEstimate | None = None,
    horizontal_sigma_m: float = 0.0,
) -> tuple[VictimEstimate, np.ndarray]:
    """:func:`fit_dipole`, and the position's 3×3 covariance (m²).

    With ``horizontal_sigma_m`` (the GNSS's 1 σ), the fit also takes the reported positions'
    drift over the readings' span as unknowns, so that the covariance carries it.
    """
    near = [r for r in readings if r.has_signal and r.distance_m <= max_distance_m]
    if len(near) < min_readings:
        base = baseline_estimate([r for r in readings if r.has_signal])
        return base, np.diag(np.square(base.sigma_ned_m))
    drift = 0.0
    if horizontal_sigma_m > 0.0:
        span = max(r.time_s for r in near) - min(r.time_s for r in near)
        drift = drift_rate_sigma(horizontal_sigma_m, span)
    problem = _Problem(near, kappa_eq, fine_range_m, drift)
    extra = [0.0, 0.0] if drift > 0.0 else []
    closest = min(near, key=lambda r: r.distance_m)
    # Several starts (eq. 11's point from each of the closest readings, the point below the
    # closest; three moment axes): the sign-free direction residual has local minima, and one
    # reading's eq. 11 can point metres off. A previous solution replaces them.
    firsts = sorted(near, key=lambda r: r.distance_m)[:N_START_READINGS]
    points = [_eq11_point(r) for r in firsts]
    points.append(np.array(closest.pos_ned_m) + np.array([0.0, 0.0, closest.distance_m]))
    starts = [
        np.array([*p0, theta + 0.1, phi + 0.1, 0.0, 0.0, *extra])
        for p0 in points
        for theta, phi in ((0.0, 0.0), (math.pi / 2, 0.0), (math.pi / 2, math.pi / 2))
    ]
    if warm_start is not None and warm_start.moment_ned is not None:
        mx, my, mz = warm_start.moment_ned
        theta, phi = math.acos(max(-1.0, min(1.0, mz))), math.atan2(my, mx)
        log_scale = math.log(max(warm_start.moment_scale, 1e-3))
        starts = [np.array([*warm_start.pos_ned_m, theta, phi, log_scale, 0.0, *extra])]
    x_scale = [1, 1, 1, 0.5, 0.5, 0.1, 0.05] + [drift] * len(extra)
    best = None
    for x0 in starts:
        sol = least_squares(
            problem.residuals, x0, method="lm", x_scale=x_scale, **_batched(problem)
        )
        if best is None or sol.cost < best.cost:
            best = sol
        dof = max(best.fun.size - best.x.size, 1)
        if 2.0 * best.cost / dof < GOOD_FIT_CHI2:
            break  # as good as the noise allows: a local minimum is worse by far
    assert best is not None
    s2 = max(2.0 * best.cost / dof, 1.0)
    try:
        cov = np.linalg.inv(best.jac.T @ best.jac)[:3, :3] * s2
    except np.linalg.LinAlgError:
        cov = np.full((3, 3), math.nan)
    if not (np.all(np.isfinite(cov)) and np.all(np.linalg.eigvalsh(cov) >= 0.0)):
        # An unconstrained direction (readings along one line): as unsure as the closest
        # reading is far.
        cov = np.eye(3) * float(closest.distance_m) ** 2
    cov = cov + np.eye(3) * MIN_UNCERTAINTY_M**2
    p = best.x[:3]
    m = _moment(best.x[3], best.x[4])
    sigma = np.sqrt(np.diag(cov))
    estimate = VictimEstimate(
        (float(p[0]), float(p[1]), float(p[2])),
        horizontal_radius_m(cov[:2, :2]),
        (float(m[0]), float(m[1]), float(m[2])),
        "dipole-fit",
        len(near),
        (float(sigma[0]), float(sigma[1]), float(sigma[2])),
        math.exp(float(best.x[5])),
    )
    return estimate, cov


def locate(
    readings: Sequence[ArvaReading], horizontal_sigma_m: float, height_sigma_m: float
) -> tuple[VictimEstimate, VictimEstimate]:
    """A victim from its transmitter's readings: the dipole fit, and eq. (11) for comparison.

    The fit is relative to the vehicle's own position estimate, whose error it carries whole
    (the readings of one victim span a minute, the estimate's error wanders over minutes): its
    covariance adds the vehicle's, ``horizontal_sigma_m`` per horizontal axis (the GNSS's
    h_acc) and ``height_sigma_m`` down (the height source's).
    """
    fit, cov = _fit(readings, horizontal_sigma_m=horizontal_sigma_m)
    nav = np.diag([horizontal_sigma_m**2, horizontal_sigma_m**2, height_sigma_m**2])
    total = cov + nav
    sigma = np.sqrt(np.diag(total))
    estimate = replace(
        fit,
        uncertainty_m=horizontal_radius_m(total[:2, :2]),
        sigma_ned_m=(float(sigma[0]), float(sigma[1]), float(sigma[2])),
    )
    return estimate, baseline_estimate([r for r in readings if r.has_signal])
