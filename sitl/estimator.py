"""The navigation estimate: the true state as the autopilot's EKF gets it wrong.

Everything the vehicle reports (LOCAL_POSITION_NED, GLOBAL_POSITION_INT, ATTITUDE, VFR_HUD,
GPS_RAW_INT) and everything its controller flies on is this estimate, never the truth. Its
errors are seeded, slowly varying first-order Gauss–Markov processes, stepped on the simulation
clock at the sensor rate, each started from its stationary distribution (a GNSS is already off
when it gets its fix):

- horizontal position: the GNSS's wander (``gps_horizontal_m``, ``gps_tau_s``);
- height: the barometer's drift (``baro_m``, ``baro_tau_s``): ArduCopter's EKF3 takes its height
  from the barometer (EK3_SRC1_POSZ 1), not from the GNSS, whose vertical wander
  (``gps_vertical_m``) shows only in the raw fix;
- velocity: per axis (``velocity_m_s``, ``velocity_tau_s``);
- roll and pitch: the EKF's tilt error (``attitude_deg``, ``attitude_tau_s``);
- heading: the compass's bias (``heading_deg``, ``heading_tau_s``);
- the raw GNSS fix (GPS_RAW_INT) is ``gps_latency_s`` old.

The values of each world profile, with their sources, are in ``configs/world.yaml``'s comments
and :data:`sitl.world.REALISM`.

The controller flies on the estimated attitude without the 400 Hz loop knowing: if the estimate
is ``q̂ = q_err ⊗ q``, the attitude error the loop must see, ``q̂⁻¹ ⊗ t``, is ``q⁻¹ ⊗ t'`` with
``t' = q_err⁻¹ ⊗ t``. So the target is rotated once per outer step (:meth:`Estimator.to_true`)
and the loop runs on the true state as before.
"""

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from sitl.autopilot.control import AttitudeTarget, quat_from_euler
from sitl.physics import RigidBodyState
from sitl.sensors import GaussMarkov3, gauss_markov_step
from sitl.world import EstimatorNoise, GpsNoise

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]
EKF_SMOOTHING_S = 2.0
"""The EKF's position follows the GNSS's wander through its IMU-aided filter: a first-order lag
of this time constant keeps the estimate from jumping with every fix (a first-order
Gauss-Markov wander moves 3 cm a fix at 0.8 m and 120 s: 0.3 m/s of apparent speed)."""
LATENCY_HISTORY_S = 2.0
"""How much fix history is kept for the GNSS latency (at most this latency)."""


@dataclass(frozen=True)
class NavErrors:
    """1-σ and correlation times of the estimate's errors (SI, degrees for angles)."""

    gps_horizontal_m: float = 0.0
    gps_vertical_m: float = 0.0
    gps_tau_s: float = 60.0
    gps_latency_s: float = 0.0
    baro_m: float = 0.0
    baro_tau_s: float = 300.0
    velocity_m_s: float = 0.0
    velocity_tau_s: float = 5.0
    attitude_deg: float = 0.0
    attitude_tau_s: float = 30.0
    heading_deg: float = 0.0
    heading_tau_s: float = 600.0

    @classmethod
    def of(cls, gps: GpsNoise, estimator: EstimatorNoise) -> "NavErrors":
        """The errors a world's ``gps`` and ``estimator`` sections describe."""
        return cls(
            gps_horizontal_m=gps.horizontal_m,
            gps_vertical_m=gps.vertical_m,
            gps_tau_s=gps.tau_s,
            gps_latency_s=gps.latency_s,
            baro_m=estimator.baro_m,
            baro_tau_s=estimator.baro_tau_s,
            velocity_m_s=estimator.velocity_m_s,
            velocity_tau_s=estimator.velocity_tau_s,
            attitude_deg=estimator.attitude_deg,
            attitude_tau_s=estimator.attitude_tau_s,
            heading_deg=estimator.heading_deg,
            heading_tau_s=estimator.heading_tau_s,
        )


def quat_multiply(a: Quat, b: Quat) -> Quat:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def _stationary(sigma: Vec3, rng: np.random.Generator) -> GaussMarkov3:
    w = rng.standard_normal(3)
    return GaussMarkov3(sigma[0] * float(w[0]), sigma[1] * float(w[1]), sigma[2] * float(w[2]))


class Estimator:
    """The errors between the true state and the EKF's estimate (see the module doc)."""

    def __init__(
        self, errors: NavErrors, rng_gps: np.random.Generator, rng_nav: np.random.Generator
    ) -> None:
        self.errors = errors
        self._rng_gps = rng_gps
        self._rng_nav = rng_nav
        e = errors
        att, head = math.radians(e.attitude_deg), math.radians(e.heading_deg)
        self._gps_sigma = (e.gps_horizontal_m, e.gps_horizontal_m, e.gps_vertical_m)
        self._vel_sigma = (e.velocity_m_s, e.velocity_m_s, e.velocity_m_s)
        self._baro_sigma = (0.0, 0.0, e.baro_m)
        self._tilt_sigma = (att, att, 0.0)
        self._head_sigma = (0.0, 0.0, head)
        self.nav_errors = any(v > 0.0 for v in (*self._vel_sigma, att, head, e.baro_m))
        """Any error of velocity, attitude or height (else their processes are not drawn)."""
        self.gps = _stationary(self._gps_sigma, rng_gps)
        """The GNSS receiver's own error (what its fix carries)."""
        self.gps_in_ekf = self.gps
        """The part of it the EKF's position carries (smoothed over ``EKF_SMOOTHING_S``)."""
        self.velocity = GaussMarkov3()
        self.tilt = GaussMarkov3()
        self.heading = GaussMarkov3()
        self.baro = GaussMarkov3()
        if self.nav_errors:
            self.baro = _stationary(self._baro_sigma, rng_nav)
            self.velocity = _stationary(self._vel_sigma, rng_nav)
            self.tilt = _stationary(self._tilt_sigma, rng_nav)
            self.heading = _stationary(self._head_sigma, rng_nav)
        self.q_err: Quat = (1.0, 0.0, 0.0, 0.0)
        self._q_err_inv: Quat = (1.0, 0.0, 0.0, 0.0)
        self._update_rotation()
        self._fixes: deque[tuple[float, Vec3]] = deque()

    @property
    def heading_error_rad(self) -> float:
        return self.heading.z

    def step(self, dt_s: float, now_s: float, true_pos_ned_m: Vec3) -> None:
        """Advance every error by ``dt_s`` (the sensor period); record the GNSS fix."""
        e = self.errors
        self.gps = g = gauss_markov_step(
            self.gps, self._gps_sigma, e.gps_tau_s, dt_s, self._rng_gps
        )
        f, a = self.gps_in_ekf, 1.0 - math.exp(-dt_s / EKF_SMOOTHING_S)
        self.gps_in_ekf = GaussMarkov3(
            f.x + (g.x - f.x) * a, f.y + (g.y - f.y) * a, f.z + (g.z - f.z) * a
        )
        if self.nav_errors:
            rng = self._rng_nav
            self.velocity = gauss_markov_step(
                self.velocity, self._vel_sigma, e.velocity_tau_s, dt_s, rng
            )
            self.tilt = gauss_markov_step(self.tilt, self._tilt_sigma, e.attitude_tau_s, dt_s, rng)
            self.heading = gauss_markov_step(
                self.heading, self._head_sigma, e.heading_tau_s, dt_s, rng
            )
            self.baro = gauss_markov_step(self.baro, self._baro_sigma, e.baro_tau_s, dt_s, rng)
            self._update_rotation()
        fix = (true_pos_ned_m[0] + g.x, true_pos_ned_m[1] + g.y, true_pos_ned_m[2] + g.z)
        self._fixes.append((now_s, fix))
        while len(self._fixes) > 1 and now_s - self._fixes[1][0] >= e.gps_latency_s - 1e-9:
            self._fixes.popleft()
        while self._fixes and now_s - self._fixes[0][0] > LATENCY_HISTORY_S:
            self._fixes.popleft()

    def _update_rotation(self) -> None:
        self.q_err = quat_from_euler(self.tilt.x, self.tilt.y, self.heading.z)
        w, x, y, z = self.q_err
        self._q_err_inv = (w, -x, -y, -z)

    def gnss_fix_ned_m(self) -> Vec3 | None:
        """The fix GPS_RAW_INT reports, ``gps_latency_s`` old (None: no latency, or no fix
        yet; the fix is then the estimate's position)."""
        if self.errors.gps_latency_s <= 0.0 or not self._fixes:
            return None
        return self._fixes[0][1]

    def position(self, s: RigidBodyState) -> Vec3:
        """Horizontal from the GNSS (as the EKF carries its wander), height from the
        barometer."""
        g = self.gps_in_ekf
        return s.pos_n_m + g.x, s.pos_e_m + g.y, s.pos_d_m + self.baro.z

    def velocity_of(self, s: RigidBodyState) -> Vec3:
        """The velocity error, and the wander's own rate of change: the EKF's position and
        velocity agree with each other, so a controller holding one is not fought by the
        other."""
        v, g, f = self.velocity, self.gps, self.gps_in_ekf
        k = 1.0 / EKF_SMOOTHING_S
        return (
            s.vel_n_m_s + v.x + (g.x - f.x) * k,
            s.vel_e_m_s + v.y + (g.y - f.y) * k,
            s.vel_d_m_s + v.z,
        )

    def attitude(self, s: RigidBodyState) -> Quat:
        q = (s.qw, s.qx, s.qy, s.qz)
        return quat_multiply(self.q_err, q) if self.nav_errors else q

    def to_true(self, t: AttitudeTarget) -> AttitudeTarget:
        """The target the true-state loop needs for the estimated attitude to reach ``t``."""
        if not self.nav_errors:
            return t
        q = quat_multiply(self._q_err_inv, (t.qw, t.qx, t.qy, t.qz))
        return AttitudeTarget(*q, t.thrust_n, t.yaw_rate_ff_rad_s)
