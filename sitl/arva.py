"""The ARVA receiver (avalanche transceiver in search mode): dipole field, distance, pulses.

Pure: no MAVLink, no clock. The simulator hands :meth:`ArvaReceiver.update` the pose at each
sensor tick (sim time, NED position, body→NED rotation) and publishes what it returns.

Physics (seed eq. 3–7, SI units, |m| = 1 A·m² nominal):

* r̄ = p̄_t − p̄_r, A = 3 r̄ r̄ᵀ − r² I (eq. 4), H̄ = A m̄ / (4π r⁵) (eq. 5), in NED. The moment
  is fixed in NED: the vehicle's attitude changes only what its antennas see.
* The three antennas are the body axes (FRD): they measure Rᵀ H̄, R the rotation body→NED.
* Distance: d = (κ / (4π ‖H‖))^(1/3). Fine phase (estimate below ``fine_range_m``) uses all
  three antennas (eq. 7); the coarse phase uses the two horizontal ones, ‖(H_x, H_y)‖ (eq. 6).
  ‖H‖ = √(1 + 3cos²θ) / (4π r³), θ between r̄ and m̄, so with κ = 1.542 (the mean of
  √(1 + 3cos²θ) over θ uniform in [0, 90°]) the full-field estimate lies within
  (κ/2)^(1/3) − 1 = −8.3 % and κ^(1/3) − 1 = +15.5 % of the true range for any orientation;
  the coarse one is never shorter than the full one.
* Beyond ``range_m`` (estimated): no signal (eq. 2), distance −1.

Realism: each transmitter pulses with its own period and is heard only on its pulses; each
reading's strength carries relative noise, each antenna a noise floor (the field at
``noise_floor_range_m``) that the motors' current raises; a 457 kHz field is measured only up
to its sign, so the reported flux axis has a random sign. The receiver is not the companion's
model of it: each transmitter's moment differs from the nominal 1 A·m² (``moment_spread``, so
κ and the range differ between transmitters), each antenna has its own gain error and noise (the
flux direction is noisy), and the antenna triad sits slightly rotated in the body
(``misalignment_deg``). The unit's errors are drawn once, at construction, from its generator.

With several transmitters in range the receiver locks on the strongest unmarked one;
marking (as digital transceivers do in multiple burials) hands over to the next.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from sitl.world import ArvaSettings, Transmitter

__all__ = [
    "NO_CHANNEL",
    "NO_DISTANCE",
    "ArvaReading",
    "ArvaReceiver",
    "dipole_field_ned",
    "distance_coarse_m",
    "distance_fine_m",
    "noiseless",
]

NO_DISTANCE = -1.0
NO_CHANNEL = -1
_FOUR_PI = 4.0 * math.pi
_THIRD = 1.0 / 3.0
# A challenger takes the lock only when its field is this much stronger than the locked one's
# (a factor 1.5 is 14 % in distance, several sigma of the 5 % reading noise): without it two
# victims at similar range would swap the lock on every pulse, which no real transceiver does.
LOCK_HYSTERESIS = 1.5
# Below this separation the dipole formula is singular; the receiver clamps r² to it.
_MIN_R2_M2 = 1e-12

Vec3 = tuple[float, float, float]
# Inputs may be plain sequences or numpy arrays (the simulator's state is either).
VectorLike = Sequence[float] | npt.NDArray[np.floating]
MatrixLike = Sequence[Sequence[float]] | npt.NDArray[np.floating]


def dipole_field_ned(r_ned_m: VectorLike, moment_ned: VectorLike) -> Vec3:
    """Magnetic field H̄ = A m̄ / (4π r⁵) (seed eq. 4–5), A/m for a moment in A·m².

    Args:
        r_ned_m: r̄ = p̄_t − p̄_r, transmitter minus receiver position, NED metres (its negative
            gives the same field: A is even in r̄).
        moment_ned: the transmitter's magnetic moment m̄ in NED, A·m².

    Returns:
        H̄ in NED. Raises ValueError at r̄ = 0, where the field is singular.
    """
    rx, ry, rz = (float(v) for v in r_ned_m)
    mx, my, mz = (float(v) for v in moment_ned)
    r2 = rx * rx + ry * ry + rz * rz
    if r2 == 0.0:
        raise ValueError("r_ned_m is zero: the dipole field is singular at the transmitter")
    # A m̄ = 3 r̄ (r̄·m̄) − r² m̄, the rows of eq. (4) applied to m̄.
    rm3 = 3.0 * (rx * mx + ry * my + rz * mz)
    k = 1.0 / (_FOUR_PI * r2 * r2 * math.sqrt(r2))
    return ((rm3 * rx - r2 * mx) * k, (rm3 * ry - r2 * my) * k, (rm3 * rz - r2 * mz) * k)


def _distance(norm_a_m: float, kappa_eq: float) -> float:
    if norm_a_m <= 0.0:
        return math.inf
    return float((kappa_eq / (_FOUR_PI * norm_a_m)) ** _THIRD)


def distance_coarse_m(h_body: VectorLike, kappa_eq: float) -> float:
    """Coarse-phase distance (seed eq. 6), metres, from the two horizontal body antennas.

    d = (κ / (4π ‖(H_x, H_y)‖))^(1/3) with H in A/m in the body frame (FRD); ``inf`` when the
    field is along the body z axis (a null of both horizontal antennas).
    """
    return _distance(math.hypot(float(h_body[0]), float(h_body[1])), kappa_eq)


def distance_fine_m(h_body: VectorLike, kappa_eq: float) -> float:
    """Fine-phase distance (seed eq. 7), metres, from all three antennas: (κ / (4π ‖H‖))^(1/3).

    ‖H‖ is frame-independent; ``inf`` for a zero field.
    """
    x, y, z = (float(v) for v in h_body)
    return _distance(math.sqrt(x * x + y * y + z * z), kappa_eq)


def noiseless(settings: ArvaSettings) -> ArvaSettings:
    """The same receiver without noise or imperfection (for tests): no relative or antenna
    noise, no noise floor, nominal moments, ideal antennas aligned with the body.

    The flux axis keeps its random sign: that is the physics of the measurement, not noise.
    """
    return dataclasses.replace(
        settings,
        relative_noise=0.0,
        noise_floor_range_m=math.inf,
        moment_spread=0.0,
        antenna_noise=0.0,
        gain_error=0.0,
        misalignment_deg=0.0,
        current_noise_a=math.inf,
    )


def _small_rotation(angles_rad: Sequence[float]) -> tuple[Vec3, Vec3, Vec3]:
    """The rotation by the vector ``angles_rad`` (axis × angle, Rodrigues), rows first."""
    x, y, z = (float(a) for a in angles_rad)
    theta = math.sqrt(x * x + y * y + z * z)
    if theta == 0.0:
        return (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)
    kx, ky, kz = x / theta, y / theta, z / theta
    c, s = math.cos(theta), math.sin(theta)
    v = 1.0 - c
    return (
        (c + kx * kx * v, kx * ky * v - kz * s, kx * kz * v + ky * s),
        (ky * kx * v + kz * s, c + ky * ky * v, ky * kz * v - kx * s),
        (kz * kx * v - ky * s, kz * ky * v + kx * s, c + kz * kz * v),
    )


@dataclass(frozen=True, slots=True)
class ArvaReading:
    """One receiver output, as the ARVA peripheral publishes it.

    Attributes:
        time_s: simulation time of the pose the reading was measured at, seconds.
        distance_m: estimated distance to the locked transmitter, metres; −1 when none.
        flux_body: unit flux direction in the body frame (FRD), sign arbitrary; (0, 0, 0)
            when none.
        n_in_range: transmitters in range at their latest pulse, marked ones included.
        channel: the locked transmitter's channel; −1 when none.
    """

    time_s: float
    distance_m: float
    flux_body: Vec3
    n_in_range: int
    channel: int

    @property
    def has_signal(self) -> bool:
        return self.channel != NO_CHANNEL


class ArvaReceiver:
    """A digital three-antenna avalanche transceiver in search mode, fixed to the body axes.

    Args:
        transmitters: the buried transmitters (unique channels).
        settings: range, phases, κ and noise.
        rng: this receiver's own generator; every random draw comes from it, in the order of
            the pulses (same seed and same poses → same readings).
    """

    def __init__(
        self,
        transmitters: Sequence[Transmitter],
        settings: ArvaSettings,
        rng: np.random.Generator,
    ) -> None:
        self._channels = tuple(t.channel for t in transmitters)
        if len(set(self._channels)) != len(self._channels):
            raise ValueError(f"transmitter channels must be unique, got {list(self._channels)}")
        self._settings = settings
        self._rng = rng
        self._pos = [tuple(map(float, t.pos_ned_m)) for t in transmitters]
        # The unit's own errors, drawn once (and only when set, so that a receiver without
        # them draws exactly what it always did).
        scale = [1.0] * len(transmitters)
        if settings.moment_spread > 0.0:
            z = rng.standard_normal(len(transmitters))
            scale = [max(0.5, 1.0 + settings.moment_spread * float(v)) for v in z]
        self.moment_scale = tuple(scale)
        """Each transmitter's moment over the nominal 1 A·m² (unknown to the companion)."""
        self._moment = [
            tuple(float(v) * k for v in t.moment_ned)
            for t, k in zip(transmitters, scale, strict=True)
        ]
        gains = [1.0, 1.0, 1.0]
        if settings.gain_error > 0.0:
            gains = [max(0.5, 1.0 + settings.gain_error * float(v)) for v in rng.standard_normal(3)]
        rot = _small_rotation((0.0, 0.0, 0.0))
        if settings.misalignment_deg > 0.0:
            rot = _small_rotation(
                (rng.standard_normal(3) * math.radians(settings.misalignment_deg)).tolist()
            )
        # Body (FRD) → antenna readings: the triad's rotation, then each antenna's gain.
        r0, r1, r2 = rot
        self._antennas: tuple[Vec3, Vec3, Vec3] = (
            (gains[0] * r0[0], gains[0] * r0[1], gains[0] * r0[2]),
            (gains[1] * r1[0], gains[1] * r1[1], gains[1] * r1[2]),
            (gains[2] * r2[0], gains[2] * r2[1], gains[2] * r2[2]),
        )
        self._antenna_noise = settings.antenna_noise > 0.0
        self._period = [float(t.period_s) for t in transmitters]
        self._first = [float(t.first_pulse_s) for t in transmitters]
        # |H_equatorial(R)| / √3 per axis, so that the floor's expected power is |H(R)|².
        floor_range = settings.noise_floor_range_m
        self._floor_sigma = 1.0 / (_FOUR_PI * floor_range**3) / math.sqrt(3.0)
        n = len(self._channels)
        self._pulse_index = [0] * n
        self._next_pulse_s = [math.inf] * n
        self._next_due_s = math.inf
        # The latest pulse of each transmitter: in range?, measured |H| (A/m), the reading.
        self._in_range = [False] * n
        self._strength = [0.0] * n
        self._distance = [NO_DISTANCE] * n
        self._flux: list[Vec3] = [(0.0, 0.0, 0.0)] * n
        self._marked = [False] * n
        self._locked = -1  # index into the lists above
        self._time_s: float | None = None
        self._last_emit_s = -math.inf
        self._announce_loss = False

    # -- public state ---------------------------------------------------------------------------

    @property
    def locked_channel(self) -> int:
        """The channel locked on, −1 when none."""
        return self._channels[self._locked] if self._locked >= 0 else NO_CHANNEL

    @property
    def marked_channels(self) -> frozenset[int]:
        return frozenset(c for c, m in zip(self._channels, self._marked, strict=True) if m)

    def mark(self, channel: int) -> bool:
        """Exclude a found transmitter from locking; the lock moves to the next strongest.

        Returns False (and changes nothing) for an unknown channel.
        """
        if channel not in self._channels:
            return False
        self._marked[self._channels.index(channel)] = True
        self._relock()
        return True

    def unmark_all(self) -> None:
        """Make every transmitter lockable again."""
        self._marked = [False] * len(self._channels)
        self._relock()

    # -- the sensor tick ------------------------------------------------------------------------

    def update(
        self,
        time_s: float,
        pos_ned_m: VectorLike,
        r_body_to_ned: MatrixLike,
        current_a: float = 0.0,
    ) -> list[ArvaReading]:
        """Measure every pulse due in (previous update, ``time_s``] at this pose.

        Args:
            time_s: simulation time of the pose, seconds; never decreasing. The receiver
                switches on at its first update (a pulse exactly then counts).
            pos_ned_m: antenna position, NED metres from home.
            r_body_to_ned: 3×3 rotation body (FRD) → NED, rows first.
            current_a: the motors' current, amperes (it raises the noise floor).

        Returns:
            One reading per pulse of the locked transmitter; when nothing is locked, a "no
            signal" reading at most every ``no_signal_period_s`` (and one at once when the
            lock is lost). Every reading carries ``time_s``.
        """
        previous = self._time_s
        if previous is None or not previous <= time_s < math.inf:
            if not math.isfinite(time_s):
                raise ValueError(f"time_s must be finite, got {time_s}")
            if previous is not None:
                raise ValueError(f"time went backwards: {time_s} s after {previous} s")
            self._switch_on(time_s)
        self._time_s = time_s
        # The fast path (most ticks): no pulse due and no "no signal" reading owed.
        if time_s < self._next_due_s and (
            self._locked >= 0
            or (
                not self._announce_loss
                and time_s - self._last_emit_s < self._settings.no_signal_period_s
            )
        ):
            return []

        readings: list[ArvaReading] = []
        if time_s >= self._next_due_s:
            self._process_pulses(time_s, pos_ned_m, r_body_to_ned, current_a, readings)
        if self._locked < 0 and (
            self._announce_loss or time_s - self._last_emit_s >= self._settings.no_signal_period_s
        ):
            readings.append(self._no_signal(time_s))
        return readings

    # -- internals ------------------------------------------------------------------------------

    def _switch_on(self, time_s: float) -> None:
        for i, (first, period) in enumerate(zip(self._first, self._period, strict=True)):
            k = max(0, math.ceil((time_s - first) / period))
            self._pulse_index[i] = k
            self._next_pulse_s[i] = first + k * period
        self._next_due_s = min(self._next_pulse_s, default=math.inf)

    def _process_pulses(
        self,
        time_s: float,
        pos_ned_m: VectorLike,
        r_body_to_ned: MatrixLike,
        current_a: float,
        readings: list[ArvaReading],
    ) -> None:
        px, py, pz = (float(v) for v in pos_ned_m)
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = (
            (float(a), float(b), float(c)) for a, b, c in r_body_to_ned
        )
        (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = self._antennas
        s = self._settings
        sigma = self._floor_sigma * (1.0 + max(current_a, 0.0) / s.current_noise_a)
        nxt = self._next_pulse_s
        while True:
            # Pulses in time order: the lock after each one decides whether it is published.
            due = min(nxt)
            if due > time_s:
                break
            i = nxt.index(due)
            k = self._pulse_index[i] + 1
            self._pulse_index[i] = k
            nxt[i] = self._first[i] + k * self._period[i]

            # Field in NED (eq. 3–5), then what the body antennas see: Rᵀ H̄.
            tx, ty, tz = self._pos[i]
            mx, my, mz = self._moment[i]
            rx, ry, rz = tx - px, ty - py, tz - pz
            r2 = max(rx * rx + ry * ry + rz * rz, _MIN_R2_M2)
            rm3 = 3.0 * (rx * mx + ry * my + rz * mz)
            z0, z1, z2, z3, z4 = self._rng.standard_normal(5).tolist()
            k_h = (1.0 + s.relative_noise * z0) / (_FOUR_PI * r2 * r2 * math.sqrt(r2))
            hn = (rm3 * rx - r2 * mx) * k_h
            he = (rm3 * ry - r2 * my) * k_h
            hd = (rm3 * rz - r2 * mz) * k_h
            # What the body axes see (Rᵀ H̄), then what the antennas make of it.
            fx = r00 * hn + r10 * he + r20 * hd
            fy = r01 * hn + r11 * he + r21 * hd
            fz = r02 * hn + r12 * he + r22 * hd
            ax = a00 * fx + a01 * fy + a02 * fz
            ay = a10 * fx + a11 * fy + a12 * fz
            az = a20 * fx + a21 * fy + a22 * fz
            if self._antenna_noise:
                n0, n1, n2 = self._rng.standard_normal(3).tolist()
                # Each channel's noise scales with the signal it digitises (the receiver's gain
                # follows the strongest pulse), so the direction is off by about this much.
                an = s.antenna_noise * math.sqrt(ax * ax + ay * ay + az * az)
                ax, ay, az = ax + an * n0, ay + an * n1, az + an * n2
            bx = ax + sigma * z1
            by = ay + sigma * z2
            bz = az + sigma * z3

            strength = math.sqrt(bx * bx + by * by + bz * bz)
            distance = _distance(strength, s.kappa_eq)
            if distance >= s.fine_range_m:
                distance = _distance(math.hypot(bx, by), s.kappa_eq)
            in_range = distance <= s.range_m
            self._in_range[i] = in_range
            self._strength[i] = strength if in_range else 0.0
            if in_range:
                sign = (1.0 if z4 >= 0.0 else -1.0) / strength
                self._distance[i] = distance
                self._flux[i] = (bx * sign, by * sign, bz * sign)

            self._relock()
            if self._locked == i:
                readings.append(
                    ArvaReading(
                        time_s,
                        self._distance[i],
                        self._flux[i],
                        sum(self._in_range),
                        self._channels[i],
                    )
                )
                self._last_emit_s = time_s
                self._announce_loss = False
        self._next_due_s = min(nxt)

    def _relock(self) -> None:
        """Lock on the strongest unmarked transmitter in range, with hysteresis."""
        best, best_h = -1, 0.0
        for j, h in enumerate(self._strength):
            if self._in_range[j] and not self._marked[j] and h > best_h:
                best, best_h = j, h
        cur = self._locked
        if (
            cur >= 0
            and best >= 0
            and self._in_range[cur]
            and not self._marked[cur]
            and best_h < LOCK_HYSTERESIS * self._strength[cur]
        ):
            return
        if cur >= 0 and best < 0:
            self._announce_loss = True
        self._locked = best

    def _no_signal(self, time_s: float) -> ArvaReading:
        self._last_emit_s = time_s
        self._announce_loss = False
        return ArvaReading(time_s, NO_DISTANCE, (0.0, 0.0, 0.0), sum(self._in_range), NO_CHANNEL)
